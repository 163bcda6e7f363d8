//! The cpu backend's hot loop: 16 rollouts side by side at N = 2, 8 at N = 3, every
//! per-rollout quantity an array over lanes, so that Philox, the pair terms, the nominal
//! control, h̃ and the state update compile to SIMD (AVX-512 or AVX2 where the CPU has them,
//! chosen at run time). The QP runs on all lanes at once (`qp::closed::solve_lanes`) when some
//! lane's u_nom violates a constraint.
//!
//! It computes exactly what `simulate` with `ClosedForm` computes, in the same order of
//! operations (IEEE arithmetic without fused multiply-adds, so vector and scalar code round
//! alike); the backend tests (src/backend/tests.rs) check that the summaries are equal.

use super::exp::exp_lanes;
use super::{init_shape, PairExtremes, RolloutSummary};
use crate::qp::closed::{solve_lanes, LaneQp};
use crate::rng::{sample_initial_into, Stream, Streams};
use crate::scenario::{NoiseForm, Nominal, Scenario};
use crate::simd::{dot, lanes, mask, per_dim};
use std::ops::Range;

/// Rollouts per lane batch at N = 2: two AVX-512 registers of f64 per quantity, whose
/// independent chains hide each other's latency (faster than 8 lanes: BENCHMARKS.md).
pub const LANES_N2: usize = 16;
/// At N = 3, where the QP is larger and evaluates more active sets the more lanes disagree, 8
/// lanes (one AVX-512 register) are the faster (BENCHMARKS.md).
pub const LANES_N3: usize = 8;
// Lane masks are u32 bit sets, and the noise retry queue holds 96 entries (3 agents × 32).
const _: () = assert!(LANES_N2 <= 32 && LANES_N3 <= 32 && 2 * LANES_N2 <= 96 && 3 * LANES_N3 <= 96);

/// The instruction sets the loop is compiled for; the best one the CPU has is used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Simd {
    Avx512,
    Avx2,
    /// Whatever the build's baseline target has (SSE2 on x86-64).
    Portable,
}

impl Simd {
    /// The levels this CPU can run, best first.
    pub fn available() -> Vec<Simd> {
        let mut v = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                v.push(Simd::Avx512);
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                v.push(Simd::Avx2);
            }
        }
        v.push(Simd::Portable);
        v
    }

    /// The level `PSICERT_SIMD` asks for (avx512, avx2, portable), if it is set; an error names
    /// an unknown value.
    pub fn from_env() -> Result<Option<Simd>, crate::scenario::ParseError> {
        match std::env::var("PSICERT_SIMD") {
            Err(_) => Ok(None),
            Ok(v) => match v.as_str() {
                "avx512" => Ok(Some(Simd::Avx512)),
                "avx2" => Ok(Some(Simd::Avx2)),
                "portable" => Ok(Some(Simd::Portable)),
                other => {
                    Err(crate::scenario::ParseError(format!("PSICERT_SIMD={other}: expected avx512, avx2 or portable")))
                }
            },
        }
    }

    /// The level `run` uses: the best available, or `PSICERT_SIMD` where that is available —
    /// for benchmarking the fallbacks on one machine (the command line reports a value it
    /// cannot honour).
    pub fn chosen() -> Simd {
        static CHOSEN: std::sync::OnceLock<Simd> = std::sync::OnceLock::new();
        *CHOSEN.get_or_init(|| {
            let available = Simd::available();
            Simd::from_env().ok().flatten().filter(|w| available.contains(w)).unwrap_or(available[0])
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Simd::Avx512 => "AVX-512",
            Simd::Avx2 => "AVX2",
            Simd::Portable => "baseline",
        }
    }
}

/// Appends the summaries of rollouts `range` (in order) to `out`; `sc.agents` must be 2 or 3.
pub fn simulate_range(sc: &Scenario, range: Range<u64>, out: &mut Vec<RolloutSummary>) {
    run_with(Simd::chosen(), sc, range, out)
}

/// `run` compiled for `simd`, which must be in `Simd::available()` (every level gives the same
/// bits; src/backend/tests.rs checks).
pub fn run_with(simd: Simd, sc: &Scenario, range: Range<u64>, out: &mut Vec<RolloutSummary>) {
    assert!((2..=3).contains(&sc.agents) && (2..=3).contains(&sc.dim), "lanes: N and n must be 2 or 3");
    assert!(Simd::available().contains(&simd), "{simd:?} is not available on this CPU");
    match simd {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has the features the function is compiled for (checked above).
        Simd::Avx512 => unsafe { run_avx512(sc, range, out) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Simd::Avx2 => unsafe { run_avx2(sc, range, out) },
        _ => run_portable(sc, range, out),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512(sc: &Scenario, range: Range<u64>, out: &mut Vec<RolloutSummary>) {
    run_portable(sc, range, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_avx2(sc: &Scenario, range: Range<u64>, out: &mut Vec<RolloutSummary>) {
    run_portable(sc, range, out)
}

/// One copy of the loop per (N, n), inlined into each feature-specific caller.
#[inline(always)]
fn run_portable(sc: &Scenario, range: Range<u64>, out: &mut Vec<RolloutSummary>) {
    let lanes = if sc.agents == 2 { LANES_N2 } else { LANES_N3 };
    let mut first = range.start;
    while first < range.end {
        let count = (range.end - first).min(lanes as u64) as usize;
        match (sc.agents, sc.dim) {
            (2, 2) => batch::<2, 1, 2, LANES_N2>(sc, first, count, out),
            (2, _) => batch::<2, 1, 3, LANES_N2>(sc, first, count, out),
            (_, 2) => batch::<3, 3, 2, LANES_N3>(sc, first, count, out),
            _ => batch::<3, 3, 3, LANES_N3>(sc, first, count, out),
        }
        first += count as u64;
    }
}

type Lanes<const L: usize> = [f64; L];

/// The pairs of N = 3 (N = 2 uses the first), in the one pair order.
const PAIRS: [(usize, usize); 3] = super::pair_table::<3>(3);

/// Per-lane accumulators of a rollout summary.
struct Acc<const P: usize, const L: usize> {
    hmin: [Lanes<L>; P],
    hmax: [Lanes<L>; P],
    prev_ht: [Lanes<L>; P],
    h0_min: Lanes<L>,
    min_r2: Lanes<L>,
    max_r2: Lanes<L>,
    max_step_change: Lanes<L>,
    failures: [u32; L],
}

impl<const P: usize, const L: usize> Acc<P, L> {
    fn summary(&self, l: usize, index: u64, d_s2: f64, nonfinite: bool) -> RolloutSummary {
        // P ≤ 3: inline, no allocation.
        let mut items = [PairExtremes { hmin: 0.0, hmax: 0.0 }; 3];
        for p in 0..P {
            items[p] = PairExtremes { hmin: self.hmin[p][l], hmax: self.hmax[p][l] };
        }
        let pairs = super::Pairs::Inline { len: P as u8, items };
        let violated = nonfinite || pairs.iter().any(|p| p.hmin < 0.0 || p.hmin.is_nan());
        RolloutSummary {
            index,
            pairs,
            violated,
            collided: self.min_r2[l] < d_s2,
            min_distance: self.min_r2[l].sqrt(),
            min_clearance: f64::INFINITY,
            solver_failures: self.failures[l],
            nonfinite,
            init_failed: false,
            h0_min: self.h0_min[l],
            max_r2: self.max_r2[l],
            max_step_change: self.max_step_change[l],
            rerun_f64: false,
        }
    }
}

// The step's pieces, one lane array per quantity; the scalar loop (dynamics/mod.rs) has twins
// of the others and runs `pair_terms` and `build_constraint` with pairs for lanes.

/// The scenario's numbers the step uses, once.
pub(super) struct StepConsts {
    pub(super) d_s2: f64,
    eps2: f64,
    alpha: f64,
    psi: f64,
    a_psi: f64,
    /// ρ·4 w̄: b_ij's disturbance margin per unit of r.
    margin: f64,
    kp: f64,
    v_max: f64,
    dt: f64,
}

impl StepConsts {
    pub(super) fn new(sc: &Scenario) -> Self {
        let rho = if sc.robust_margin { 1.0 } else { 0.0 };
        StepConsts {
            d_s2: sc.d_safe * sc.d_safe,
            eps2: sc.epsilon * sc.epsilon,
            alpha: sc.alpha,
            psi: sc.psi,
            a_psi: sc.alpha * sc.psi,
            margin: rho * 4.0 * sc.w_bar,
            kp: sc.kp,
            v_max: sc.v_max,
            dt: sc.dt,
        }
    }
}

/// Pair terms d = x_i − x_j, r² = ‖d‖², h = r² − d_s² per lane (lanes are rollouts here, pairs
/// in the scalar loop's `step_terms`).
#[inline(always)]
pub(super) fn pair_terms<const D: usize, const L: usize>(
    xi: &[Lanes<L>; D],
    xj: &[Lanes<L>; D],
    d_s2: f64,
) -> ([Lanes<L>; D], Lanes<L>, Lanes<L>) {
    let dv: [Lanes<L>; D] = per_dim(|e| lanes::<L>(|l| xi[e][l] - xj[e][l]));
    let r2 = dot(&dv, &dv);
    (dv, r2, lanes::<L>(|l| r2[l] - d_s2))
}

/// A_ij = d / sqrt(r² + ε²) · exp(−r²) (paper eq. 3) and the pair's QP constraint
/// c_ij = 2d + aψA_ij, b_ij = −a h_ij + ρ·4 w̄ r (docs/design.md §2) per lane. c is a positive
/// multiple of d, so the QP stays feasible (Prop. 1).
#[inline(always)]
pub(super) fn build_constraint<const D: usize, const L: usize>(
    k: &StepConsts,
    dv: &[Lanes<L>; D],
    r2: &Lanes<L>,
    h: &Lanes<L>,
) -> ([Lanes<L>; D], [Lanes<L>; D], Lanes<L>) {
    let ex = exp_lanes(&lanes::<L>(|l| -r2[l]));
    let s_a = lanes::<L>(|l| ex[l] / (r2[l] + k.eps2).sqrt());
    let s_c = lanes::<L>(|l| 2.0 + k.a_psi * s_a[l]);
    let a: [Lanes<L>; D] = per_dim(|e| lanes::<L>(|l| dv[e][l] * s_a[l]));
    let c: [Lanes<L>; D] = per_dim(|e| lanes::<L>(|l| dv[e][l] * s_c[l]));
    (a, c, lanes::<L>(|l| -k.alpha * h[l] + k.margin * r2[l].sqrt()))
}

/// u_nom,i = sat_vmax(k_p (g_i − x_i)) per lane (twin of `nominal_control`, goal case).
#[inline(always)]
fn nominal_control<const D: usize, const L: usize>(
    k: &StepConsts,
    xi: &[Lanes<L>; D],
    gi: &[Lanes<L>; D],
) -> [Lanes<L>; D] {
    let v: [Lanes<L>; D] = per_dim(|e| lanes::<L>(|l| k.kp * (gi[e][l] - xi[e][l])));
    let n2 = dot(&v, &v);
    let n = lanes::<L>(|l| n2[l].sqrt());
    let s = lanes::<L>(|l| k.v_max / n[l]);
    per_dim(|e| lanes::<L>(|l| if n[l] > k.v_max { v[e][l] * s[l] } else { v[e][l] }))
}

impl<const P: usize, const L: usize> Acc<P, L> {
    /// h̃ of pair p into its extremes (twin of `htilde_extremes`).
    #[inline(always)]
    fn htilde_extremes(&mut self, k: usize, p: usize, ht: Lanes<L>) {
        self.hmin[p] = lanes::<L>(|l| self.hmin[p][l].min(ht[l]));
        self.hmax[p] = lanes::<L>(|l| self.hmax[p][l].max(ht[l]));
        if k == 0 {
            self.h0_min = lanes::<L>(|l| self.h0_min[l].min(ht[l]));
        } else {
            let prev = &self.prev_ht[p];
            self.max_step_change = lanes::<L>(|l| self.max_step_change[l].max((ht[l] - prev[l]).abs()));
        }
        self.prev_ht[p] = ht;
    }
}

/// x_{k+1} per lane (twin of `state_update`); true in the lanes where a number is not finite.
#[inline(always)]
fn state_update<const A: usize, const D: usize, const L: usize>(
    k: &StepConsts,
    velocity_noise: bool,
    x: &mut [[Lanes<L>; D]; A],
    u: &[[Lanes<L>; D]; A],
    noise: &[[[f32; L]; D]; A],
) -> [bool; L] {
    let mut bad = [false; L];
    for i in 0..A {
        for e in 0..D {
            let (ue, we) = (u[i][e], lanes::<L>(|l| f64::from(noise[i][e][l])));
            let step = if velocity_noise {
                lanes::<L>(|l| k.dt * (ue[l] + we[l]))
            } else {
                lanes::<L>(|l| k.dt * ue[l] + we[l])
            };
            x[i][e] = lanes::<L>(|l| x[i][e][l] + step[l]);
            for l in 0..L {
                bad[l] |= !(x[i][e][l].is_finite() & ue[l].is_finite());
            }
        }
    }
    bad
}

/// Rollouts `first` … `first + count − 1` (count ≤ L) with A agents, P pairs, dimension D.
/// Lanes past `count`, and lanes whose initial configuration failed, re-run a live lane's
/// rollout (so that they stay finite and need no QP of their own); their results are dropped.
#[inline(always)]
fn batch<const A: usize, const P: usize, const D: usize, const L: usize>(
    sc: &Scenario,
    first: u64,
    count: usize,
    out: &mut Vec<RolloutSummary>,
) {
    let shape = init_shape(sc);
    let mut start = [[[0.0f32; 3]; A]; L];
    let mut goal32 = [[[0.0f32; 3]; A]; L];
    let mut results: [Option<RolloutSummary>; L] = std::array::from_fn(|_| None);
    let mut live = [false; L];
    for l in 0..count {
        let index = first + l as u64;
        let ok = sample_initial_into(
            &Stream::new(sc.seed, index),
            D,
            shape,
            sc.min_separation as f32,
            &mut start[l],
            &mut goal32[l],
        );
        live[l] = ok;
        if !ok {
            results[l] = Some(RolloutSummary::init_failed(index, P));
        }
    }
    let Some(donor) = live.iter().position(|&v| v) else {
        out.extend(results.into_iter().take(count).flatten());
        return;
    };
    let mut index = [0u64; L];
    for l in 0..L {
        let src = if live[l] { l } else { donor };
        index[l] = first + src as u64;
        start[l] = start[src];
        goal32[l] = goal32[src];
    }
    let streams = Streams::<L>::new(sc.seed, &index);

    let mut x = [[[0.0; L]; D]; A];
    let mut goal = [[[0.0; L]; D]; A];
    for i in 0..A {
        for d in 0..D {
            for l in 0..L {
                x[i][d][l] = f64::from(start[l][i][d]);
                goal[i][d][l] = f64::from(goal32[l][i][d]);
            }
        }
    }

    let kc = StepConsts::new(sc);
    let d_s2 = kc.d_s2;
    let w_bar = sc.w_bar as f32;
    let goal_nominal = matches!(sc.nominal, Nominal::Goal);
    let velocity_noise = matches!(sc.noise_form, NoiseForm::Velocity);

    let mut acc = Acc::<P, L> {
        hmin: [[f64::INFINITY; L]; P],
        hmax: [[f64::NEG_INFINITY; L]; P],
        prev_ht: [[0.0; L]; P],
        h0_min: [f64::INFINITY; L],
        min_r2: [f64::INFINITY; L],
        max_r2: [0.0; L],
        max_step_change: [0.0; L],
        failures: [0; L],
    };
    let mut h = [[0.0; L]; P];
    let mut a_vec = [[[0.0; L]; D]; P];
    let mut c_vec = [[[0.0; L]; D]; P];
    let mut b = [[0.0; L]; P];
    let mut running = live;
    let mut pairs = [(0, 0); P];
    pairs.copy_from_slice(&PAIRS[..P]);

    for k in 0..=sc.steps {
        // With u_nom = 0 and every b_ij ≤ 0 on every lane, the QP's fast path returns u = 0 and
        // h̃ = h + ψ A_ij·0 = h bit for bit (A_ij is finite where r² > 0): A_ij, c_ij and the QP
        // are not needed. On the paper preset that is nearly every step. (The distances are
        // computed again in the loop below rather than kept for it: keeping them, one pass of
        // distances, h and b and a second of gradients, made crossing N = 3 slower:
        // BENCHMARKS.md.)
        let idle = !goal_nominal && k < sc.steps && {
            let mut busy = 0u32;
            for &(i, j) in &PAIRS[..P] {
                let (_, r2, h) = pair_terms(&x[i], &x[j], d_s2);
                busy |=
                    mask::<L>(|l| -kc.alpha * h[l] + kc.margin * r2[l].sqrt() > 0.0 || r2[l] <= 0.0 || r2[l].is_nan());
            }
            busy == 0
        };
        // Pair terms at x_k, then the constraints of step k.
        for p in 0..P {
            let (i, j) = PAIRS[p];
            let (dv, r2, hp) = pair_terms(&x[i], &x[j], d_s2);
            acc.min_r2 = lanes::<L>(|l| acc.min_r2[l].min(r2[l]));
            acc.max_r2 = lanes::<L>(|l| acc.max_r2[l].max(r2[l]));
            h[p] = hp;
            // After the last step only the distances count.
            if idle || k == sc.steps {
                continue;
            }
            (a_vec[p], c_vec[p], b[p]) = build_constraint(&kc, &dv, &r2, &hp);
        }
        if k == sc.steps {
            break;
        }

        let mut u_nom = [[[0.0; L]; D]; A];
        if goal_nominal {
            for i in 0..A {
                u_nom[i] = nominal_control(&kc, &x[i], &goal[i]);
            }
        }

        // The QP on every lane at once (its fast path, u_nom meeting every constraint, is the
        // common case and costs one vector test per pair).
        let mut u = [[[0.0; L]; D]; A];
        let solved = if idle {
            u32::MAX
        } else {
            solve_lanes::<A, P, D, L>(&LaneQp { pairs, u_nom: &u_nom, c: &c_vec, b: &b }, u32::MAX, &mut u)
        };
        if solved != u32::MAX {
            for l in 0..L {
                acc.failures[l] += u32::from(solved >> l & 1 == 0);
            }
        }

        // h̃ = h + ψ A·(u_i − u_j), and its extremes.
        for p in 0..P {
            let (i, j) = PAIRS[p];
            let ht = if idle {
                h[p]
            } else {
                let du: [Lanes<L>; D] = per_dim(|e| lanes::<L>(|l| u[i][e][l] - u[j][e][l]));
                let s = dot(&a_vec[p], &du);
                lanes::<L>(|l| h[p][l] + kc.psi * s[l])
            };
            acc.htilde_extremes(k, p, ht);
        }

        let noise = streams.noise_all::<A, D>(k as u32, w_bar);
        let bad = state_update(&kc, velocity_noise, &mut x, &u, &noise);
        let mut stopped = 0u32;
        for l in 0..L {
            stopped |= u32::from(running[l] & bad[l]) << l;
        }
        if stopped != 0 {
            while stopped != 0 {
                let l = stopped.trailing_zeros() as usize;
                stopped &= stopped - 1;
                running[l] = false;
                results[l] = Some(acc.summary(l, index[l], d_s2, true));
            }
            if !running.iter().any(|&r| r) {
                break;
            }
        }
    }

    for l in 0..count {
        if running[l] {
            results[l] = Some(acc.summary(l, index[l], d_s2, false));
        }
    }
    out.extend(results.into_iter().take(count).flatten());
}

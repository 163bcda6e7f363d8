//! One rollout of the closed loop (docs/design.md §1–3): nominal control, the ψ-CBF constraints, the QP,
//! h̃, and the noisy state update, in f64. Generic over the QP solver, so the `cpu` (closed form)
//! and `reference` (Clarabel) backends run the very same loop.

pub(crate) mod exp;
pub(crate) mod lanes;
pub(crate) mod scene;

use crate::qp::{PairConstraint, Qp, QpSolver, Vec3};
use crate::rng::{sample_initial_into, InitShape, Stream};
use crate::scenario::{Init, NoiseForm, Nominal, Scenario, MAX_AGENTS};
use serde::Serialize;

/// Extremes of h̃_ij(x_k, u_k) over k = 0 … K−1 for one pair.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PairExtremes {
    /// min_k h̃_ij.
    pub hmin: f64,
    /// max_k h̃_ij.
    pub hmax: f64,
}

/// The per-pair extremes of one rollout: inline up to three pairs (N ≤ 3, the cpu and gpu
/// backends), so that producing a summary allocates nothing on the hot paths; on the heap
/// beyond (the reference backend's N ≤ 32). Derefs to a slice; compares and prints as the
/// slice, whatever the unused slots hold.
#[derive(Clone)]
pub enum Pairs {
    /// Up to three pairs, in place.
    Inline {
        /// Pairs in use.
        len: u8,
        /// The pairs; the first `len` hold values.
        items: [PairExtremes; 3],
    },
    /// Any number of pairs.
    Heap(Vec<PairExtremes>),
}

impl Pairs {
    /// `n` copies of `value`.
    pub fn filled(n: usize, value: PairExtremes) -> Self {
        Self::from_fn(n, |_| value)
    }

    /// The pairs `f(0)`, …, `f(n − 1)`: in place up to `INLINE` (every closed-form scenario), on
    /// the heap beyond.
    pub fn from_fn(n: usize, f: impl Fn(usize) -> PairExtremes) -> Self {
        if n <= Self::INLINE {
            Pairs::Inline {
                len: n as u8,
                items: std::array::from_fn(|p| if p < n { f(p) } else { PairExtremes { hmin: 0.0, hmax: 0.0 } }),
            }
        } else {
            Pairs::Heap((0..n).map(f).collect())
        }
    }

    /// The most pairs held in place.
    pub const INLINE: usize = crate::scenario::INLINE_PAIRS;
}

impl std::ops::Deref for Pairs {
    type Target = [PairExtremes];
    fn deref(&self) -> &[PairExtremes] {
        match self {
            Pairs::Inline { len, items } => &items[..*len as usize],
            Pairs::Heap(v) => v,
        }
    }
}

impl std::ops::DerefMut for Pairs {
    fn deref_mut(&mut self) -> &mut [PairExtremes] {
        match self {
            Pairs::Inline { len, items } => &mut items[..*len as usize],
            Pairs::Heap(v) => v,
        }
    }
}

impl std::fmt::Debug for Pairs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl PartialEq for Pairs {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl FromIterator<PairExtremes> for Pairs {
    fn from_iter<I: IntoIterator<Item = PairExtremes>>(iter: I) -> Self {
        let mut it = iter.into_iter();
        let mut items = [PairExtremes { hmin: 0.0, hmax: 0.0 }; 3];
        for len in 0..=3 {
            match it.next() {
                None => return Pairs::Inline { len: len as u8, items },
                Some(p) if len < 3 => items[len] = p,
                Some(p) => return Pairs::Heap(items.into_iter().chain([p]).chain(it).collect()),
            }
        }
        unreachable!("the loop returns by its fourth item")
    }
}

impl<'a> IntoIterator for &'a Pairs {
    type Item = &'a PairExtremes;
    type IntoIter = std::slice::Iter<'a, PairExtremes>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

impl Serialize for Pairs {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.iter())
    }
}

// The held batch's memory, as the scenario's checks count it.
const _: () = assert!(std::mem::size_of::<RolloutSummary>() as u64 == crate::scenario::RECORD_BYTES);
const _: () = assert!(std::mem::size_of::<PairExtremes>() as u64 == crate::scenario::PAIR_BYTES);

/// What one rollout reports (docs/design.md §3), identical in meaning on every backend.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RolloutSummary {
    /// Global rollout index p (docs/design.md §4).
    pub index: u64,
    /// Per pair, in the order (0,1), (0,2), …, (1,2), …
    pub pairs: Pairs,
    /// Some h̃_ij < 0: the paper's event V^(p). Also set, conservatively, for a rollout whose
    /// state became non-finite or whose initial configuration could not be drawn.
    pub violated: bool,
    /// Some ‖x_i − x_j‖ < d_s at k = 0 … K.
    pub collided: bool,
    /// min over k = 0 … K and pairs of ‖x_i − x_j‖.
    pub min_distance: f64,
    /// min over k = 0 … K and a scene's obstacles and walls of their h (+∞ without any).
    pub min_clearance: f64,
    /// Steps whose QP was not solved (the control applied was the solver's best attempt); one
    /// makes the rollout an event (`failed`).
    pub solver_failures: u32,
    /// A NaN or infinity appeared; the rollout stopped there.
    pub nonfinite: bool,
    /// No valid initial configuration within the sampler's attempts; nothing was simulated.
    pub init_failed: bool,
    /// min over pairs of h̃_ij(x_0, u_0): Theorem 2's h_min, for the plug-in bound.
    pub h0_min: f64,
    /// max over pairs and k = 0 … K of r² = ‖x_i − x_j‖²: sup ‖∇h‖² = 4 r² for the plug-in σ².
    pub max_r2: f64,
    /// max over pairs and steps of |h̃_ij(k+1) − h̃_ij(k)|: the plug-in increment bound c.
    pub max_step_change: f64,
    /// Run again in f64 on the cpu by an f32 backend (a QP of its missed the f32 check, or the
    /// driver cut its dispatch): the record is then the cpu backend's, flag aside.
    pub rerun_f64: bool,
}

impl RolloutSummary {
    /// What a rollout whose initial configuration could not be drawn reports (nothing was
    /// simulated; counted as violating); also the starting point of every accumulation.
    pub fn init_failed(index: u64, pairs: usize) -> Self {
        RolloutSummary {
            index,
            pairs: Pairs::filled(pairs, PairExtremes { hmin: f64::INFINITY, hmax: f64::NEG_INFINITY }),
            violated: true,
            collided: false,
            min_distance: f64::INFINITY,
            min_clearance: f64::INFINITY,
            solver_failures: 0,
            nonfinite: false,
            init_failed: true,
            h0_min: f64::INFINITY,
            max_r2: 0.0,
            max_step_change: 0.0,
            rerun_f64: false,
        }
    }

    /// Whether the controller did not compute this rollout to its end: a step whose QP was not
    /// solved, a non-finite value, or no initial configuration. Such a rollout is an event for
    /// every event type, with Z_p = 0 (docs/design.md §3): a certificate never rests on a step the
    /// controller did not compute.
    pub fn failed(&self) -> bool {
        self.solver_failures > 0 || self.nonfinite || self.init_failed
    }

    /// min over pairs of hmin_ij.
    pub fn hmin(&self) -> f64 {
        self.pairs.iter().map(|p| p.hmin).fold(f64::INFINITY, f64::min)
    }
}

/// What an observer sees at each step k (for `--trace`); `u` and `u_nom` are None at k = K.
pub struct StepView<'a> {
    /// k.
    pub step: usize,
    /// x_k, per agent.
    pub x: &'a [Vec3],
    /// u_k, the QP's solution applied.
    pub u: Option<&'a [Vec3]>,
    /// The nominal control at k.
    pub u_nom: Option<&'a [Vec3]>,
}

/// Pair p of the first pairs in docs/design.md §8 order — (0,1), (0,2), …, (0,N−1), (1,2), … — as a
/// constant table of `P` pairs of `agents` agents: with `pair_list`, the one source of the pair
/// order (the lane loop's pairs, the shaders' `pair_i`/`pair_j` for N ≤ 3 and `PAIR_FIRST` for
/// swarms in the generated header, the CSV columns).
pub const fn pair_table<const P: usize>(agents: usize) -> [(usize, usize); P] {
    let mut out = [(0, 1); P];
    let mut p = 1;
    while p < P {
        out[p] = next_pair(out[p - 1], agents);
        p += 1;
    }
    out
}

use crate::scenario::next_pair;
pub(crate) use crate::scenario::pair_list;

/// The init shape of a scenario, in the f32 the sampler uses.
pub fn init_shape(sc: &Scenario) -> InitShape {
    match sc.init {
        Init::Box => InitShape::Box { lo: sc.box_lo as f32, hi: sc.box_hi as f32 },
        Init::Circle => InitShape::Circle { radius: sc.radius as f32 },
        // Listed starts are the scene's own (`scene::draw_starts`); a box stands in for the
        // kernels' shape, never drawn from.
        Init::Listed | Init::Arena => InitShape::Box { lo: sc.box_lo as f32, hi: sc.box_hi as f32 },
    }
}

fn widen(v: &[f32; 3]) -> Vec3 {
    Vec3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]))
}

// One step of the closed loop is the same recipe in the three implementations — this scalar
// loop, the lane loop (lanes.rs) and the WGSL kernel (shaders/step.wgsl) — with pieces of the
// same names: `pair_terms` (d, r², h of a pair), `build_constraint` (A_ij, c_ij, b_ij),
// `nominal_control`, the QP, `htilde_extremes` (h̃ and its extremes), `state_update`. The scalar
// loop runs lanes.rs's `pair_terms` and `build_constraint` on eight pairs at a time.

/// u_nom,i = sat_vmax(k_p (g_i − x_i)) or 0 (docs/design.md §2).
fn nominal_control(sc: &Scenario, x: &Vec3, goal: &Vec3) -> Vec3 {
    match sc.nominal {
        Nominal::Zero => Vec3::ZERO,
        Nominal::Goal => {
            let mut u = (*goal - *x) * sc.kp;
            let n = u.length();
            if n > sc.v_max {
                let s = sc.v_max / n;
                u *= s;
            }
            u
        }
    }
}

/// The terms of every pair at state `x`: h_ij into `h`, A_ij into `a_vec`, and the QP
/// constraint c_ij, b_ij into `cons` (whose i, j are set). Returns the smallest and largest r².
/// Eight pairs at a time are the lanes of the lane loop's own pieces (each lane the same
/// operations in the same order as one pair alone), so both loops run one recipe.
pub fn step_terms(
    sc: &Scenario,
    x: &[Vec3],
    cons: &mut [PairConstraint],
    a_vec: &mut [Vec3],
    h: &mut [f64],
) -> (f64, f64) {
    const L: usize = 8;
    let kc = lanes::StepConsts::new(sc);
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for ((chunk, a_out), h_out) in cons.chunks_mut(L).zip(a_vec.chunks_mut(L)).zip(h.chunks_mut(L)) {
        let (mut xi, mut xj) = ([[0.0; L]; 3], [[0.0; L]; 3]);
        for (l, c) in chunk.iter().enumerate() {
            for e in 0..3 {
                xi[e][l] = x[c.i][e];
                xj[e][l] = x[c.j][e];
            }
        }
        let (dv, r2, hp) = lanes::pair_terms(&xi, &xj, kc.d_s2);
        let (a, cv, b) = lanes::build_constraint(&kc, &dv, &r2, &hp);
        for (l, c) in chunk.iter_mut().enumerate() {
            lo = lo.min(r2[l]);
            hi = hi.max(r2[l]);
            h_out[l] = hp[l];
            a_out[l] = Vec3::new(a[0][l], a[1][l], a[2][l]);
            c.c = Vec3::new(cv[0][l], cv[1][l], cv[2][l]);
            c.b = b[l];
        }
    }
    (lo, hi)
}

/// h̃_ij = h_ij + ψ A_ijᵀ (u_i − u_j) (paper eq. 2) of every pair, from the step's `terms`
/// (constraints, h, A), into the rollout's extremes: hmin, hmax, the smallest h̃ at k = 0, the
/// largest one-step change.
#[inline(always)]
fn htilde_extremes(
    psi: f64,
    k: usize,
    (cons, h, a_vec): (&[PairConstraint], &[f64], &[Vec3]),
    u: &[Vec3],
    prev_ht: &mut [f64],
    out: &mut RolloutSummary,
) {
    for (p, c) in cons.iter().enumerate() {
        let ht = h_tilde(psi, c, h[p], a_vec[p], u);
        let e = &mut out.pairs[p];
        e.hmin = e.hmin.min(ht);
        e.hmax = e.hmax.max(ht);
        if k == 0 {
            out.h0_min = out.h0_min.min(ht);
        } else {
            out.max_step_change = out.max_step_change.max((ht - prev_ht[p]).abs());
        }
        prev_ht[p] = ht;
    }
}

/// x_{k+1} = x_k + Δt (u + w) (or Δt u + w) with step k's noise; false if a number is not finite.
#[inline(always)]
fn state_update(sc: &Scenario, stream: &Stream, k: usize, x: &mut [Vec3], u: &[Vec3]) -> bool {
    let mut finite = true;
    for i in 0..x.len() {
        let w = widen(&stream.noise(k as u32, i as u32, sc.dim, sc.w_bar as f32));
        for d in 0..sc.dim {
            x[i][d] += match sc.noise_form {
                NoiseForm::Velocity => sc.dt * (u[i][d] + w[d]),
                NoiseForm::Displacement => sc.dt * u[i][d] + w[d],
            };
            finite &= x[i][d].is_finite() && u[i][d].is_finite();
        }
    }
    finite
}

/// Empty constraints for every pair of `agents`, in docs/design.md §8 order.
pub fn pair_constraints(agents: usize) -> Vec<PairConstraint> {
    pair_list(agents).into_iter().map(|(i, j)| PairConstraint { i, j, c: Vec3::ZERO, b: 0.0 }).collect()
}

const MAX_PAIRS: usize = crate::scenario::pair_count(MAX_AGENTS);

/// Every barrier of a scenario, for a step's terms from outside the rollout loop (`replay`):
/// the paper model's pairs (`step_terms`), or a scene's resolved geometry.
pub(crate) enum Barriers<'a> {
    /// The paper model's pairs.
    Pairs(&'a Scenario),
    /// A scene's barriers.
    Scene(scene::Geometry),
}

impl<'a> Barriers<'a> {
    /// The barriers of `sc`.
    pub(crate) fn of(sc: &'a Scenario) -> Self {
        if sc.has_scene() {
            Barriers::Scene(scene::Geometry::of(sc))
        } else {
            Barriers::Pairs(sc)
        }
    }

    /// The constraints in report order (i, j set; j = i for a one-agent barrier).
    pub(crate) fn constraints(&self) -> Vec<PairConstraint> {
        match self {
            Barriers::Pairs(sc) => pair_constraints(sc.agents),
            Barriers::Scene(g) => g.constraints(),
        }
    }

    /// Every barrier's terms at `x`.
    pub(crate) fn terms(&self, x: &[Vec3], cons: &mut [PairConstraint], a_vec: &mut [Vec3], h: &mut [f64]) {
        match self {
            Barriers::Pairs(sc) => {
                step_terms(sc, x, cons, a_vec, h);
            }
            Barriers::Scene(g) => {
                g.terms(x, cons, a_vec, h);
            }
        }
    }
}

/// h̃ = h + ψ Aᵀ(u_i − u_j) (paper eq. 2) of constraint `c`'s barrier; a one-agent barrier's
/// partner (an obstacle, a wall) does not move.
#[inline(always)]
pub(crate) fn h_tilde(psi: f64, c: &PairConstraint, h: f64, a: Vec3, u: &[Vec3]) -> f64 {
    let partner = if c.j == c.i { Vec3::ZERO } else { u[c.j] };
    h + psi * a.dot(u[c.i] - partner)
}

/// Runs rollout `index` of `sc` with `solver`; `observer` sees every step (used by `--trace`).
pub fn simulate<S: QpSolver + ?Sized>(
    sc: &Scenario,
    index: u64,
    solver: &mut S,
    observer: Option<&mut dyn FnMut(StepView)>,
) -> RolloutSummary {
    if sc.has_scene() {
        return simulate_scene(sc, index, solver, observer);
    }
    // The state lives in fixed-size arrays (no allocation in the loop); small N gets small ones.
    if sc.agents <= 3 {
        simulate_in::<S, 3, 3>(sc, index, solver, observer)
    } else if sc.agents <= 8 {
        simulate_in::<S, 8, 28>(sc, index, solver, observer)
    } else {
        simulate_in::<S, MAX_AGENTS, MAX_PAIRS>(sc, index, solver, observer)
    }
}

/// The paper model's rollout: pairs only, in arrays of `A` agents and `P` pairs.
fn simulate_in<S: QpSolver + ?Sized, const A: usize, const P: usize>(
    sc: &Scenario,
    index: u64,
    solver: &mut S,
    observer: Option<&mut dyn FnMut(StepView)>,
) -> RolloutSummary {
    let n_agents = sc.agents;
    let n_pairs = sc.pairs();
    let stream = Stream::new(sc.seed, index);
    solver.new_rollout();
    let mut start = [[0.0f32; 3]; A];
    let mut goal32 = [[0.0f32; 3]; A];
    let ok = sample_initial_into(
        &stream,
        sc.dim,
        init_shape(sc),
        sc.min_separation as f32,
        &mut start[..n_agents],
        &mut goal32[..n_agents],
    );

    if !ok {
        return RolloutSummary::init_failed(index, n_pairs);
    }
    let mut x = [Vec3::ZERO; A];
    let mut goals = [Vec3::ZERO; A];
    for i in 0..n_agents {
        x[i] = widen(&start[i]);
        goals[i] = widen(&goal32[i]);
    }
    let mut cons = [PairConstraint { i: 0, j: 0, c: Vec3::ZERO, b: 0.0 }; P];
    let mut p = 0;
    for i in 0..n_agents {
        for j in i + 1..n_agents {
            cons[p].i = i;
            cons[p].j = j;
            p += 1;
        }
    }
    let (mut u, mut u_nom) = ([Vec3::ZERO; A], [Vec3::ZERO; A]);
    let (mut a_vec, mut h, mut prev_ht) = ([Vec3::ZERO; P], [0.0; P], [0.0; P]);
    let d_s2 = sc.d_safe * sc.d_safe;
    let mut terms = |x: &[Vec3], cons: &mut [PairConstraint], a_vec: &mut [Vec3], h: &mut [f64]| {
        let (lo, hi) = step_terms(sc, x, cons, a_vec, h);
        // A pair closer than d_s has h = r² − d_s² < 0 (the collision test r² < d_s²).
        scene::StepExtremes { pair_r2: (lo, hi), min_h: lo - d_s2, clearance: f64::INFINITY }
    };
    let state = Rollout {
        x: &mut x[..n_agents],
        goals: &goals[..n_agents],
        u: &mut u[..n_agents],
        u_nom: &mut u_nom[..n_agents],
        cons: &mut cons[..n_pairs],
        a_vec: &mut a_vec[..n_pairs],
        h: &mut h[..n_pairs],
        prev_ht: &mut prev_ht[..n_pairs],
    };
    rollout_loop(sc, &stream, index, state, &mut terms, solver, observer)
}

/// A scene's rollout: its barriers after the pairs, its starts drawn by `scene::draw_starts`.
fn simulate_scene<S: QpSolver + ?Sized>(
    sc: &Scenario,
    index: u64,
    solver: &mut S,
    observer: Option<&mut dyn FnMut(StepView)>,
) -> RolloutSummary {
    let (n, m) = (sc.agents, sc.barriers());
    let stream = Stream::new(sc.seed, index);
    solver.new_rollout();
    let (mut x, mut goals) = (vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]);
    if !scene::draw_starts(sc, &stream, &mut x, &mut goals) {
        return RolloutSummary::init_failed(index, m);
    }
    let geometry = scene::Geometry::of(sc);
    let mut cons = geometry.constraints();
    let (mut u, mut u_nom) = (vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]);
    let (mut a_vec, mut h, mut prev_ht) = (vec![Vec3::ZERO; m], vec![0.0; m], vec![0.0; m]);
    let mut terms =
        |x: &[Vec3], cons: &mut [PairConstraint], a_vec: &mut [Vec3], h: &mut [f64]| geometry.terms(x, cons, a_vec, h);
    let state = Rollout {
        x: &mut x,
        goals: &goals,
        u: &mut u,
        u_nom: &mut u_nom,
        cons: &mut cons,
        a_vec: &mut a_vec,
        h: &mut h,
        prev_ht: &mut prev_ht,
    };
    rollout_loop(sc, &stream, index, state, &mut terms, solver, observer)
}

/// A rollout's state and each step's barrier terms, one entry a barrier.
struct Rollout<'a> {
    x: &'a mut [Vec3],
    goals: &'a [Vec3],
    u: &'a mut [Vec3],
    u_nom: &'a mut [Vec3],
    cons: &'a mut [PairConstraint],
    a_vec: &'a mut [Vec3],
    h: &'a mut [f64],
    prev_ht: &'a mut [f64],
}

/// Steps k = 0 … K of one rollout from its starts: `terms` gives each step's barriers, the QP
/// filters the nominal control, h̃ and the extremes are recorded, the state moves.
fn rollout_loop<S, T>(
    sc: &Scenario,
    stream: &Stream,
    index: u64,
    st: Rollout,
    terms: &mut T,
    solver: &mut S,
    mut observer: Option<&mut dyn FnMut(StepView)>,
) -> RolloutSummary
where
    S: QpSolver + ?Sized,
    T: FnMut(&[Vec3], &mut [PairConstraint], &mut [Vec3], &mut [f64]) -> scene::StepExtremes,
{
    let Rollout { x, goals, u, u_nom, cons, a_vec, h, prev_ht } = st;
    let mut out =
        RolloutSummary { init_failed: false, violated: false, ..RolloutSummary::init_failed(index, cons.len()) };
    let (mut min_r2, mut min_h) = (f64::INFINITY, f64::INFINITY);
    for k in 0..=sc.steps {
        // Distances at x_k (checked for k = 0 … K), then the constraints of step k.
        let e = terms(x, cons, a_vec, h);
        min_r2 = min_r2.min(e.pair_r2.0);
        out.max_r2 = out.max_r2.max(e.pair_r2.1);
        min_h = min_h.min(e.min_h);
        out.min_clearance = out.min_clearance.min(e.clearance);
        if k == sc.steps {
            if let Some(obs) = observer.as_mut() {
                obs(StepView { step: k, x, u: None, u_nom: None });
            }
            break;
        }
        for i in 0..x.len() {
            u_nom[i] = nominal_control(sc, &x[i], &goals[i]);
        }
        let qp = Qp { dim: sc.dim, u_nom, constraints: cons };
        if !solver.solve(&qp, u) {
            out.solver_failures += 1;
        }
        htilde_extremes(sc.psi, k, (cons, h, a_vec), u, prev_ht, &mut out);
        if let Some(obs) = observer.as_mut() {
            obs(StepView { step: k, x, u: Some(u), u_nom: Some(u_nom) });
        }
        if !state_update(sc, stream, k, x, u) {
            out.nonfinite = true;
            break;
        }
    }

    out.min_distance = min_r2.sqrt();
    out.collided = min_h < 0.0;
    out.violated |= out.nonfinite || out.pairs.iter().any(|p| p.hmin < 0.0 || p.hmin.is_nan());
    out
}

#[cfg(test)]
mod tests {
    use super::{PairExtremes, Pairs};

    #[test]
    fn pairs_hold_any_count_inline_or_not() {
        for n in 0..7 {
            let v: Vec<PairExtremes> = (0..n).map(|k| PairExtremes { hmin: k as f64, hmax: -(k as f64) }).collect();
            let p: Pairs = v.iter().copied().collect();
            assert_eq!(&*p, &v[..]);
            assert_eq!(matches!(p, Pairs::Inline { .. }), n <= 3);
            assert_eq!(serde_json::to_string(&p).unwrap(), serde_json::to_string(&v).unwrap());
            assert_eq!(p, Pairs::Heap(v.clone()), "inline and heap compare by contents");
        }
        let mut f = Pairs::filled(2, PairExtremes { hmin: 1.0, hmax: 2.0 });
        f[1].hmin = 0.5;
        assert_eq!(f.len(), 2);
        assert_eq!(f.iter().map(|p| p.hmin).sum::<f64>(), 1.5);
    }
}

//! The replay check of an f32 run (docs/design.md §9): a seeded sample of distinct rollouts
//! replayed on the f64 reference backend, and the bound on the label disagreement rate.

use crate::backend::Backend;
use crate::certificate::{Certificate, ReplayCheck};
use crate::dynamics::RolloutSummary;
use crate::error::{Error, ParseError};
use crate::scenario::{Scenario, ValidScenario};
use crate::score::{Scorer, REFERENCE_BASE};
use crate::stats;

/// Consecutive rollouts replayed per random start.
const REPLAY_BLOCK: u64 = 32;

/// How a run checks an f32 backend against f64 (`--replay-check`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplayPlan {
    /// Rollouts to replay (at most the run's).
    pub sample: u64,
    /// Add the disagreement bound to the PAC bounds (B, H, CP) and to ε_S.
    pub strict: bool,
}

impl ReplayPlan {
    /// The sample of `--replay-check` when none is given.
    pub(crate) const DEFAULT_SAMPLE: u64 = 256;
}

/// `--replay-check`: a plan, or none (`off`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplayChoice(pub Option<ReplayPlan>);

impl std::str::FromStr for ReplayChoice {
    type Err = ParseError;

    /// `off`, `N`, `strict` or `strict:N`.
    fn from_str(text: &str) -> Result<Self, ParseError> {
        let bad = || ParseError(format!("{text}: expected off, N, strict or strict:N (N ≥ 1)"));
        let num = |s: &str| s.parse::<u64>().ok().filter(|&n| n >= 1).ok_or_else(bad);
        Ok(ReplayChoice(match text {
            "off" => None,
            "strict" => Some(ReplayPlan { sample: ReplayPlan::DEFAULT_SAMPLE, strict: true }),
            t if t.starts_with("strict:") => Some(ReplayPlan { sample: num(&t[7..])?, strict: true }),
            t => Some(ReplayPlan { sample: num(t)?, strict: false }),
        }))
    }
}

/// The blocks a replay check replays: `wanted` distinct rollouts (at most the run's) in blocks of
/// `REPLAY_BLOCK` consecutive indices. The blocks tile the groups' range and the reference
/// batch's (the last block of each may be shorter), and are visited in the seeded order
/// b ↦ (a·b + c) mod B, a permutation of the B blocks (a coprime to B), so no rollout is
/// replayed twice. The choice depends on the seed only, never on outcomes, so the replayed
/// rollouts are i.i.d. like any others. Returns global index ranges, in replay order.
pub fn replay_blocks(seed: u64, groups: u64, refs: u64, wanted: u64) -> Vec<std::ops::Range<u64>> {
    let (bg, br) = (groups.div_ceil(REPLAY_BLOCK), refs.div_ceil(REPLAY_BLOCK));
    let blocks = bg + br;
    if blocks == 0 {
        return Vec::new();
    }
    // a and c from their own Philox counter (rollout index 2⁶⁴ − 1, which no batch uses).
    let r = crate::rng::philox4x32_10([u32::MAX, u32::MAX, 0, 3 << 28], [seed as u32, (seed >> 32) as u32]);
    let (u, v) = ((u64::from(r[0]) << 32) | u64::from(r[1]), (u64::from(r[2]) << 32) | u64::from(r[3]));
    let gcd = |mut x: u64, mut y: u64| {
        while y != 0 {
            (x, y) = (y, x % y);
        }
        x
    };
    // A stride in 1 ..= B − 1 coprime to B (1 always is, so the search ends).
    let mut a = if blocks > 1 { 1 + u % (blocks - 1) } else { 1 };
    while gcd(a, blocks) != 1 {
        a = a % (blocks - 1) + 1;
    }
    let c = v % blocks;
    let mut out = Vec::new();
    let mut left = wanted.min(groups + refs);
    for i in 0..blocks {
        if left == 0 {
            break;
        }
        let b = ((u128::from(a) * u128::from(i) + u128::from(c)) % u128::from(blocks)) as u64;
        let range = if b < bg {
            b * REPLAY_BLOCK..((b + 1) * REPLAY_BLOCK).min(groups)
        } else {
            let j = b - bg;
            REFERENCE_BASE + j * REPLAY_BLOCK..REFERENCE_BASE + ((j + 1) * REPLAY_BLOCK).min(refs)
        };
        let take = (range.end - range.start).min(left);
        out.push(range.start..range.start + take);
        left -= take;
    }
    out
}

/// Replays a seeded sample of the run's distinct rollouts (groups and reference batch; see
/// [`replay_blocks`]) on the f64 reference backend (Clarabel) and compares event labels and
/// margins with `backend`'s (after its near-threshold re-simulation). The sample is the same on
/// every machine; its Clopper–Pearson bound counts the distinct rollouts replayed.
pub fn replay_check(backend: &dyn Backend, cert: &Certificate, plan: ReplayPlan) -> Result<ReplayCheck, Error> {
    let sc = &cert.config;
    let reference = crate::backend::ReferenceBackend::default();
    let fast_scorer = Scorer::with_values(sc, &cert.normalizer_values, backend);
    let exact_scorer = Scorer::with_values(sc, &cert.normalizer_values, &reference);
    let (groups, refs) = ((sc.groups * sc.per_group) as u64, sc.reference_rollouts as u64);
    let (mut disagreements, mut worst, mut replayed) = (0u64, 0.0f64, 0u64);
    // Each rollout is labelled on its own (as a batch of one), the same way on both engines.
    let label = |scorer: &Scorer, s: &mut RolloutSummary| scorer.score(std::slice::from_mut(s)).map(|x| x.x[0]);
    for range in replay_blocks(sc.seed, groups, refs, plan.sample) {
        let mut fast = backend.run(sc, range.clone())?;
        let mut exact = reference.run(sc, range.clone())?;
        replayed += range.end - range.start;
        for (f, e) in fast.iter_mut().zip(exact.iter_mut()) {
            disagreements += u64::from(label(&fast_scorer, f)? != label(&exact_scorer, e)?);
            for (x, y) in f.pairs.iter().zip(&e.pairs) {
                if x.hmin.is_finite() && y.hmin.is_finite() {
                    worst = worst.max((x.hmin - y.hmin).abs() / (1.0 + y.hmin.abs()));
                }
            }
        }
    }
    Ok(ReplayCheck {
        requested: plan.sample,
        sample: replayed,
        disagreements,
        max_margin_difference: worst,
        band: backend.h_tolerance(sc),
        disagreement_upper: stats::clopper_pearson_upper(disagreements, replayed, sc.delta),
        delta: sc.delta,
        strict: plan.strict,
    })
}

/// One step of a replayed rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayStep {
    /// k.
    pub step: usize,
    /// The least distance between two agents at k.
    pub min_distance: f64,
    /// The pair (an index into [`RolloutReplay::barriers`]) at that distance.
    pub closest: usize,
    /// The barrier deepest below h = 0 at k (a collision), if any.
    pub collided: Option<usize>,
    /// h̃ of every pair at k (empty at k = K, where no control is applied).
    pub h_tilde: Vec<f64>,
}

/// A step and a pair: where an event first happens.
pub type FirstAt = Option<(usize, usize)>;

/// One rollout replayed step by step in f64, scored as a run scores it (`psicert replay`).
#[derive(Clone, Debug)]
pub struct RolloutReplay {
    /// The global rollout index.
    pub index: u64,
    /// Where the index lies: a group, the calibration batch or the reference batch.
    pub place: String,
    /// The barriers (pairs, then a scene's obstacles and walls), in the order of every
    /// per-barrier column.
    pub barriers: Vec<crate::scenario::Barrier>,
    /// Every step, k = 0 … K.
    pub steps: Vec<ReplayStep>,
    /// The first step and pair with h̃ < 0.
    pub violation: FirstAt,
    /// The first step and barrier with h < 0 (a pair closer than its radii, an agent in an
    /// obstacle or beyond a wall).
    pub collision: FirstAt,
    /// The first step and pair with h̃/H < θ, H the normaliser the run scores the rollout with.
    pub margin: FirstAt,
    /// Z_p under that normaliser.
    pub z: f64,
    /// The rollout's record.
    pub summary: RolloutSummary,
    /// The trajectory as the `--trace` CSV, its provenance on top.
    pub trace_csv: String,
}

/// Replays rollout `index` of `sc` on an f64 `backend` (cpu or reference), with the normaliser a
/// run would score it with (its group's, the calibration batch's, its own or the fixed one).
pub fn replay_rollout(backend: &dyn Backend, sc: &ValidScenario, index: u64) -> Result<RolloutReplay, Error> {
    use crate::dynamics::{h_tilde, Barriers};
    use crate::scenario::{Barrier, Normalizer};
    backend.check(sc)?;
    let mut counts = crate::score::Counts::default();
    let norm: Option<Vec<f64>> = match sc.normalizer {
        Normalizer::Group => {
            let p = sc.per_group as u64;
            let g = index / p;
            Some(crate::score::batch_hmax(sc.barriers(), &backend.run(sc, g * p..(g + 1) * p)?))
        }
        Normalizer::Rollout => None,
        _ => Some(Scorer::new(backend, sc, &mut counts)?.normalizer_values()),
    };
    let barriers = sc.barrier_list();
    let terms = Barriers::of(sc);
    let mut cons = terms.constraints();
    let (mut a, mut h) = (vec![crate::qp::Vec3::ZERO; cons.len()], vec![0.0; cons.len()]);
    let mut csv = crate::report::Provenance::new(backend, sc).csv_comment() + &crate::report::trace_header(sc.dim);
    let mut steps = Vec::new();
    let summary = backend.trace(sc, index, &mut |v| {
        crate::report::trace_rows(&mut csv, index, sc.dim, &v);
        terms.terms(v.x, &mut cons, &mut a, &mut h);
        // The pairs' distances from their positions; a collision is a barrier's h < 0.
        let (closest, min_distance) = barriers
            .iter()
            .enumerate()
            .filter_map(|(p, b)| match *b {
                Barrier::Pair(i, j) => Some((p, (v.x[i] - v.x[j]).length())),
                _ => None,
            })
            .fold((0, f64::INFINITY), |m, (p, d)| if d < m.1 { (p, d) } else { m });
        // The deepest barrier below 0 (for pairs of equal radii, the closest pair).
        let collided = h
            .iter()
            .enumerate()
            .filter(|(_, &hv)| hv < 0.0)
            .fold(None, |m: Option<(usize, f64)>, (p, &hv)| if m.is_none_or(|m| hv < m.1) { Some((p, hv)) } else { m })
            .map(|m| m.0);
        let h_tilde = match v.u {
            Some(u) => cons.iter().enumerate().map(|(p, c)| h_tilde(sc.psi, c, h[p], a[p], u)).collect(),
            None => Vec::new(),
        };
        steps.push(ReplayStep { step: v.step, min_distance, closest, collided, h_tilde });
    });
    let norm = norm.unwrap_or_else(|| summary.pairs.iter().map(|p| p.hmax).collect());
    let first = |f: &dyn Fn(&ReplayStep) -> Option<usize>| steps.iter().find_map(|s| f(s).map(|p| (s.step, p)));
    let violation = first(&|s| s.h_tilde.iter().position(|&v| v < 0.0));
    let collision = first(&|s| s.collided);
    let margin = first(&|s| s.h_tilde.iter().zip(&norm).position(|(&v, &n)| v / n.max(stats::EPS_N) < sc.theta));
    let z = crate::score::rollout_score(&summary, norm.iter().copied());
    Ok(RolloutReplay {
        index,
        place: rollout_place(sc, index),
        barriers,
        steps,
        violation,
        collision,
        margin,
        z,
        summary,
        trace_csv: csv,
    })
}

/// Where a global rollout index lies in a run: a group, the calibration batch or the reference
/// batch (docs/design.md §5's index ranges).
fn rollout_place(sc: &Scenario, p: u64) -> String {
    use crate::score::CALIBRATION_BASE;
    if p >= REFERENCE_BASE {
        format!("reference rollout {} of the reference batch", p - REFERENCE_BASE)
    } else if p >= CALIBRATION_BASE {
        format!("calibration rollout {} of the calibration batch", p - CALIBRATION_BASE)
    } else {
        format!("group {} of P = {}", p / sc.per_group as u64, sc.per_group)
    }
}

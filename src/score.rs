//! Scoring (docs/design.md §5): the normaliser H_ij (the calibration batch, or fixed, or per group
//! or rollout), the score Z_p, the event X_p and the counts — one scoring loop, [`Scorer::score`],
//! for every caller.

use crate::backend::{Backend, BackendError};
use crate::dynamics::RolloutSummary;
use crate::scenario::{Event, Init, NoiseForm, Normalizer, Num, Scenario, ScenarioError, ValidScenario};
use crate::stats;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The share of a batch's rollouts whose starts may fail to be drawn before the run stops with
/// an error (`ScenarioError::Starts`): such rollouts are events, so a certificate would be one of
/// the sampler rather than of the controller. Judged once a batch has more than
/// `INIT_FAILED_FLOOR` failures, so that a rare failure in a small group is never an error.
pub const MAX_INIT_FAILED_SHARE: f64 = 0.01;
const INIT_FAILED_FLOOR: u64 = 10;

/// Refuses a batch whose failed inits exceed `MAX_INIT_FAILED_SHARE`.
pub fn check_starts(sc: &Scenario, k: &Counts) -> Result<(), BackendError> {
    if k.init_failed <= INIT_FAILED_FLOOR || (k.init_failed as f64) <= MAX_INIT_FAILED_SHARE * k.rollouts as f64 {
        return Ok(());
    }
    Err(ScenarioError::Starts {
        failed: k.init_failed,
        rollouts: k.rollouts,
        percent: 100.0 * MAX_INIT_FAILED_SHARE,
        separation: Num(sc.min_separation),
        room: match sc.init {
            Init::Box => "box (box_lo, box_hi)",
            Init::Circle => "radius",
            Init::Listed => "jitter",
            Init::Arena => "arena",
        },
    }
    .into())
}

/// First index of the calibration batch (docs/design.md §5): disjoint from every group.
pub const CALIBRATION_BASE: u64 = 1 << 62;
/// First index of the reference batch (docs/design.md §5).
pub const REFERENCE_BASE: u64 = 1 << 63;
/// Failures that a run counts instead of hiding.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    /// Rollouts simulated (groups, calibration and reference batches).
    pub rollouts: u64,
    /// QP steps not solved, summed over rollouts.
    pub solver_failures: u64,
    /// Rollouts with at least one failed QP step.
    pub rollouts_with_solver_failures: u64,
    /// Rollouts whose state became non-finite (scored as violating).
    pub nonfinite: u64,
    /// Rollouts whose initial configuration could not be drawn (scored as violating).
    pub init_failed: u64,
    /// f32 rollouts inside the tolerance band of a threshold, re-simulated in f64 before labelling.
    #[serde(default)]
    pub refined_f64: u64,
    /// f32 rollouts run again in f64 on the cpu because a QP of theirs missed its f32 check, or
    /// the driver cut their dispatch (`RolloutSummary::rerun_f64`).
    #[serde(default)]
    pub rerun_f64: u64,
}

impl Counts {
    /// Counts one rollout.
    pub fn add(&mut self, s: &RolloutSummary) {
        self.rollouts += 1;
        self.solver_failures += u64::from(s.solver_failures);
        self.rollouts_with_solver_failures += u64::from(s.solver_failures > 0);
        self.nonfinite += u64::from(s.nonfinite);
        self.init_failed += u64::from(s.init_failed);
        self.rerun_f64 += u64::from(s.rerun_f64);
    }

    /// Adds another set of counts.
    pub fn merge(&mut self, o: &Counts) {
        self.rollouts += o.rollouts;
        self.solver_failures += o.solver_failures;
        self.rollouts_with_solver_failures += o.rollouts_with_solver_failures;
        self.nonfinite += o.nonfinite;
        self.init_failed += o.init_failed;
        self.refined_f64 += o.refined_f64;
        self.rerun_f64 += o.rerun_f64;
    }
}

/// Raises each H_ij in `h` to the rollout's finite hmax_ij (the calibrated and group normalisers).
fn fold_hmax(h: &mut [f64], s: &RolloutSummary) {
    for (m, p) in h.iter_mut().zip(&s.pairs) {
        if p.hmax.is_finite() {
            *m = m.max(p.hmax);
        }
    }
}

/// Per pair, the largest finite hmax over a batch: the group normaliser of that batch.
pub fn batch_hmax(pairs: usize, batch: &[RolloutSummary]) -> Vec<f64> {
    let mut h = vec![f64::NEG_INFINITY; pairs];
    batch.iter().for_each(|s| fold_hmax(&mut h, s));
    h
}

/// Scores rollouts: H_ij per the normaliser, then Z_p and X_p.
pub struct Scorer<'a> {
    sc: &'a ValidScenario,
    /// H_ij, fixed before the groups for calibrated and fixed normalisers.
    fixed: Option<Vec<f64>>,
    /// The relative tolerance bands of the backend whose rollouts are scored (0 for f64), of its
    /// distances and of its h̃ extremes: a rollout inside one of a threshold is re-simulated in
    /// f64 before it is labelled.
    tolerance: f64,
    h_tolerance: f64,
    /// Whether Z_p must be exact, so that the margin's band is re-simulated: always, but for a
    /// scorer of events alone under another event.
    margin_band: bool,
    /// The pairs' collision thresholds (`Scenario::pair_reach2`), for the collision band.
    reach2: (f64, f64),
}

/// A scored batch: each rollout's Z_p and X_p, the events among them, the batch's counts, and
/// how many of its f32 rollouts were re-simulated in f64 first.
#[derive(Clone, Debug, PartialEq)]
pub struct Scored {
    /// Z_p of each rollout.
    pub z: Vec<f64>,
    /// X_p of each rollout.
    pub x: Vec<bool>,
    /// Σ X_p.
    pub events: u64,
    /// The batch's counts (without the f64 re-simulations).
    pub counts: Counts,
    /// f32 rollouts re-simulated in f64 before they were labelled.
    pub refined: u64,
}

impl<'a> Scorer<'a> {
    /// For `calibrated`, runs the calibration batch (its summaries are counted into `counts`).
    pub fn new(backend: &dyn Backend, sc: &'a ValidScenario, counts: &mut Counts) -> Result<Self, BackendError> {
        Self::calibrated(backend, sc, counts, true)
    }

    /// A scorer for the events alone (the sequential procedure, which keeps no Z_p): the
    /// calibration batch is run only for the margin event, the one event that reads the
    /// normaliser.
    pub fn for_events(backend: &dyn Backend, sc: &'a ValidScenario, counts: &mut Counts) -> Result<Self, BackendError> {
        Self::calibrated(backend, sc, counts, sc.event == Event::Margin)
    }

    fn calibrated(
        backend: &dyn Backend,
        sc: &'a ValidScenario,
        counts: &mut Counts,
        calibrate: bool,
    ) -> Result<Self, BackendError> {
        let fixed = match sc.normalizer {
            Normalizer::Calibrated if !calibrate => None,
            Normalizer::Calibrated => {
                let mut h = vec![f64::NEG_INFINITY; sc.barriers()];
                let range = CALIBRATION_BASE..CALIBRATION_BASE + sc.calibration_rollouts as u64;
                let mut batch = Counts::default();
                backend.stream(sc, range, &mut |s| {
                    batch.add(&s);
                    fold_hmax(&mut h, &s);
                })?;
                check_starts(sc, &batch)?;
                counts.merge(&batch);
                // Floored at ε_n, as Z_p floors it (a pair with no finite hmax in the batch gets
                // ε_n, not −∞): the same scores, and a value every file can hold.
                Some(h.into_iter().map(|v| v.max(stats::EPS_N)).collect())
            }
            Normalizer::Fixed(v) => Some(vec![v; sc.barriers()]),
            Normalizer::Group | Normalizer::Rollout => None,
        };
        Ok(Self {
            sc,
            fixed,
            tolerance: backend.tolerance(),
            h_tolerance: backend.h_tolerance(sc),
            margin_band: calibrate,
            reach2: sc.pair_reach2(),
        })
    }

    /// A scorer with the normaliser values of an earlier run (no calibration batch is re-run),
    /// for the rollouts of `backend`.
    pub fn with_values(sc: &'a ValidScenario, values: &[f64], backend: &dyn Backend) -> Self {
        let fixed = matches!(sc.normalizer, Normalizer::Calibrated | Normalizer::Fixed(_)).then(|| values.to_vec());
        Self {
            sc,
            fixed,
            tolerance: backend.tolerance(),
            h_tolerance: backend.h_tolerance(sc),
            margin_band: true,
            reach2: sc.pair_reach2(),
        }
    }

    /// Whether an f32 summary lies inside the tolerance band of a threshold its label depends on:
    /// distance = d_s (collision), h̃ = 0 (violation), h̃ = θ·H_ij where its score can cross θ
    /// (margin, `margin_can_flip`). With the group normaliser, which needs the whole batch, any
    /// summary counts as inside (`prepare` passes the batch's H).
    #[cfg(test)]
    pub fn in_band(&self, s: &RolloutSummary) -> bool {
        self.in_band_of(s, None)
    }

    fn in_band_of(&self, s: &RolloutSummary, group_h: Option<&[f64]>) -> bool {
        if s.rerun_f64 {
            // Already the f64 record.
            return false;
        }
        let near = |x: f64, t: f64, tol: f64| (x - t).abs() <= tol * (1.0 + x.abs().max(t.abs()));
        // The collision threshold of the pairs: d_s², or a scene's (r_i + r_j)², any of them
        // (the record keeps the least distance, not its pair), and a scene's clearance at 0.
        let (lo2, hi2) = self.reach2;
        let r2 = s.min_distance * s.min_distance;
        let collision_near = near(r2, lo2, self.tolerance)
            || near(r2, hi2, self.tolerance)
            || (lo2 < r2 && r2 < hi2)
            || (s.min_clearance.is_finite() && near(s.min_clearance, 0.0, self.tolerance));
        // A failed f32 rollout (an unsolved step, an overflow) is an event, which the f64 system
        // might not have: re-simulated, so that its label is the f64 one.
        if s.solver_failures > 0
            || s.nonfinite
            || collision_near
            || s.pairs.iter().any(|p| near(p.hmin, 0.0, self.h_tolerance))
        {
            return true;
        }
        if !self.margin_band {
            return false;
        }
        // H, and whether it is itself an f32 value (a batch's or the rollout's largest hmax).
        match (&self.fixed, self.sc.normalizer) {
            (Some(h), _) => self.margin_can_flip(s, |k| h[k], false),
            // A rollout whose hmax_k could be the batch's f64 largest is re-simulated, so that
            // the batch's H is the f64 one after `prepare` (many rollouts with a wide band).
            (None, Normalizer::Group) => group_h.is_none_or(|h| {
                let t = 2.0 * self.h_bound();
                // (NaN counts as near.)
                s.pairs.iter().zip(h).any(|(p, &hk)| p.hmax >= hk - t * (1.0 + hk.abs()) || p.hmax.is_nan())
                    || self.margin_can_flip(s, |k| h[k], true)
            }),
            (None, _) => self.margin_can_flip(s, |k| s.pairs[k].hmax, true),
        }
    }

    /// The h̃ tolerance as a bound from the f32 value: tol(1 + |x_f64|) ≤ tol(1 + |x_f32|)/(1 − tol).
    fn h_bound(&self) -> f64 {
        self.h_tolerance / (1.0 - self.h_tolerance)
    }

    /// Whether the f64 margin label of a summary could differ from its f32 one, the score
    /// z = min_k r_k, r_k = hmin_k / H_k, against θ. Each r_k is off by at most e_k, from the
    /// tolerance of hmin_k and, where H is an f32 value too (the rollout's own hmax, or the f32
    /// batch's largest, which re-simulation moves to the f64 one), of H_k. Then the f64 score lies
    /// in [z − max_{k ∈ C} e_k, z + e_{k*}], k* the pair that attains z and C the pairs whose ratio
    /// could fall to z (r_k − e_k ≤ z), and a flip needs θ in there and some r_k within e_k of
    /// θ. Asking both keeps a wide band narrow where the score is set by one pair far from θ
    /// while others pass near it (a swarm has hundreds of pairs).
    fn margin_can_flip(&self, s: &RolloutSummary, h: impl Fn(usize) -> f64, h_is_f32: bool) -> bool {
        if s.violated {
            // z = 0 either way unless the violation itself flips (the band at h̃ = 0 decides).
            return false;
        }
        let tol = self.h_bound();
        let ratio_err = |k: usize| {
            let (hm, hk) = (s.pairs[k].hmin, h(k).max(stats::EPS_N));
            let r = hm / hk;
            let dh = if h_is_f32 { tol * (1.0 + hk.abs()) } else { 0.0 };
            let e = (tol * (1.0 + hm.abs()) + r.abs() * dh) / (hk - dh);
            (r, if hk > dh { e } else { f64::INFINITY })
        };
        let theta = self.sc.theta;
        let (mut z, mut e_star, mut pair_near) = (f64::INFINITY, 0.0f64, false);
        for k in 0..s.pairs.len() {
            let (r, e) = ratio_err(k);
            if r < z || r.is_nan() {
                (z, e_star) = (r, e);
            }
            pair_near |= (r - theta).abs() <= e || r.is_nan() || e.is_nan();
        }
        if !z.is_finite() {
            return true;
        }
        if !pair_near {
            return false;
        }
        let e_low = (0..s.pairs.len()).map(ratio_err).filter(|&(r, e)| r - e <= z).fold(0.0f64, |a, (_, e)| a.max(e));
        z - e_low <= theta && theta <= z + e_star
    }

    /// For an f32 backend, replaces every summary inside the tolerance band of a threshold by
    /// the f64 cpu backend's (the same rollout index); returns how many were replaced. The
    /// re-simulations run in parallel (with the group normaliser and the swarm's band they are
    /// most of a batch).
    pub fn prepare(&self, batch: &mut [RolloutSummary]) -> u64 {
        if self.tolerance == 0.0 {
            return 0;
        }
        let group_h = (self.fixed.is_none() && matches!(self.sc.normalizer, Normalizer::Group))
            .then(|| batch_hmax(self.sc.barriers(), batch));
        let flagged: Vec<usize> =
            (0..batch.len()).filter(|&k| self.in_band_of(&batch[k], group_h.as_deref())).collect();
        let redone: Vec<RolloutSummary> =
            flagged.par_iter().map(|&k| crate::backend::cpu::rollout_f64(self.sc, batch[k].index, None)).collect();
        for (&k, s) in flagged.iter().zip(redone) {
            batch[k] = s;
        }
        flagged.len() as u64
    }

    /// The one scoring loop: near-threshold f32 rollouts re-simulated in f64, then Z_p (the batch
    /// scored together: a group, or the reference batch), X_p, the events and the counts.
    pub fn score(&self, batch: &mut [RolloutSummary]) -> Result<Scored, BackendError> {
        let refined = self.prepare(batch);
        let z = self.scores(batch);
        let x: Vec<bool> = batch.iter().zip(&z).map(|(s, &z)| self.event(s, z)).collect();
        let mut counts = Counts::default();
        batch.iter().for_each(|s| counts.add(s));
        check_starts(self.sc, &counts)?;
        Ok(Scored { events: x.iter().filter(|&&e| e).count() as u64, z, x, counts, refined })
    }

    /// H_ij of a calibrated or fixed normaliser (empty otherwise).
    pub fn normalizer_values(&self) -> Vec<f64> {
        self.fixed.clone().unwrap_or_default()
    }

    /// Z_p of each rollout of a batch scored together (a group, or the reference batch).
    pub fn scores(&self, batch: &[RolloutSummary]) -> Vec<f64> {
        let norm = match (&self.fixed, self.sc.normalizer) {
            (Some(h), _) => Some(h.clone()),
            (None, Normalizer::Group) => Some(batch_hmax(self.sc.barriers(), batch)),
            _ => None,
        };
        batch
            .iter()
            .map(|s| match &norm {
                Some(h) => rollout_score(s, h.iter().copied()),
                None => rollout_score(s, s.pairs.iter().map(|p| p.hmax)),
            })
            .collect()
    }

    /// X_p for one rollout with score z. A failed rollout (a solver failure, a non-finite value,
    /// a failed init) is an event whatever the event type (docs/design.md §3).
    pub fn event(&self, s: &RolloutSummary, z: f64) -> bool {
        let base = match self.sc.event {
            Event::Margin => z < self.sc.theta,
            Event::Violation => s.violated,
            Event::Collision => s.collided,
        };
        base || s.failed()
    }
}

/// Z_p of one rollout with normaliser values `norm` (paper eq. 9): 0 for a violating or a
/// failed rollout (docs/design.md §3), else the clamped smallest ratio hmin_ij / H_ij.
pub fn rollout_score(s: &RolloutSummary, norm: impl IntoIterator<Item = f64>) -> f64 {
    stats::margin_score(s.violated || s.failed(), s.pairs.iter().map(|p| p.hmin), norm)
}

/// The plug-in constants of Theorem 2 over a batch: (h_min, σ², c), from the rollouts that ran
/// to their end with finite numbers. With none, h_min = 0 (the bound is then vacuous, 1), so
/// that every constant is a finite number.
fn plugin_constants(sc: &Scenario, batch: &[RolloutSummary]) -> (f64, f64, f64) {
    let ok = batch.iter().filter(|s| !s.init_failed && !s.nonfinite);
    let finite = |v: f64| v.is_finite().then_some(v);
    let h_min = ok.clone().filter_map(|s| finite(s.h0_min)).fold(f64::INFINITY, f64::min);
    let h_min = if h_min.is_finite() { h_min } else { 0.0 };
    let max_r2 = ok.clone().filter_map(|s| finite(s.max_r2)).fold(0.0, f64::max);
    let c = ok.filter_map(|s| finite(s.max_step_change)).fold(0.0, f64::max);
    // The noise enters as Δt·w in the velocity form and as w in the displacement form.
    let step = match sc.noise_form {
        NoiseForm::Velocity => sc.dt,
        NoiseForm::Displacement => 1.0,
    };
    (h_min, stats::theorem2_sigma2(sc.w_bar, max_r2, step), c)
}

/// What scoring one group yields, before its bounds.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupScore {
    /// Events c_k among the group's P rollouts.
    pub events: u64,
    /// Support constraints d_k of the group's scenario program.
    pub support: usize,
    /// Smallest Z_p of the group.
    pub z_min: f64,
    /// Plug-in constants of Theorem 2 (h_min, σ², c) and its bound.
    pub plugin_h_min: f64,
    /// σ² of Theorem 2 (docs/design.md §5.3).
    pub plugin_sigma2: f64,
    /// The largest observed change of h̃ in one step.
    pub plugin_c: f64,
    /// The plug-in Theorem 2 bound.
    pub plugin: f64,
    /// The group's counts.
    pub counts: Counts,
}

/// What a group adds to its scored batch: the support constraints and the plug-in constants.
pub fn score_group(sc: &Scenario, batch: &[RolloutSummary], scored: &Scored) -> GroupScore {
    let (h_min, sigma2, c) = plugin_constants(sc, batch);
    let z = &scored.z;
    GroupScore {
        events: scored.events,
        support: stats::support_constraints(z, sc.theta),
        z_min: z.iter().copied().fold(f64::INFINITY, f64::min),
        plugin_h_min: h_min,
        plugin_sigma2: sigma2,
        plugin_c: c,
        plugin: stats::theorem2_bound(h_min, sigma2, c, sc.steps, sc.barriers()),
        counts: scored.counts,
    }
}

#[cfg(test)]
mod tests {
    use super::Scorer;

    /// A scorer of f32 rollouts (distance tolerance 1e-4, the h̃ tolerance given), every band on.
    fn test_scorer<'a>(sc: &'a crate::ValidScenario, fixed: Option<Vec<f64>>, h_tolerance: f64) -> Scorer<'a> {
        Scorer { sc, fixed, tolerance: 1e-4, h_tolerance, margin_band: true, reach2: sc.pair_reach2() }
    }
    use crate::dynamics::{PairExtremes, Pairs, RolloutSummary};
    use crate::scenario::{Event, Normalizer, Scenario};
    use rand::prelude::*;
    use rand::rngs::StdRng;

    fn summary(hmin: &[f64]) -> RolloutSummary {
        let hmax: Vec<f64> = hmin.iter().map(|h| h + 5.0).collect();
        summary_with(hmin, &hmax)
    }

    fn summary_with(hmin: &[f64], hmax: &[f64]) -> RolloutSummary {
        RolloutSummary {
            init_failed: false,
            violated: hmin.iter().any(|&h| h < 0.0),
            min_distance: 10.0,
            pairs: hmin.iter().zip(hmax).map(|(&hmin, &hmax)| PairExtremes { hmin, hmax }).collect::<Pairs>(),
            ..RolloutSummary::init_failed(0, hmin.len())
        }
    }

    /// The band is sound: with every f32 hmin and hmax within the stated tolerance of the f64
    /// one, re-simulating the rollouts in the band (here: taking their f64 summaries, as
    /// `prepare` does) leaves every label equal to the f64 system's. Batches of 40 rollouts of
    /// 28 pairs, some pairs near the threshold, now and then one far below θ·H that sets the
    /// score; a calibrated (fixed), the group and the per-rollout normaliser; the swarm's h̃
    /// tolerance and 1e-4; margin and violation events.
    #[test]
    fn re_simulating_the_band_leaves_every_label_exact() {
        let mut rng = StdRng::seed_from_u64(17);
        let cases = [
            (2e-2, Event::Margin, Normalizer::Calibrated),
            (1e-4, Event::Margin, Normalizer::Calibrated),
            (2e-2, Event::Margin, Normalizer::Group),
            (1e-4, Event::Margin, Normalizer::Group),
            (2e-2, Event::Margin, Normalizer::Rollout),
            (2e-2, Event::Violation, Normalizer::Calibrated),
        ];
        for (tol, event, normalizer) in cases {
            let sc = Scenario { agents: 8, theta: 0.1, event, normalizer, ..Scenario::default() }.valid().unwrap();
            let pairs = sc.pairs();
            let h: Vec<f64> = (0..pairs).map(|_| rng.random_range(1.0..100.0)).collect();
            let fixed = matches!(normalizer, Normalizer::Calibrated).then(|| h.clone());
            let scorer = test_scorer(&sc, fixed, tol);
            let (mut flips, mut banded, mut rollouts) = (0, 0, 0);
            for _ in 0..500 {
                let (mut exact, mut approx) = (Vec::new(), Vec::new());
                for _ in 0..40 {
                    let low = rng.random_bool(0.3).then(|| rng.random_range(0..pairs));
                    let top: Vec<f64> = h.iter().map(|&x| x * rng.random_range(0.95..1.0)).collect();
                    let hmin: Vec<f64> = (0..pairs)
                        .map(|k| match (rng.random_range(0..10), event) {
                            _ if Some(k) == low => h[k] * sc.theta * 0.5,
                            (0..=2, Event::Margin) => {
                                h[k] * sc.theta * rng.random_range(1.0 - 9.0 * tol..1.0 + 9.0 * tol)
                            }
                            (0, _) => rng.random_range(-5.0 * tol..5.0 * tol),
                            _ => h[k] * rng.random_range(sc.theta..0.9),
                        })
                        .collect();
                    let off = |x: f64, rng: &mut StdRng| x + tol * (1.0 + x.abs()) * rng.random_range(-1.0..=1.0);
                    let hmin32: Vec<f64> = hmin.iter().map(|&x| off(x, &mut rng)).collect();
                    let top32: Vec<f64> = top.iter().map(|&x| off(x, &mut rng)).collect();
                    exact.push(summary_with(&hmin, &top));
                    approx.push(summary_with(&hmin32, &top32));
                }
                let group_h = scorer.fixed.is_none().then(|| super::batch_hmax(pairs, &approx));
                let mixed: Vec<RolloutSummary> = exact
                    .iter()
                    .zip(&approx)
                    .map(|(e, a)| if scorer.in_band_of(a, group_h.as_deref()) { e.clone() } else { a.clone() })
                    .collect();
                let labels = |batch: &[RolloutSummary]| -> Vec<bool> {
                    batch.iter().zip(scorer.scores(batch)).map(|(s, z)| scorer.event(s, z)).collect()
                };
                let (want, got, raw) = (labels(&exact), labels(&mixed), labels(&approx));
                assert_eq!(
                    want, got,
                    "{normalizer:?} {event:?} tol {tol}: a label differs from the f64 one after the band"
                );
                flips += want.iter().zip(&raw).filter(|(a, b)| a != b).count();
                banded += exact.iter().zip(&mixed).filter(|(e, m)| e == m).count();
                rollouts += exact.len();
            }
            // The test must meet labels that flip without the band, and the band must leave most
            // rollouts alone — except the group normaliser's, whose H is itself an f32 value that
            // moves with the batch (ten times the flips here; with the swarm's wide band nearly
            // every rollout is near the batch's largest hmax of one of its 28 pairs).
            eprintln!(
                "{normalizer:?} {event:?} tol {tol}: {flips} flips without the band, {banded} of {rollouts} in it"
            );
            assert!(flips > 20, "{normalizer:?} {event:?} tol {tol}: only {flips} flips without the band");
            if !matches!(normalizer, Normalizer::Group) {
                assert!(
                    banded < rollouts / 2,
                    "{normalizer:?} {event:?} tol {tol}: {banded} of {rollouts} in the band"
                );
            }
        }
    }

    /// A rollout the controller did not compute to its end — a solver failure, a non-finite
    /// value, a failed init — is an event for every event type, with Z = 0, however safe its
    /// margins and distances look; on an f32 backend it is re-simulated in f64 first.
    #[test]
    fn failed_rollouts_are_events_of_every_type() {
        let safe = || RolloutSummary { min_distance: 10.0, ..summary(&[4.0, 4.0, 4.0]) };
        type Fail = fn(&mut RolloutSummary);
        let failures: [(&str, Fail); 3] = [
            ("solver failure", |s| s.solver_failures = 1),
            ("non-finite", |s| s.nonfinite = true),
            ("init failed", |s| s.init_failed = true),
        ];
        for event in [Event::Margin, Event::Violation, Event::Collision] {
            let sc = Scenario { agents: 3, theta: 0.1, event, ..Scenario::default() }.valid().unwrap();
            let scorer = test_scorer(&sc, Some(vec![10.0; 3]), 1e-4);
            let ok = safe();
            assert!(!scorer.event(&ok, scorer.scores(std::slice::from_ref(&ok))[0]), "{event:?}: a safe rollout");
            assert!(!scorer.in_band(&ok));
            for (name, fail) in failures {
                let mut s = safe();
                fail(&mut s);
                assert!(s.failed(), "{name}");
                let z = scorer.scores(std::slice::from_ref(&s))[0];
                assert_eq!(z, 0.0, "{event:?}, {name}: Z");
                assert!(scorer.event(&s, z), "{event:?}, {name}: not an event");
                if name != "init failed" {
                    assert!(scorer.in_band(&s), "{event:?}, {name}: an f32 failure is re-simulated");
                }
            }
        }
    }

    /// A margin score set far below θ by one pair is not in the band because another pair passes
    /// near θ·H (the swarm's case: hundreds of pairs, a wide band), while a score near θ is.
    #[test]
    fn the_margin_band_follows_the_score() {
        let sc = Scenario { agents: 3, theta: 0.1, event: Event::Margin, ..Scenario::default() }.valid().unwrap();
        let scorer = test_scorer(&sc, Some(vec![10.0; 3]), 1e-2);
        // θ·H = 1: pair 1 passes near it, but z = 0.05 is set by pair 0, far below θ.
        assert!(!scorer.in_band(&summary(&[0.5, 1.005, 3.0])));
        // z = 0.0999, within the band of θ.
        assert!(scorer.in_band(&summary(&[0.999, 2.0, 3.0])));
        // z = 0.105: the f64 score is at least 0.103, above θ.
        assert!(!scorer.in_band(&summary(&[1.05, 2.0, 3.0])));
        // hmin near 0 is in the band of the violation threshold whatever the score.
        assert!(scorer.in_band(&summary(&[0.005, 2.0, 3.0])));
    }
}

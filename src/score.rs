//! Scoring (docs/design.md §5): the normaliser H_ij (the calibration batch, or fixed, or per group
//! or rollout), the score Z_p, the event X_p and the counts — one scoring loop, [`Scorer::score`],
//! for every caller.

use crate::backend::{Backend, BackendError, CpuBackend};
use crate::dynamics::RolloutSummary;
use crate::scenario::{Event, NoiseForm, Normalizer, Scenario};
use crate::stats;
use serde::{Deserialize, Serialize};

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
}

impl Counts {
    /// Counts one rollout.
    pub fn add(&mut self, s: &RolloutSummary) {
        self.rollouts += 1;
        self.solver_failures += u64::from(s.solver_failures);
        self.rollouts_with_solver_failures += u64::from(s.solver_failures > 0);
        self.nonfinite += u64::from(s.nonfinite);
        self.init_failed += u64::from(s.init_failed);
    }

    /// Adds another set of counts.
    pub fn merge(&mut self, o: &Counts) {
        self.rollouts += o.rollouts;
        self.solver_failures += o.solver_failures;
        self.rollouts_with_solver_failures += o.rollouts_with_solver_failures;
        self.nonfinite += o.nonfinite;
        self.init_failed += o.init_failed;
        self.refined_f64 += o.refined_f64;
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
    sc: &'a Scenario,
    /// H_ij, fixed before the groups for calibrated and fixed normalisers.
    fixed: Option<Vec<f64>>,
    /// The relative tolerance band of the backend whose rollouts are scored (0 for f64): a
    /// rollout inside it of a threshold is re-simulated in f64 before it is labelled.
    tolerance: f64,
}

/// What scoring can fail with: re-simulating a rollout in f64.
pub type ScoreResult<T> = Result<T, BackendError>;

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
    pub fn new(backend: &dyn Backend, sc: &'a Scenario, counts: &mut Counts) -> Result<Self, BackendError> {
        let fixed = match sc.normalizer {
            Normalizer::Calibrated => {
                let mut h = vec![f64::NEG_INFINITY; sc.pairs()];
                let range = CALIBRATION_BASE..CALIBRATION_BASE + sc.calibration_rollouts as u64;
                backend.stream(sc, range, &mut |s| {
                    counts.add(&s);
                    fold_hmax(&mut h, &s);
                })?;
                Some(h)
            }
            Normalizer::Fixed(v) => Some(vec![v; sc.pairs()]),
            Normalizer::Group | Normalizer::Rollout => None,
        };
        Ok(Self { sc, fixed, tolerance: backend.tolerance() })
    }

    /// A scorer with the normaliser values of an earlier run (no calibration batch is re-run),
    /// for the rollouts of `backend`.
    pub fn with_values(sc: &'a Scenario, values: &[f64], backend: &dyn Backend) -> Self {
        let fixed = matches!(sc.normalizer, Normalizer::Calibrated | Normalizer::Fixed(_)).then(|| values.to_vec());
        Self { sc, fixed, tolerance: backend.tolerance() }
    }

    /// Whether an f32 summary lies inside the tolerance band of a threshold its label depends on:
    /// h̃ = 0 (violation), distance = d_s (collision), h̃ = θ·H_ij (margin; fixed normalisers).
    pub fn in_band(&self, s: &RolloutSummary) -> bool {
        let tol = self.tolerance;
        let near = |x: f64, t: f64| (x - t).abs() <= tol * (1.0 + x.abs().max(t.abs()));
        let d2 = self.sc.d_safe * self.sc.d_safe;
        let margin = |k: usize, h: f64| match (&self.fixed, self.sc.normalizer) {
            (Some(hh), _) => near(h, self.sc.theta * hh[k].max(stats::EPS_N)),
            (None, Normalizer::Rollout) => near(h, self.sc.theta * s.pairs[k].hmax.max(stats::EPS_N)),
            _ => false,
        };
        near(s.min_distance * s.min_distance, d2)
            || s.pairs.iter().enumerate().any(|(k, p)| near(p.hmin, 0.0) || margin(k, p.hmin))
    }

    /// For an f32 backend, replaces every summary inside the tolerance band of a threshold by
    /// the f64 cpu backend's (the same rollout index); returns how many were replaced.
    pub fn prepare(&self, batch: &mut [RolloutSummary]) -> Result<u64, BackendError> {
        if self.tolerance == 0.0 {
            return Ok(0);
        }
        let mut n = 0;
        for s in batch.iter_mut() {
            if self.in_band(s) {
                *s = CpuBackend.run(self.sc, s.index..s.index + 1)?.remove(0);
                n += 1;
            }
        }
        Ok(n)
    }

    /// The one scoring loop: near-threshold f32 rollouts re-simulated in f64, then Z_p (the batch
    /// scored together: a group, or the reference batch), X_p, the events and the counts.
    pub fn score(&self, batch: &mut [RolloutSummary]) -> Result<Scored, BackendError> {
        let refined = self.prepare(batch)?;
        let z = self.scores(batch);
        let x: Vec<bool> = batch.iter().zip(&z).map(|(s, &z)| self.event(s, z)).collect();
        let mut counts = Counts::default();
        batch.iter().for_each(|s| counts.add(s));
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
            (None, Normalizer::Group) => Some(batch_hmax(self.sc.pairs(), batch)),
            _ => None,
        };
        batch
            .iter()
            .map(|s| {
                let hmin = s.pairs.iter().map(|p| p.hmin);
                match &norm {
                    Some(h) => stats::margin_score(s.violated, hmin, h.iter().copied()),
                    None => stats::margin_score(s.violated, hmin, s.pairs.iter().map(|p| p.hmax)),
                }
            })
            .collect()
    }

    /// X_p for one rollout with score z. Non-finite and init-failed rollouts count as events.
    pub fn event(&self, s: &RolloutSummary, z: f64) -> bool {
        let base = match self.sc.event {
            Event::Margin => z < self.sc.theta,
            Event::Violation => s.violated,
            Event::Collision => s.collided,
        };
        base || s.nonfinite || s.init_failed
    }
}

/// The plug-in constants of Theorem 2 over a batch: (h_min, σ², c).
fn plugin_constants(sc: &Scenario, batch: &[RolloutSummary]) -> (f64, f64, f64) {
    let ok = batch.iter().filter(|s| !s.init_failed);
    let h_min = ok.clone().map(|s| s.h0_min).fold(f64::INFINITY, f64::min);
    let max_r2 = ok.clone().map(|s| s.max_r2).fold(0.0, f64::max);
    let c = ok.map(|s| s.max_step_change).fold(0.0, f64::max);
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
        plugin: stats::theorem2_bound(h_min, sigma2, c, sc.steps, sc.pairs()),
        counts: scored.counts,
    }
}

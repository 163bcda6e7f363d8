//! A run of SPEC §5: calibration batch → normaliser, G groups → per-group bounds, reference batch
//! → p_ref and satisfaction. Produces one `Certificate`, the record every exporter writes.

use crate::backend::{Backend, BackendError};
use crate::dynamics::RolloutSummary;
use crate::error::Error;
use crate::scenario::{Event, NoiseForm, Normalizer, Scenario};
use crate::stats;
use serde::{Deserialize, Serialize};

/// First index of the calibration batch (SPEC §5): disjoint from every group.
pub const CALIBRATION_BASE: u64 = 1 << 62;
/// First index of the reference batch (SPEC §5).
pub const REFERENCE_BASE: u64 = 1 << 63;
/// Confidence of the two-sided interval reported for p_ref.
pub const P_REF_CONFIDENCE: f64 = 0.95;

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
    pub fn add(&mut self, s: &RolloutSummary) {
        self.rollouts += 1;
        self.solver_failures += u64::from(s.solver_failures);
        self.rollouts_with_solver_failures += u64::from(s.solver_failures > 0);
        self.nonfinite += u64::from(s.nonfinite);
        self.init_failed += u64::from(s.init_failed);
    }

    pub fn merge(&mut self, o: &Counts) {
        self.rollouts += o.rollouts;
        self.solver_failures += o.solver_failures;
        self.rollouts_with_solver_failures += o.rollouts_with_solver_failures;
        self.nonfinite += o.nonfinite;
        self.init_failed += o.init_failed;
        self.refined_f64 += o.refined_f64;
    }
}

/// One group's statistics: the rows behind Table I.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupRow {
    pub group: usize,
    /// Events c_k among the group's P rollouts.
    pub events: u64,
    /// p̂_k = c_k / P.
    pub p_hat: f64,
    /// σ̂²_k, the pairwise empirical variance.
    pub variance: f64,
    /// Empirical Bernstein ε_B and bound B_k = p̂_k + ε_B.
    pub eps_b: f64,
    pub bound_b: f64,
    /// Hoeffding ε_H and bound H_k = p̂_k + ε_H.
    pub eps_h: f64,
    pub bound_h: f64,
    /// Support constraints d_k and the scenario bound S_k = ε_S.
    pub support: usize,
    pub eps_s: f64,
    /// One-sided Clopper–Pearson upper bound.
    pub cp: f64,
    /// Theorem 2 with plug-in constants (bounds the violation event h̃ < 0).
    pub plugin: f64,
    /// Plug-in constants: h_min, σ², c.
    pub plugin_h_min: f64,
    pub plugin_sigma2: f64,
    pub plugin_c: f64,
    /// Each bound ≥ p_ref.
    pub b_sat: bool,
    pub h_sat: bool,
    pub s_sat: bool,
    pub cp_sat: bool,
    /// Smallest Z_p of the group.
    pub z_min: f64,
    pub counts: Counts,
}

/// The reference batch: the event probability that the bounds are judged against.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Reference {
    pub rollouts: u64,
    pub events: u64,
    pub p_ref: f64,
    /// Two-sided Clopper–Pearson interval at `confidence`.
    pub interval: (f64, f64),
    pub confidence: f64,
}

/// Averages over groups and satisfaction fractions: one row of Table I.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub w_bar: f64,
    pub p_hat: f64,
    pub eps_b: f64,
    pub eps_h: f64,
    pub eps_s: f64,
    pub cp: f64,
    pub plugin: f64,
    pub b_sat: f64,
    pub h_sat: f64,
    pub s_sat: f64,
    pub cp_sat: f64,
    /// Theorem 2's satisfaction; only meaningful for `event = "violation"`, else None.
    pub plugin_sat: Option<f64>,
    pub p_ref: f64,
    pub p_ref_interval: (f64, f64),
    /// Satisfaction that a valid bound reaches up to sampling error.
    pub target_sat: f64,
}

/// Everything one run established, recorded with what made it.
#[derive(Clone, Debug, Serialize)]
pub struct Certificate {
    pub psicert_version: &'static str,
    pub backend: String,
    pub adapter: String,
    pub seed: u64,
    pub config: Scenario,
    /// Per-pair normaliser H_ij for the calibrated or fixed normaliser (empty otherwise).
    pub normalizer_values: Vec<f64>,
    pub summary: Summary,
    pub reference: Reference,
    /// How many groups had each (events, support constraints): the summary's source.
    pub outcomes: Vec<Outcome>,
    /// Whether `groups` lists every group (runs of at most `GROUP_LIST_LIMIT` groups).
    pub groups_listed: bool,
    /// Per-group rows, when listed.
    pub groups: Vec<GroupRow>,
    /// Totals over every rollout of the run.
    pub counts: Counts,
    /// For an f32 (gpu) run: a seeded sample replayed on the f64 reference backend.
    pub replay_check: Option<ReplayCheck>,
}

/// A sample of an f32 run's rollouts replayed in f64 (Clarabel), and what it found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayCheck {
    /// Rollouts asked for (`--replay-check N`).
    pub requested: u64,
    /// Distinct rollouts replayed: the request, or every rollout of a smaller run.
    pub sample: u64,
    /// Rollouts whose event label differs between the f32 run (after band re-simulation) and f64.
    pub disagreements: u64,
    /// Largest |hmin_f32 − hmin_f64| / (1 + |hmin_f64|) over the sample's pairs.
    pub max_margin_difference: f64,
    /// One-sided Clopper–Pearson upper bound on the disagreement rate at `delta`.
    pub disagreement_upper: f64,
    pub delta: f64,
    /// Whether `disagreement_upper` was added to every bound (union bound: the bounds then hold
    /// for the f64 system with confidence 1 − δ − `delta`).
    pub strict: bool,
}

/// Streams rollouts `start .. start + count` through the backend, handing each to `each`.
pub fn for_each_rollout(
    backend: &dyn Backend,
    sc: &Scenario,
    start: u64,
    count: u64,
    mut each: impl FnMut(RolloutSummary),
) -> Result<(), BackendError> {
    backend.stream(sc, start..start + count, &mut each)
}

/// Runs groups `groups` of `sc` (group g holds rollouts gP … (g+1)P − 1) in large chunks,
/// handing each complete group to `each` in order (mutable, so near-threshold f32 rollouts can
/// be re-simulated in place).
pub fn for_each_group(
    backend: &dyn Backend,
    sc: &Scenario,
    groups: std::ops::Range<u64>,
    mut each: impl FnMut(usize, &mut [RolloutSummary]),
) -> Result<(), BackendError> {
    let p = sc.per_group as u64;
    let mut group = Vec::with_capacity(sc.per_group);
    let mut g = groups.start;
    for_each_rollout(backend, sc, groups.start * p, (groups.end - groups.start) * p, |s| {
        group.push(s);
        if group.len() == sc.per_group {
            each(g as usize, &mut group);
            group.clear();
            g += 1;
        }
    })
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
    /// Re-simulate in f64 the f32 rollouts near a threshold (`prepare`).
    refine: bool,
}

impl<'a> Scorer<'a> {
    /// For `calibrated`, runs the calibration batch (its summaries are counted into `counts`).
    pub fn new(backend: &dyn Backend, sc: &'a Scenario, counts: &mut Counts) -> Result<Self, BackendError> {
        let fixed = match sc.normalizer {
            Normalizer::Calibrated => {
                let mut h = vec![f64::NEG_INFINITY; sc.pairs()];
                for_each_rollout(backend, sc, CALIBRATION_BASE, sc.calibration_rollouts as u64, |s| {
                    counts.add(&s);
                    fold_hmax(&mut h, &s);
                })?;
                Some(h)
            }
            Normalizer::Fixed(v) => Some(vec![v; sc.pairs()]),
            Normalizer::Group | Normalizer::Rollout => None,
        };
        Ok(Self { sc, fixed, refine: backend.is_f32() })
    }

    /// A scorer with the normaliser values of an earlier run (no calibration batch is re-run).
    pub fn with_values(sc: &'a Scenario, values: &[f64]) -> Self {
        let fixed = matches!(sc.normalizer, Normalizer::Calibrated | Normalizer::Fixed(_)).then(|| values.to_vec());
        Self { sc, fixed, refine: false }
    }

    /// Also re-simulate near-threshold rollouts in f64, as `new` does for an f32 backend.
    pub fn refining(mut self, refine: bool) -> Self {
        self.refine = refine;
        self
    }

    /// Whether an f32 summary lies inside the tolerance band of a threshold its label depends on:
    /// h̃ = 0 (violation), distance = d_s (collision), h̃ = θ·H_ij (margin; fixed normalisers).
    pub fn in_band(&self, s: &RolloutSummary) -> bool {
        let tol = crate::backend::gpu::F32_TOLERANCE;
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

    /// For an f32 backend, replaces every summary inside the tolerance band of a threshold by the
    /// f64 cpu backend's (the same rollout index); returns how many were replaced.
    pub fn prepare(&self, batch: &mut [RolloutSummary]) -> u64 {
        if !self.refine {
            return 0;
        }
        let mut n = 0;
        for s in batch.iter_mut() {
            if self.in_band(s) {
                *s = crate::dynamics::simulate(self.sc, s.index, &mut crate::qp::ClosedForm, None);
                n += 1;
            }
        }
        n
    }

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

/// Rollouts a certificate of `sc` simulates (calibration, reference and groups): the total of
/// what `certify_with` reports to its progress callback.
pub fn rollouts_needed(sc: &Scenario) -> u64 {
    let cal = if sc.normalizer == Normalizer::Calibrated { sc.calibration_rollouts } else { 0 };
    (cal + sc.reference_rollouts + sc.groups * sc.per_group) as u64
}

/// Runs the whole certificate of `sc` on `backend`. An invalid scenario is an error (the same
/// ranges the command line enforces), never a panic.
pub fn certify(backend: &dyn Backend, sc: &Scenario) -> Result<Certificate, Error> {
    certify_with(backend, sc, &mut |_| {})
}

/// `certify`, calling `progress(n)` as each n further rollouts are done.
pub fn certify_with(backend: &dyn Backend, sc: &Scenario, progress: &mut dyn FnMut(u64)) -> Result<Certificate, Error> {
    let hooks = crate::state::Hooks { progress: Some(progress), ..Default::default() };
    let state = crate::state::run(backend, sc, crate::state::Shard::WHOLE, None, crate::state::DEFAULT_STEP, hooks)?;
    crate::state::finalize(&[("the run".into(), state)])
}

/// Runs of more groups than this keep no per-group list (the certificate's `groups`, a state's
/// rows): their summary comes from the outcome histogram alone, whose size does not grow with G.
pub const GROUP_LIST_LIMIT: usize = 10_000;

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
    pub plugin_sigma2: f64,
    pub plugin_c: f64,
    pub plugin: f64,
    pub counts: Counts,
}

/// Scores one group: X_p of each rollout (from its score `z`), the support constraints, the
/// plug-in constants, the counts.
pub fn score_group(sc: &Scenario, scorer: &Scorer, batch: &[RolloutSummary], z: &[f64]) -> GroupScore {
    let mut counts = Counts::default();
    let mut events = 0u64;
    for (s, &zp) in batch.iter().zip(z) {
        counts.add(s);
        events += u64::from(scorer.event(s, zp));
    }
    let (h_min, sigma2, c) = plugin_constants(sc, batch);
    GroupScore {
        events,
        support: stats::support_constraints(z, sc.theta),
        z_min: z.iter().copied().fold(f64::INFINITY, f64::min),
        plugin_h_min: h_min,
        plugin_sigma2: sigma2,
        plugin_c: c,
        plugin: stats::theorem2_bound(h_min, sigma2, c, sc.steps, sc.pairs()),
        counts,
    }
}

/// The bounds of one group (SPEC §5): functions of its events and support constraints alone,
/// given P and δ, so that a histogram of those two numbers carries every summary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupBounds {
    pub p_hat: f64,
    pub variance: f64,
    pub eps_b: f64,
    pub eps_h: f64,
    pub eps_s: f64,
    pub cp: f64,
    /// Added to every bound (the strict replay check's disagreement bound), else 0.
    pub extra: f64,
}

impl GroupBounds {
    pub fn new(events: u64, support: usize, p: u64, delta: f64) -> Self {
        let variance = stats::pairwise_variance(events, p);
        Self {
            p_hat: events as f64 / p as f64,
            variance,
            eps_b: stats::bernstein_eps(variance, p, delta),
            eps_h: stats::hoeffding_eps(p, delta),
            eps_s: stats::scenario_eps(support, p, delta),
            cp: stats::clopper_pearson_upper(events, p, delta),
            extra: 0.0,
        }
    }

    /// Every bound raised by `q` (a union bound with another event of probability ≤ q).
    pub fn widened(self, q: f64) -> Self {
        Self {
            eps_b: self.eps_b + q,
            eps_h: self.eps_h + q,
            eps_s: self.eps_s + q,
            cp: (self.cp + q).min(1.0),
            extra: self.extra + q,
            ..self
        }
    }

    pub fn bound_b(&self) -> f64 {
        self.p_hat + self.eps_b
    }

    pub fn bound_h(&self) -> f64 {
        self.p_hat + self.eps_h
    }
}

impl GroupRow {
    /// The row of group `group`; the satisfaction flags are set by `set_satisfaction` once p_ref
    /// is known.
    pub fn new(group: usize, s: &GroupScore, b: &GroupBounds) -> Self {
        GroupRow {
            group,
            events: s.events,
            p_hat: b.p_hat,
            variance: b.variance,
            eps_b: b.eps_b,
            bound_b: b.bound_b(),
            eps_h: b.eps_h,
            bound_h: b.bound_h(),
            support: s.support,
            eps_s: b.eps_s,
            cp: b.cp,
            plugin: s.plugin,
            plugin_h_min: s.plugin_h_min,
            plugin_sigma2: s.plugin_sigma2,
            plugin_c: s.plugin_c,
            b_sat: false,
            h_sat: false,
            s_sat: false,
            cp_sat: false,
            z_min: s.z_min,
            counts: s.counts,
        }
    }

    /// A bound is satisfied when it is ≥ p_ref (SPEC §5).
    pub fn set_satisfaction(&mut self, p_ref: f64) {
        self.b_sat = self.bound_b >= p_ref;
        self.h_sat = self.bound_h >= p_ref;
        self.s_sat = self.eps_s >= p_ref;
        self.cp_sat = self.cp >= p_ref;
    }
}

/// One entry of the outcome histogram: how many groups had `events` events and `support`
/// support constraints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Outcome {
    pub events: u64,
    pub support: usize,
    pub groups: u64,
}

/// All that a summary needs of the groups: how many had each (events, support constraints), in
/// that order, and the sum of their plug-in bounds. Its size is bounded by the distinct outcomes
/// (at most 2(P + 1)) however many groups there are, and both parts add exactly, so shards merge
/// in any order to the same bits.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Outcomes {
    pub histogram: Vec<Outcome>,
    /// Σ over the groups of the plug-in bound, in units of 2⁻⁶⁴ (integers add exactly); written
    /// as a decimal string, since JSON numbers beyond 2⁶⁴ do not survive every reader.
    #[serde(with = "decimal_u128")]
    pub plugin_sum: u128,
}

/// A u128 as its decimal text.
mod decimal_u128 {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &u128, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&v.to_string())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u128, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(|_| serde::de::Error::custom(format!("plugin_sum {text:?}: expected a decimal integer")))
    }
}

/// 2⁶⁴, the unit of `Outcomes::plugin_sum`.
const PLUGIN_UNIT: f64 = 18_446_744_073_709_551_616.0;

impl Outcomes {
    /// Groups counted.
    pub fn groups(&self) -> u64 {
        self.histogram.iter().map(|o| o.groups).sum()
    }

    /// Counts `groups` groups of one outcome.
    fn count(&mut self, events: u64, support: usize, groups: u64) {
        match self.histogram.binary_search_by_key(&(events, support), |o| (o.events, o.support)) {
            Ok(k) => self.histogram[k].groups += groups,
            Err(k) => self.histogram.insert(k, Outcome { events, support, groups }),
        }
    }

    /// Counts one group.
    pub fn add(&mut self, s: &GroupScore) {
        self.count(s.events, s.support, 1);
        self.plugin_sum += (s.plugin.clamp(0.0, 1.0) * PLUGIN_UNIT).round() as u128;
    }

    pub fn merge(&mut self, other: &Outcomes) {
        for o in &other.histogram {
            self.count(o.events, o.support, o.groups);
        }
        self.plugin_sum += other.plugin_sum;
    }
}

/// Averages and satisfaction fractions over the groups, from their outcome histogram (with every
/// bound raised by `extra`); the plug-in satisfaction needs each group's plug-in bound, so it
/// comes from `rows` (the listed groups) and is None when they are not listed.
pub fn summarize(sc: &Scenario, outcomes: &Outcomes, rows: &[GroupRow], reference: &Reference, extra: f64) -> Summary {
    let g = outcomes.groups();
    let p_ref = reference.p_ref;
    let (mut p_hat, mut eps_b, mut eps_h, mut eps_s, mut cp) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut b_sat, mut h_sat, mut s_sat, mut cp_sat) = (0u64, 0u64, 0u64, 0u64);
    for o in &outcomes.histogram {
        let b = GroupBounds::new(o.events, o.support, sc.per_group as u64, sc.delta).widened(extra);
        // Weights k/G, so a bound every group shares comes out exactly.
        let w = o.groups as f64 / g as f64;
        p_hat += w * b.p_hat;
        eps_b += w * b.eps_b;
        eps_h += w * b.eps_h;
        eps_s += w * b.eps_s;
        cp += w * b.cp;
        b_sat += o.groups * u64::from(b.bound_b() >= p_ref);
        h_sat += o.groups * u64::from(b.bound_h() >= p_ref);
        s_sat += o.groups * u64::from(b.eps_s >= p_ref);
        cp_sat += o.groups * u64::from(b.cp >= p_ref);
    }
    let frac = |n: u64| n as f64 / g as f64;
    let listed = rows.len() as u64 == g;
    Summary {
        w_bar: sc.w_bar,
        p_hat,
        eps_b,
        eps_h,
        eps_s,
        cp,
        plugin: outcomes.plugin_sum as f64 / PLUGIN_UNIT / g as f64,
        b_sat: frac(b_sat),
        h_sat: frac(h_sat),
        s_sat: frac(s_sat),
        cp_sat: frac(cp_sat),
        plugin_sat: (sc.event == Event::Violation && listed)
            .then(|| frac(rows.iter().filter(|r| r.plugin >= p_ref).count() as u64)),
        p_ref,
        p_ref_interval: reference.interval,
        target_sat: 1.0 - sc.delta,
    }
}

/// Consecutive rollouts replayed per random start.
const REPLAY_BLOCK: u64 = 32;

/// How a run checks an f32 backend against f64 (`--replay-check`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplayPlan {
    pub sample: u64,
    pub strict: bool,
}

impl ReplayPlan {
    pub const DEFAULT_SAMPLE: u64 = 256;

    /// `off`, `N`, `strict` or `strict:N`.
    pub fn parse(text: &str) -> Result<Option<Self>, String> {
        let bad = || format!("--replay-check {text}: expected off, N, strict or strict:N (N ≥ 1)");
        let num = |s: &str| s.parse::<u64>().ok().filter(|&n| n >= 1).ok_or_else(bad);
        Ok(match text {
            "off" => None,
            "strict" => Some(Self { sample: Self::DEFAULT_SAMPLE, strict: true }),
            t if t.starts_with("strict:") => Some(Self { sample: num(&t[7..])?, strict: true }),
            t => Some(Self { sample: num(t)?, strict: false }),
        })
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
    let scorer = Scorer::with_values(sc, &cert.normalizer_values).refining(backend.is_f32());
    let reference = crate::backend::ReferenceBackend::default();
    let (groups, refs) = ((sc.groups * sc.per_group) as u64, sc.reference_rollouts as u64);
    let (mut disagreements, mut worst, mut replayed) = (0u64, 0.0f64, 0u64);
    let label = |s: &RolloutSummary| scorer.event(s, scorer.scores(std::slice::from_ref(s))[0]);
    for range in replay_blocks(sc.seed, groups, refs, plan.sample) {
        let mut fast = backend.run(sc, range.clone())?;
        scorer.prepare(&mut fast);
        let exact = reference.run(sc, range.clone())?;
        replayed += range.end - range.start;
        for (f, e) in fast.iter().zip(&exact) {
            disagreements += u64::from(label(f) != label(e));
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
        disagreement_upper: stats::clopper_pearson_upper(disagreements, replayed, sc.delta),
        delta: sc.delta,
        strict: plan.strict,
    })
}

/// Strict mode: adds the disagreement bound q to every group's bounds (union bound), then
/// re-derives satisfaction and the summary.
pub fn apply_strict(cert: &mut Certificate, q: f64) {
    for r in cert.groups.iter_mut() {
        r.eps_b += q;
        r.bound_b += q;
        r.eps_h += q;
        r.bound_h += q;
        r.eps_s += q;
        r.cp = (r.cp + q).min(1.0);
        r.set_satisfaction(cert.reference.p_ref);
    }
    // The plug-in bound is not widened (it bounds another event), so its mean carries over.
    let outcomes = Outcomes { histogram: cert.outcomes.clone(), plugin_sum: 0 };
    let plugin = cert.summary.plugin;
    cert.summary = Summary { plugin, ..summarize(&cert.config, &outcomes, &cert.groups, &cert.reference, q) };
}

//! The paper's experiments (docs/design.md §7): Table I (bound satisfaction over N and w̄) and Table II
//! (ψ-sensitivity with common random numbers), on any backend and either preset.

use crate::backend::{Backend, BackendError};
use crate::certificate::{Averages, Certificate};
use crate::error::Error;
use crate::run::{for_each_group, rollouts_needed, run_fixed_with};
use crate::scenario::{Normalizer, Scenario};
use crate::score::{Counts, Scorer};
use crate::stats;
use crate::sweep::Paired;
use serde::Serialize;
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Table I's grid (docs/design.md §7).
pub const TABLE1_AGENTS: [usize; 2] = [2, 3];
/// w̄ of Table I's rows.
pub(crate) const TABLE1_W_BAR: [f64; 3] = [0.01, 0.03, 0.05];
/// Table II's grid (docs/design.md §7).
pub const TABLE2_AGENTS: [usize; 2] = [2, 3];
/// w̄ of Table II.
pub const TABLE2_W_BAR: f64 = 0.03;
/// ψ of Table II's rows.
pub(crate) const TABLE2_PSI: [f64; 6] = [0.0, 2.0, 4.0, 6.0, 8.0, 10.0];
/// The paper's rollouts per ψ.
pub const TABLE2_ROLLOUTS: usize = 100;
/// Confidence of every interval of Table II.
pub const CONFIDENCE: f64 = 0.95;

/// One row of Table I: a certificate's summary at (N, w̄).
#[derive(Clone, Debug, Serialize)]
pub struct Table1Row {
    /// N.
    pub agents: usize,
    /// w̄.
    pub w_bar: f64,
    /// The run's Table I row.
    pub summary: Averages,
    /// The run's counts.
    pub counts: Counts,
}

/// Table I with the certificate behind every row.
#[derive(Clone, Debug, Serialize)]
pub struct Table1 {
    /// The rows, N then w̄.
    pub rows: Vec<Table1Row>,
    /// The full certificate of each row.
    pub certificates: Vec<Certificate>,
}

/// The scenarios of Table I, in row order.
pub(crate) fn table1_scenarios(base: &Scenario) -> Vec<Scenario> {
    TABLE1_AGENTS
        .iter()
        .flat_map(|&agents| TABLE1_W_BAR.iter().map(move |&w_bar| Scenario { agents, w_bar, ..base.clone() }))
        .collect()
}

/// Runs Table I on top of `base` (its N and w̄ are replaced by the grid).
pub fn table1(backend: &dyn Backend, base: &Scenario, progress: &mut dyn FnMut(u64)) -> Result<Table1, Error> {
    let mut rows = Vec::new();
    let mut certificates = Vec::new();
    for sc in table1_scenarios(base) {
        let sc = sc.valid()?;
        let cert = run_fixed_with(backend, &sc, progress)?;
        rows.push(Table1Row { agents: sc.agents, w_bar: sc.w_bar, summary: cert.summary.clone(), counts: cert.counts });
        certificates.push(cert);
    }
    Ok(Table1 { rows, certificates })
}

/// Rollouts Table I simulates.
pub fn table1_rollouts(base: &Scenario) -> u64 {
    table1_scenarios(base).iter().map(rollouts_needed).sum()
}

/// Z_p of every rollout of the groups of a certificate's scenario (for the Z distribution).
pub fn group_scores(backend: &dyn Backend, cert: &Certificate) -> Result<Vec<f64>, BackendError> {
    let scorer = Scorer::with_values(&cert.config, &cert.normalizer_values, backend);
    let mut z = Vec::with_capacity(cert.config.groups * cert.config.per_group);
    let mut failed = None;
    for_each_group(backend, &cert.config, 0..cert.config.groups as u64, |_, batch| match scorer.score(batch) {
        Ok(s) => z.extend(s.z),
        Err(e) => failed = Some(e),
    })?;
    failed.map_or(Ok(z), Err)
}

/// A two-sided interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Interval {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Interval {
    /// Whether 0 lies outside the interval (a supported difference).
    pub(crate) fn excludes_zero(&self) -> bool {
        self.lo > 0.0 || self.hi < 0.0
    }
}

/// Mean and t-interval of `xs` at `CONFIDENCE` (Student's t with n − 1 degrees of freedom).
pub(crate) fn mean_interval(xs: &[f64]) -> (f64, Interval) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    if xs.len() < 2 {
        return (mean, Interval { lo: f64::NEG_INFINITY, hi: f64::INFINITY });
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let t = StudentsT::new(0.0, 1.0, n - 1.0).expect("valid t").inverse_cdf(0.5 + CONFIDENCE / 2.0);
    let half = t * (var / n).sqrt();
    (mean, Interval { lo: mean - half, hi: mean + half })
}

/// One row of Table II: one (N, ψ) over the same rollout indices as every other ψ.
#[derive(Clone, Debug, Serialize)]
pub struct Table2Row {
    /// N.
    pub agents: usize,
    /// ψ.
    pub psi: f64,
    /// Rollouts of the row (the same indices for every ψ).
    pub rollouts: usize,
    /// Events among them.
    pub events: u64,
    /// p̂_v and its two-sided Clopper–Pearson interval.
    pub rate: f64,
    /// 95% Clopper–Pearson interval of the rate.
    pub rate_ci: Interval,
    /// Mean per-rollout minimum distance and its t-interval; the smallest one.
    pub mean_min_distance: f64,
    /// 95% t-interval of the mean minimum distance.
    pub mean_min_distance_ci: Interval,
    /// The smallest minimum distance.
    pub smallest_min_distance: f64,
    /// Paired difference against ψ = 0 (same rollouts) of the rate; `*_supported` when its
    /// interval excludes 0.
    pub rate_diff: f64,
    /// Conservative 95% interval of the paired rate difference (exact Clopper–Pearson bounds on
    /// the two discordant rates, `stats::paired_difference_interval`).
    pub rate_diff_ci: Interval,
    /// Whether that interval excludes 0.
    pub rate_diff_supported: bool,
    /// Paired difference of the mean minimum distance against ψ = 0 (a t-interval: the
    /// distances are continuous).
    pub distance_diff: f64,
    /// Its 95% t-interval.
    pub distance_diff_ci: Interval,
    /// Whether that interval excludes 0.
    pub distance_diff_supported: bool,
    /// The row's counts.
    pub counts: Counts,
}

/// Rollouts Table II simulates.
pub fn table2_rollouts(base: &Scenario, rollouts: usize) -> u64 {
    let cal = if base.normalizer == Normalizer::Calibrated { base.calibration_rollouts } else { 0 };
    ((rollouts + cal) * TABLE2_PSI.len() * TABLE2_AGENTS.len()) as u64
}

/// Runs Table II on top of `base`: w̄ = 0.03, ψ over the grid, rollouts 0 … R − 1 for every ψ
/// (common random numbers: the noise of rollout p is the same whatever ψ). The whole set of R
/// rollouts is scored as one batch (so `normalizer = "group"` uses its maximum).
pub fn table2(
    backend: &dyn Backend,
    base: &Scenario,
    rollouts: usize,
    progress: &mut dyn FnMut(u64),
) -> Result<Vec<Table2Row>, Error> {
    let mut rows = Vec::new();
    for &agents in &TABLE2_AGENTS {
        let mut baseline: Option<(Vec<bool>, Vec<f64>)> = None;
        for &psi in &TABLE2_PSI {
            let sc = Scenario { agents, psi, w_bar: TABLE2_W_BAR, ..base.clone() }.valid()?;
            backend.check(&sc)?;
            let mut counts = Counts::default();
            let scorer = Scorer::new(backend, &sc, &mut counts)?;
            progress(counts.rollouts);
            let mut batch = backend.run(&sc, 0..rollouts as u64)?;
            progress(rollouts as u64);
            let scored = scorer.score(&mut batch)?;
            counts.merge(&scored.counts);
            counts.refined_f64 += scored.refined;
            let d: Vec<f64> = batch.iter().map(|s| s.min_distance).collect();
            let events = scored.events;
            let (lo, hi) = stats::clopper_pearson_interval(events, rollouts as u64, 1.0 - CONFIDENCE);
            let (mean_d, mean_ci) = mean_interval(&d);
            let (x0, d0) = baseline.get_or_insert_with(|| (scored.x.clone(), d.clone()));
            let dd: Vec<f64> = d.iter().zip(d0.iter()).map(|(a, b)| a - b).collect();
            // The rates against ψ = 0 paired rollout by rollout, as a sweep pairs its points.
            let only = |a: &[bool], b: &[bool]| a.iter().zip(b).filter(|&(&x, &y)| x && !y).count() as u64;
            let paired =
                Paired { rollouts: rollouts as u64, point_only: only(&scored.x, x0), base_only: only(x0, &scored.x) };
            let rate_diff = paired.difference();
            let (d_lo, d_hi) = paired.interval(CONFIDENCE);
            let rate_diff_ci = Interval { lo: d_lo, hi: d_hi };
            let (distance_diff, distance_diff_ci) = mean_interval(&dd);
            rows.push(Table2Row {
                agents,
                psi,
                rollouts,
                events,
                rate: events as f64 / rollouts as f64,
                rate_ci: Interval { lo, hi },
                mean_min_distance: mean_d,
                mean_min_distance_ci: mean_ci,
                smallest_min_distance: d.iter().copied().fold(f64::INFINITY, f64::min),
                rate_diff,
                rate_diff_ci,
                rate_diff_supported: psi != 0.0 && rate_diff_ci.excludes_zero(),
                distance_diff,
                distance_diff_ci,
                distance_diff_supported: psi != 0.0 && distance_diff_ci.excludes_zero(),
                counts,
            });
        }
    }
    Ok(rows)
}

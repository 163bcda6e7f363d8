//! Sequential certification to a target (`psicert certify`) and sample-size planning
//! (`psicert plan`).
//!
//! The sequential procedure looks at the data only at geometric checkpoints n_j = n_0·2^j and
//! spends δ_j = δ / 2^(j+1) at checkpoint j (Σ_j δ_j < δ), split evenly between a one-sided
//! Clopper–Pearson upper and lower bound. It stops with "certified" as soon as the upper bound
//! is below the target ε, with "refuted" as soon as the lower bound is above it. By the union
//! bound over checkpoints and sides, the probability that it ever states a wrong decision is
//! at most δ, however early it stops — which a fixed-n bound re-checked after every batch would
//! not be.

use crate::stats;
use serde::Serialize;

/// What the procedure concluded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Decision {
    /// The upper bound fell below the target: P\[event\] < ε with confidence 1 − δ.
    Certified,
    /// The lower bound rose above the target: P\[event\] > ε with confidence 1 − δ.
    Refuted,
    /// The budget ran out first.
    Inconclusive,
}

/// One look at the data.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Look {
    /// Rollouts seen.
    pub rollouts: u64,
    /// Events among them.
    pub events: u64,
    /// δ spent at this look (both sides together).
    pub delta: f64,
    /// Lower Clopper–Pearson bound at δ_j/2.
    pub lower: f64,
    /// Upper bound at δ_j/2.
    pub upper: f64,
}

/// The whole record of a sequential run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sequential {
    /// The procedure, in words.
    pub procedure: &'static str,
    /// ε.
    pub target: f64,
    /// δ.
    pub delta: f64,
    /// The budget.
    pub max_rollouts: u64,
    /// Every look, in order.
    pub looks: Vec<Look>,
    /// The decision.
    pub decision: Decision,
    /// Rollouts at the deciding look.
    pub rollouts_used: u64,
    /// Events then.
    pub events: u64,
}

/// The procedure as recorded in the JSON.
pub(crate) const PROCEDURE: &str =
    "Clopper-Pearson at geometric checkpoints n_j = n_0 2^j, delta_j = delta / 2^(j+1), \
                             split evenly between the upper and the lower one-sided bound (union bound)";

/// Rollout counts `plan` and the first look search up to; beyond it they say "more than".
pub const PLAN_LIMIT: u64 = 1_000_000_000_000_000;

/// The first checkpoint: the smallest n at which zero events could already certify at δ_0/2;
/// None when that is beyond [`PLAN_LIMIT`].
pub fn first_look(target: f64, delta: f64) -> Option<u64> {
    let ln_side = side_ln_delta(delta, 0);
    smallest_n(0, |n| stats::certifies_ln(0, n, target, ln_side))
}

/// ln(δ_j / 2) = ln δ − (j + 2) ln 2, each side's share at look j, in logs so that no share
/// underflows.
fn side_ln_delta(delta: f64, j: u32) -> f64 {
    delta.ln() - f64::from(j + 2) * std::f64::consts::LN_2
}

/// Runs the procedure. `events(from, to)` must return the number of events among rollouts
/// `from .. to` (each rollout seen once, in order).
pub fn decide<E>(
    target: f64,
    delta: f64,
    max_rollouts: u64,
    mut events: impl FnMut(u64, u64) -> Result<u64, E>,
) -> Result<Sequential, E> {
    let mut looks = Vec::new();
    let (mut n, mut c) = (0u64, 0u64);
    // No look before zero events could certify (a target beyond reach gets one look, at the end).
    let mut next = first_look(target, delta).unwrap_or(max_rollouts).min(max_rollouts);
    let mut j = 0u32;
    loop {
        c += events(n, next)?;
        n = next;
        let ln_side = side_ln_delta(delta, j);
        let d = 2.0 * ln_side.exp();
        let (lower, upper) =
            (stats::clopper_pearson_lower_ln(c, n, ln_side), stats::clopper_pearson_upper_ln(c, n, ln_side));
        looks.push(Look { rollouts: n, events: c, delta: d, lower, upper });
        // The exact tests behind the bounds (upper < ε ⟺ P_ε[X ≤ c] < δ_j/2), so that the
        // decision and `first_look` rest on one computation.
        let decision = if stats::certifies_ln(c, n, target, ln_side) {
            Some(Decision::Certified)
        } else if stats::refutes_ln(c, n, target, ln_side) {
            Some(Decision::Refuted)
        } else if n >= max_rollouts {
            Some(Decision::Inconclusive)
        } else {
            None
        };
        if let Some(decision) = decision {
            return Ok(Sequential {
                procedure: PROCEDURE,
                target,
                delta,
                max_rollouts,
                looks,
                decision,
                rollouts_used: n,
                events: c,
            });
        }
        next = n.saturating_mul(2).min(max_rollouts);
        j += 1;
    }
}

/// The smallest n > k at which `certifies(n)` holds, by doubling then bisection; `certifies`
/// must be monotone in n. None beyond [`PLAN_LIMIT`].
fn smallest_n(k: u64, certifies: impl Fn(u64) -> bool) -> Option<u64> {
    if k >= PLAN_LIMIT {
        return None;
    }
    let mut hi = (k + 1).max(2);
    while !certifies(hi) {
        if hi >= PLAN_LIMIT {
            return None;
        }
        hi = hi.saturating_mul(2).min(PLAN_LIMIT);
    }
    let mut lo = (hi / 2).max(k + 1);
    if certifies(lo) {
        return Some(lo);
    }
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if certifies(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi)
}

/// Rollouts needed so that at most `k` events certify P < ε: Clopper–Pearson (exact), i.e. the
/// smallest n with P_ε[Bin(n, ε) ≤ k] ≤ δ.
pub fn n_clopper_pearson(k: u64, target: f64, delta: f64) -> Option<u64> {
    let ln_delta = delta.ln();
    smallest_n(k, |n| stats::certifies_ln(k, n, target, ln_delta))
}

/// … with the empirical Bernstein bound of the paper's Theorem 3.
pub fn n_bernstein(k: u64, target: f64, delta: f64) -> Option<u64> {
    smallest_n(k, |n| k as f64 / n as f64 + stats::bernstein_eps(stats::pairwise_variance(k, n), n, delta) < target)
}

/// … with the Hoeffding bound as the paper prints it.
pub fn n_hoeffding(k: u64, target: f64, delta: f64) -> Option<u64> {
    smallest_n(k, |n| k as f64 / n as f64 + stats::hoeffding_eps(n, delta) < target)
}

//! The bounds of a finished run (docs/design.md §5.1): each group's bounds from its outcome, the
//! outcome histogram, the summary and satisfaction against p_ref. `Certificate` is the record
//! every exporter writes.

use crate::scenario::{Event, Scenario, ValidScenario};
use crate::score::{Counts, GroupScore};
use crate::stats;
use serde::{Deserialize, Serialize};

/// Confidence of the two-sided interval reported for p_ref.
pub(crate) const P_REF_CONFIDENCE: f64 = 0.95;

/// One group's statistics: the rows behind Table I.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupRow {
    /// The group's index k (rollouts kP … (k+1)P − 1).
    pub group: usize,
    /// Events c_k among the group's P rollouts.
    pub events: u64,
    /// p̂_k = c_k / P.
    pub p_hat: f64,
    /// σ̂²_k, the pairwise empirical variance.
    pub variance: f64,
    /// Empirical Bernstein ε_B and bound B_k = p̂_k + ε_B.
    pub eps_b: f64,
    /// B_k = p̂_k + ε_B, an upper bound on P\[event\].
    pub bound_b: f64,
    /// Hoeffding ε_H and bound H_k = p̂_k + ε_H.
    pub eps_h: f64,
    /// H_k = p̂_k + ε_H, an upper bound on P\[event\].
    pub bound_h: f64,
    /// Support constraints d_k and the scenario bound S_k = ε_S.
    pub support: usize,
    /// ε_S = (d_k + ln(1/δ))/P: bounds P\[Z < the group's optimum\], not P\[event\].
    pub eps_s: f64,
    /// One-sided Clopper–Pearson upper bound.
    pub cp: f64,
    /// Theorem 2 with plug-in constants (bounds the violation event h̃ < 0).
    pub plugin: f64,
    /// Plug-in constants: h_min, σ², c.
    pub plugin_h_min: f64,
    /// σ² of Theorem 2 (docs/design.md §5.3).
    pub plugin_sigma2: f64,
    /// c of Theorem 2: the largest observed one-step change of h̃.
    pub plugin_c: f64,
    /// Each bound ≥ p_ref.
    pub b_sat: bool,
    /// H_k ≥ p_ref.
    pub h_sat: bool,
    /// ε_S ≥ p_ref.
    pub s_sat: bool,
    /// CP ≥ p_ref.
    pub cp_sat: bool,
    /// Smallest Z_p of the group.
    pub z_min: f64,
    /// The group's counts.
    pub counts: Counts,
}

/// The reference batch: the event probability that the bounds are judged against.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Reference {
    /// P_ref, the reference rollouts.
    pub rollouts: u64,
    /// Events among them.
    pub events: u64,
    /// p_ref = events / P_ref.
    pub p_ref: f64,
    /// Two-sided Clopper–Pearson interval at `confidence`.
    pub interval: (f64, f64),
    /// The interval's confidence (0.95).
    pub confidence: f64,
}

/// Averages over groups and satisfaction fractions: one row of Table I.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Averages {
    /// The run's w̄.
    pub w_bar: f64,
    /// Mean of p̂_k.
    pub p_hat: f64,
    /// Mean of ε_B.
    pub eps_b: f64,
    /// Mean of ε_H.
    pub eps_h: f64,
    /// Mean of ε_S.
    pub eps_s: f64,
    /// Mean of the Clopper–Pearson upper bounds.
    pub cp: f64,
    /// Mean of the plug-in Theorem 2 bounds.
    pub plugin: f64,
    /// Fraction of groups with B_k ≥ p_ref.
    pub b_sat: f64,
    /// Fraction with H_k ≥ p_ref.
    pub h_sat: f64,
    /// Fraction with ε_S ≥ p_ref.
    pub s_sat: f64,
    /// Fraction with CP ≥ p_ref.
    pub cp_sat: f64,
    /// Theorem 2's satisfaction; only meaningful for `event = "violation"`, else None.
    pub plugin_sat: Option<f64>,
    /// The reference rate.
    pub p_ref: f64,
    /// Its two-sided 95% Clopper–Pearson interval.
    pub p_ref_interval: (f64, f64),
    /// Satisfaction that a valid bound reaches up to sampling error.
    pub target_sat: f64,
}

/// What a run's certificate is built from: its shards' states merged (`run::merge`), every
/// part checked against the others.
#[derive(Clone, Debug)]
pub struct Merged {
    pub(crate) config: ValidScenario,
    pub(crate) backend: String,
    pub(crate) adapter: String,
    pub(crate) normalizer_values: Vec<f64>,
    pub(crate) counts: Counts,
    pub(crate) rows: Vec<GroupRow>,
    pub(crate) outcomes: Outcomes,
    pub(crate) reference_events: u64,
}

impl Merged {
    /// The certificate: the reference rate and its interval, each group's satisfaction against
    /// it, and the averages of Table I.
    pub fn certificate(self) -> Certificate {
        let Merged { config: sc, backend, adapter, normalizer_values, counts, mut rows, outcomes, reference_events } =
            self;
        let n_ref = sc.reference_rollouts as u64;
        let p_ref = reference_events as f64 / n_ref as f64;
        let reference = Reference {
            rollouts: n_ref,
            events: reference_events,
            p_ref,
            interval: stats::clopper_pearson_interval(reference_events, n_ref, 1.0 - P_REF_CONFIDENCE),
            confidence: P_REF_CONFIDENCE,
        };
        for r in rows.iter_mut() {
            r.set_satisfaction(p_ref);
        }
        Certificate {
            psicert_version: env!("CARGO_PKG_VERSION"),
            backend,
            adapter,
            seed: sc.seed,
            summary: summarize(&sc, &outcomes, &rows, &reference, 0.0),
            normalizer_values,
            reference,
            outcomes: outcomes.histogram,
            groups_listed: sc.groups <= GROUP_LIST_LIMIT,
            groups: rows,
            config: sc,
            counts,
            replay_check: None,
        }
    }
}

/// Everything one run established, recorded with what made it.
#[derive(Clone, Debug, Serialize)]
pub struct Certificate {
    /// The psicert that made it.
    pub psicert_version: &'static str,
    /// The backend's name.
    pub backend: String,
    /// What ran it (device, driver; the CPU and its SIMD level).
    pub adapter: String,
    /// The Philox key.
    pub seed: u64,
    /// Every key of the run.
    pub config: ValidScenario,
    /// Per-pair normaliser H_ij for the calibrated or fixed normaliser (empty otherwise).
    pub normalizer_values: Vec<f64>,
    /// Table I's row: means and satisfaction.
    pub summary: Averages,
    /// The reference batch.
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
    /// The h̃ band the run's re-simulation assumed (the backend's stated h̃ tolerance): a
    /// `max_margin_difference` above it means that assumption failed on this run's own sample,
    /// so labels outside the band may differ from the f64 system's (`exceeds_band`).
    #[serde(default)]
    pub band: f64,
    /// One-sided Clopper–Pearson upper bound on the disagreement rate at `delta`.
    pub disagreement_upper: f64,
    /// The level of `disagreement_upper`.
    pub delta: f64,
    /// Whether `disagreement_upper` was added to the PAC bounds B, H, CP and to ε_S (union
    /// bound: they then hold for the f64 system with confidence 1 − δ − `delta`); the plug-in
    /// Theorem 2 line and p_ref are not bounds of that kind and are left as they are.
    pub strict: bool,
}

impl ReplayCheck {
    /// Whether the sample's f32 margins differed from the f64 ones by more than the band.
    pub fn exceeds_band(&self) -> bool {
        self.band > 0.0 && (self.max_margin_difference > self.band || self.max_margin_difference.is_nan())
    }
}

/// The adapter of a run made of parts (shards, a sweep's points): the distinct adapters, sorted
/// and joined by " + ", so that it depends on which adapters ran it, never on the order of the
/// parts or on how many there were.
pub(crate) fn merged_adapters<'a>(adapters: impl IntoIterator<Item = &'a str>) -> String {
    let mut set: Vec<&str> = adapters.into_iter().flat_map(|a| a.split(" + ")).collect();
    set.sort_unstable();
    set.dedup();
    set.join(" + ")
}

/// Runs of more groups than this keep no per-group list (the certificate's `groups`, a state's
/// rows): their summary comes from the outcome histogram alone, whose size does not grow with G.
pub const GROUP_LIST_LIMIT: usize = 10_000;

/// The bounds of one group (docs/design.md §5): functions of its events and support constraints alone,
/// given P and δ, so that a histogram of those two numbers carries every summary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupBounds {
    /// p̂ = c/P.
    pub p_hat: f64,
    /// σ̂² = c(P − c)/(P(P − 1)).
    pub variance: f64,
    /// Empirical Bernstein ε_B.
    pub eps_b: f64,
    /// Hoeffding ε_H.
    pub eps_h: f64,
    /// The scenario quantity ε_S.
    pub eps_s: f64,
    /// One-sided Clopper–Pearson upper bound.
    pub cp: f64,
    /// Added to every bound (the strict replay check's disagreement bound), else 0.
    pub extra: f64,
}

impl GroupBounds {
    /// The bounds of a group of `p` rollouts with `events` events and `support` support constraints.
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

    /// B, H, CP and ε_S raised by `q` (a union bound with another event of probability ≤ q).
    pub(crate) fn widened(self, q: f64) -> Self {
        Self {
            eps_b: self.eps_b + q,
            eps_h: self.eps_h + q,
            eps_s: self.eps_s + q,
            cp: (self.cp + q).min(1.0),
            extra: self.extra + q,
            ..self
        }
    }

    /// B = p̂ + ε_B.
    pub(crate) fn bound_b(&self) -> f64 {
        self.p_hat + self.eps_b
    }

    /// H = p̂ + ε_H.
    pub(crate) fn bound_h(&self) -> f64 {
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

    /// A bound is satisfied when it is ≥ p_ref (docs/design.md §5).
    pub(crate) fn set_satisfaction(&mut self, p_ref: f64) {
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
    /// Events c of the groups counted.
    pub events: u64,
    /// Their support constraints d.
    pub support: usize,
    /// How many groups had (c, d).
    pub groups: u64,
}

/// All that a summary needs of the groups: how many had each (events, support constraints), in
/// that order, and the sum of their plug-in bounds. Its size is bounded by the distinct outcomes
/// (at most 2(P + 1)) however many groups there are, and both parts add exactly, so shards merge
/// in any order to the same bits.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Outcomes {
    /// Groups by (events, support), in that order.
    pub histogram: Vec<Outcome>,
    /// Σ over the groups of the plug-in bound, in units of 2⁻⁶⁴ (integers add exactly); written
    /// as a decimal string, since JSON numbers beyond 2⁶⁴ do not survive every reader.
    #[serde(with = "decimal_u128")]
    pub plugin_sum: u128,
}

/// A u128 as its decimal text.
mod decimal_u128 {
    use serde::{Deserialize, Deserializer, Serializer};

    pub(crate) fn serialize<S: Serializer>(v: &u128, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&v.to_string())
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u128, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(|_| serde::de::Error::custom(format!("plugin_sum {text:?}: expected a decimal integer")))
    }
}

/// 2⁶⁴, the unit of `Outcomes::plugin_sum`.
const PLUGIN_UNIT: f64 = 18_446_744_073_709_551_616.0;

impl Outcomes {
    /// Groups counted.
    pub(crate) fn groups(&self) -> u64 {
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
    pub(crate) fn add(&mut self, s: &GroupScore) {
        self.count(s.events, s.support, 1);
        self.plugin_sum += (s.plugin.clamp(0.0, 1.0) * PLUGIN_UNIT).round() as u128;
    }

    /// Adds another shard's outcomes.
    pub(crate) fn merge(&mut self, other: &Outcomes) {
        for o in &other.histogram {
            self.count(o.events, o.support, o.groups);
        }
        self.plugin_sum += other.plugin_sum;
    }
}

/// Averages and satisfaction fractions over the groups, from their outcome histogram (with every
/// bound raised by `extra`); the plug-in satisfaction needs each group's plug-in bound, so it
/// comes from `rows` (the listed groups) and is None when they are not listed.
pub(crate) fn summarize(
    sc: &Scenario,
    outcomes: &Outcomes,
    rows: &[GroupRow],
    reference: &Reference,
    extra: f64,
) -> Averages {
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
    Averages {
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
    cert.summary = Averages { plugin, ..summarize(&cert.config, &outcomes, &cert.groups, &cert.reference, q) };
}

//! The mergeable reducer state of a run: what a shard, a checkpoint or a whole run holds, in
//! memory bounded by the batch and the distinct group outcomes (one row per group only up to
//! `GROUP_LIST_LIMIT` groups); `merge` merges a complete set of shards into what the
//! `Certificate` is built from, so an unsharded run (the single shard 1/1) and its merged shards are
//! byte-identical. State files carry a SHA-256 digest of their content and are checked field by
//! field when read (docs/design.md §8).

use super::Shard;
use crate::certificate::{GroupBounds, GroupRow, Merged, Outcomes, GROUP_LIST_LIMIT};
use crate::error::{Error, StateError};
use crate::scenario::{Normalizer, Scenario, ValidScenario};
use crate::score::{Counts, GroupScore};
use crate::stats;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::ops::Range;

/// The reducer state of one shard of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// The psicert that made it: states of other versions are not merged.
    pub psicert_version: String,
    /// The backend's name.
    pub backend: String,
    /// What ran the backend.
    pub adapter: String,
    /// The whole config as TOML (every key).
    pub config: String,
    /// Which part of the run.
    pub shard: Shard,
    /// H_ij of the calibrated or fixed normaliser (every shard computes the same).
    pub normalizer_values: Vec<f64>,
    /// The calibration batch's counts (the same in every shard; counted once when merged).
    pub calibration_counts: Counts,
    /// This shard's groups and the next one to run.
    pub groups: Range<u64>,
    /// The next group to run.
    pub next_group: u64,
    /// One row per finished group, when the run lists its groups (at most `GROUP_LIST_LIMIT`).
    pub rows: Vec<GroupRow>,
    /// Every finished group's outcome and plug-in bound.
    pub outcomes: Outcomes,
    /// This shard's part of the reference batch (offsets from its base) and the next to run.
    pub reference: Range<u64>,
    /// The next reference rollout to run (an offset from the batch's base).
    pub next_reference: u64,
    /// Events among the reference rollouts done.
    pub reference_events: u64,
    /// Counts of this shard's groups and reference rollouts.
    pub counts: Counts,
}

impl RunState {
    /// The scenario this state was made for.
    pub fn scenario(&self, file: &str) -> Result<ValidScenario, StateError> {
        parse_config(file, "config", &self.config)
    }

    /// Whether every group and reference rollout of the shard is done.
    pub fn complete(&self) -> bool {
        self.next_group == self.groups.end && self.next_reference == self.reference.end
    }
}

/// The scenario a state's recorded config (`field`) gives, validated.
pub(crate) fn parse_config(file: &str, field: &str, text: &str) -> Result<ValidScenario, StateError> {
    let bad = |m: String| StateError::Field { file: file.into(), field: field.into(), value: "…".into(), message: m };
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| bad(e.to_string()))?;
    let mut sc = Scenario::default();
    sc.apply_table(&table).map_err(|e| bad(e.to_string()))?;
    sc.valid().map_err(|e| bad(e.to_string()))
}

/// A state made by another psicert is refused: its numbers may differ in the last bit.
pub(crate) fn check_version(file: &str, found: &str) -> Result<(), StateError> {
    if found != env!("CARGO_PKG_VERSION") {
        return Err(StateError::Version {
            file: file.into(),
            found: found.into(),
            this: env!("CARGO_PKG_VERSION").into(),
        });
    }
    Ok(())
}

/// Whether `sc` can be sharded or checkpointed: the reference batch must be scorable in parts.
pub fn check_splittable(sc: &Scenario) -> Result<(), crate::scenario::ScenarioError> {
    if sc.normalizer == Normalizer::Group {
        return Err(crate::scenario::ScenarioError::OutOfRange {
            key: "normalizer".into(),
            value: "\"group\"".into(),
            allowed: "\"calibrated\" (the default), \"rollout\" or a number to shard or checkpoint a run: the group \
                      normaliser scores the reference batch by its own maximum, so that batch cannot be split"
                .into(),
        });
    }
    Ok(())
}

impl RunState {
    /// Checks that the state is one psicert could have written for its own config: every range
    /// and count consistent, every group exactly once, every row's bounds what its events give.
    /// Returns the scenario. `file` names the state in errors.
    pub(crate) fn check(&self, file: &str) -> Result<ValidScenario, StateError> {
        let bad = |field: &str, value: &dyn std::fmt::Display, message: String| StateError::Field {
            file: file.into(),
            field: field.into(),
            value: value.to_string(),
            message,
        };
        check_version(file, &self.psicert_version)?;
        let sc = self.scenario(file)?;
        let sh = self.shard;
        if sh.count == 0 || sh.index >= sh.count {
            return Err(bad("shard", &format!("{}/{}", sh.index + 1, sh.count), "must be I/N with 1 ≤ I ≤ N".into()));
        }
        sh.check_count(sc.groups as u64, sc.reference_rollouts as u64)
            .map_err(|m| bad("shard", &format!("{}/{}", sh.index + 1, sh.count), m))?;
        if !crate::backend::NAMES.contains(&self.backend.as_str()) {
            return Err(bad("backend", &self.backend, format!("must be one of {}", crate::backend::NAMES.join(", "))));
        }
        let range = |r: &Range<u64>| format!("{}..{}", r.start, r.end);
        let (groups, reference) = (sh.part(sc.groups as u64), sh.part(sc.reference_rollouts as u64));
        if self.groups != groups {
            return Err(bad(
                "groups",
                &range(&self.groups),
                format!("shard {}/{} holds groups {}", sh.index + 1, sh.count, range(&groups)),
            ));
        }
        if self.reference != reference {
            return Err(bad(
                "reference",
                &range(&self.reference),
                format!("shard {}/{} holds reference rollouts {}", sh.index + 1, sh.count, range(&reference)),
            ));
        }
        let within = |v: u64, r: &Range<u64>| r.start <= v && v <= r.end;
        if !within(self.next_group, &groups) {
            return Err(bad("next_group", &self.next_group, format!("must be in {}..={}", groups.start, groups.end)));
        }
        if !within(self.next_reference, &reference) {
            return Err(bad(
                "next_reference",
                &self.next_reference,
                format!("must be in {}..={}", reference.start, reference.end),
            ));
        }
        let (done_groups, done_reference) = (self.next_group - groups.start, self.next_reference - reference.start);
        let pairs = match sc.normalizer {
            Normalizer::Calibrated | Normalizer::Fixed(_) => sc.barriers(),
            Normalizer::Group | Normalizer::Rollout => 0,
        };
        let h = &self.normalizer_values;
        let value_ok = |v: f64| match sc.normalizer {
            Normalizer::Fixed(f) => v == f,
            // A calibration batch's largest hmax, floored at ε_n (`score::Scorer`).
            _ => v.is_finite() && v >= stats::EPS_N,
        };
        if h.len() != pairs || !h.iter().all(|&v| value_ok(v)) {
            return Err(bad(
                "normalizer_values",
                &format!("{h:?}"),
                format!(
                    "must be {pairs} values, the normaliser {} gives (finite, at least ε_n = {:e})",
                    sc.normalizer,
                    stats::EPS_N
                ),
            ));
        }
        let steps = sc.steps as u64;
        // Re-simulations in f64 happen on an f32 backend only.
        let f32_backend = self.backend == "gpu";
        let counts_ok = |field: &str, c: &Counts, rollouts: u64| {
            let n = c.rollouts;
            let fine = n == rollouts
                && c.rollouts_with_solver_failures <= n.min(c.solver_failures)
                && c.solver_failures <= n.saturating_mul(steps)
                && c.nonfinite <= n
                && c.init_failed <= n
                && c.rerun_f64 <= n
                && c.refined_f64 <= n
                && (f32_backend || (c.rerun_f64 == 0 && c.refined_f64 == 0));
            if fine {
                Ok(())
            } else {
                Err(bad(
                    field,
                    &format!("{c:?}"),
                    format!(
                        "must count {rollouts} rollouts, no part of them more than all{}",
                        if f32_backend { "" } else { ", and no f64 re-simulation on an f64 backend" }
                    ),
                ))
            }
        };
        let calibration = if sc.normalizer == Normalizer::Calibrated { sc.calibration_rollouts as u64 } else { 0 };
        counts_ok("calibration_counts", &self.calibration_counts, calibration)?;
        let p = sc.per_group as u64;
        counts_ok("counts", &self.counts, done_groups * p + done_reference)?;
        if self.reference_events > done_reference {
            return Err(bad(
                "reference_events",
                &self.reference_events,
                format!("must be ≤ the {done_reference} reference rollouts done"),
            ));
        }
        let o = &self.outcomes;
        if o.groups() != done_groups {
            return Err(bad("outcomes", &o.groups(), format!("must count the {done_groups} groups done")));
        }
        let sorted = o.histogram.windows(2).all(|w| (w[0].events, w[0].support) < (w[1].events, w[1].support));
        if !sorted || o.histogram.iter().any(|e| e.events > p || e.support > 1 || e.groups == 0) {
            return Err(bad(
                "outcomes",
                &"…",
                format!("each entry must have events ≤ P = {p}, support 0 or 1, groups ≥ 1, in order"),
            ));
        }
        if o.plugin_sum > u128::from(done_groups) << 64 {
            return Err(bad("outcomes.plugin_sum", &o.plugin_sum, "must be at most one per group".into()));
        }
        let listed = sc.groups <= GROUP_LIST_LIMIT;
        if !listed && !self.rows.is_empty() {
            return Err(bad(
                "rows",
                &self.rows.len(),
                format!("a run of more than {GROUP_LIST_LIMIT} groups lists none"),
            ));
        }
        if listed {
            if self.rows.len() as u64 != done_groups {
                return Err(bad(
                    "rows",
                    &self.rows.len(),
                    format!("must hold one row for each of the {done_groups} groups done"),
                ));
            }
            let mut from_rows = Outcomes::default();
            let mut rows_counts = Counts::default();
            for (k, r) in self.rows.iter().enumerate() {
                let field = |name: &str| format!("rows[{k}].{name}");
                if r.group as u64 != groups.start + k as u64 {
                    return Err(bad(
                        &field("group"),
                        &r.group,
                        format!("must be {} (each group once, in order)", groups.start + k as u64),
                    ));
                }
                if r.events > p || r.support > 1 {
                    return Err(bad(&field("events"), &r.events, format!("must be ≤ P = {p} (support 0 or 1)")));
                }
                let b = GroupBounds::new(r.events, r.support, p, sc.delta);
                let derived = [
                    ("p_hat", r.p_hat, b.p_hat),
                    ("variance", r.variance, b.variance),
                    ("eps_b", r.eps_b, b.eps_b),
                    ("bound_b", r.bound_b, b.bound_b()),
                    ("eps_h", r.eps_h, b.eps_h),
                    ("bound_h", r.bound_h, b.bound_h()),
                    ("eps_s", r.eps_s, b.eps_s),
                    ("cp", r.cp, b.cp),
                ];
                for (name, got, want) in derived {
                    if got.to_bits() != want.to_bits() {
                        return Err(bad(
                            &field(name),
                            &got,
                            format!("disagrees with the row's events = {} (which give {want})", r.events),
                        ));
                    }
                }
                if r.b_sat || r.h_sat || r.s_sat || r.cp_sat {
                    return Err(bad(
                        &field("cp_sat"),
                        &r.cp_sat,
                        "satisfaction is set only once p_ref is known".into(),
                    ));
                }
                counts_ok(&field("counts"), &r.counts, p)?;
                let unit = |v: f64| (0.0..=1.0).contains(&v);
                let constant = |v: f64| v.is_finite() && v >= 0.0;
                if !unit(r.z_min) {
                    return Err(bad(&field("z_min"), &r.z_min, "must be in [0, 1] (a score Z_p)".into()));
                }
                if !r.plugin_h_min.is_finite() || !constant(r.plugin_sigma2) || !constant(r.plugin_c) {
                    return Err(bad(
                        &field("plugin_h_min"),
                        &format!("({}, {}, {})", r.plugin_h_min, r.plugin_sigma2, r.plugin_c),
                        "the plug-in constants (h_min, σ², c) must be finite, σ² and c ≥ 0".into(),
                    ));
                }
                let plugin =
                    stats::theorem2_bound(r.plugin_h_min, r.plugin_sigma2, r.plugin_c, sc.steps, sc.barriers());
                if plugin.to_bits() != r.plugin.to_bits() {
                    return Err(bad(
                        &field("plugin"),
                        &r.plugin,
                        format!("disagrees with the row's plug-in constants (which give {plugin})"),
                    ));
                }
                rows_counts.merge(&r.counts);
                from_rows.add(&GroupScore {
                    events: r.events,
                    support: r.support,
                    z_min: r.z_min,
                    plugin_h_min: r.plugin_h_min,
                    plugin_sigma2: r.plugin_sigma2,
                    plugin_c: r.plugin_c,
                    plugin: r.plugin,
                    counts: r.counts,
                });
            }
            if from_rows != self.outcomes {
                return Err(bad("outcomes", &"…", "disagree with the rows".into()));
            }
            // The groups' counts are part of the totals (the rest is the reference batch's).
            let c = &self.counts;
            let within = |part: u64, whole: u64| part <= whole;
            let parts_fit = within(rows_counts.solver_failures, c.solver_failures)
                && within(rows_counts.rollouts_with_solver_failures, c.rollouts_with_solver_failures)
                && within(rows_counts.nonfinite, c.nonfinite)
                && within(rows_counts.init_failed, c.init_failed)
                && within(rows_counts.rerun_f64, c.rerun_f64)
                && rows_counts.rollouts + done_reference == c.rollouts;
            if !parts_fit {
                return Err(bad(
                    "counts",
                    &format!("{c:?}"),
                    format!("must hold the rows' counts ({rows_counts:?}) and the reference batch's"),
                ));
            }
        }
        Ok(sc)
    }

    fn done(&self) -> (u64, u64) {
        (self.next_group - self.groups.start, self.next_reference - self.reference.start)
    }
}

/// Merges a complete set of shard states (any order), each named for errors, into what the
/// certificate is built from (`Merged::certificate`): every part checked, then their counts
/// added in shard order.
pub fn merge(parts: &[(String, RunState)]) -> Result<Merged, Error> {
    let (first_name, first) = parts.first().ok_or(StateError::Empty)?;
    let n = first.shard.count;
    // Held by part, never by shard count (a part claiming 10⁹ shards costs nothing here).
    let mut seen: std::collections::BTreeMap<u64, &str> = std::collections::BTreeMap::new();
    let mut scenario = None;
    for (name, part) in parts {
        let sc = part.check(name)?;
        if part.backend != first.backend {
            return Err(StateError::Backend {
                file: name.clone(),
                found: part.backend.clone(),
                first: first_name.clone(),
                expected: first.backend.clone(),
            }
            .into());
        }
        if part.config != first.config
            || part.normalizer_values != first.normalizer_values
            || part.calibration_counts != first.calibration_counts
        {
            return Err(StateError::Config { file: name.clone(), first: first_name.clone() }.into());
        }
        if part.shard.count != n {
            return Err(StateError::ShardCount {
                file: name.clone(),
                index: part.shard.index + 1,
                count: part.shard.count,
                expected: n,
            }
            .into());
        }
        if let Some(other) = seen.insert(part.shard.index, name) {
            return Err(StateError::Duplicate {
                file: name.clone(),
                index: part.shard.index + 1,
                count: n,
                other: other.into(),
            }
            .into());
        }
        if !part.complete() {
            let (groups, reference) = part.done();
            return Err(StateError::Incomplete {
                file: name.clone(),
                index: part.shard.index + 1,
                count: n,
                groups,
                total_groups: part.groups.end - part.groups.start,
                reference,
                total_reference: part.reference.end - part.reference.start,
            }
            .into());
        }
        scenario = Some(sc);
    }
    let present: Vec<u64> = seen.keys().copied().collect();
    if let Some((missing, k)) = Shard::missing(&present, n) {
        return Err(StateError::Missing { missing, count: n, several: k > 1 }.into());
    }
    let sc = scenario.expect("at least one part");
    let mut ordered: Vec<&RunState> = parts.iter().map(|(_, p)| p).collect();
    ordered.sort_by_key(|p| p.shard.index);

    let mut counts = first.calibration_counts;
    let mut rows = Vec::new();
    let mut outcomes = Outcomes::default();
    let mut events = 0;
    for part in &ordered {
        counts.merge(&part.counts);
        rows.extend(part.rows.iter().cloned());
        outcomes.merge(&part.outcomes);
        events += part.reference_events;
    }
    Ok(Merged {
        backend: first.backend.clone(),
        adapter: crate::certificate::merged_adapters(ordered.iter().map(|p| p.adapter.as_str())),
        normalizer_values: first.normalizer_values.clone(),
        config: sc,
        counts,
        rows,
        outcomes,
        reference_events: events,
    })
}

/// The format a state file declares.
const FORMAT: &str = "psicert-state-1";

/// A state file: the state, and the SHA-256 digest of its exact text.
#[derive(Deserialize)]
struct StateFile<'a> {
    format: String,
    sha256: String,
    #[serde(borrow)]
    state: &'a serde_json::value::RawValue,
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Reads a state file (a shard's output or a checkpoint): verifies its digest, then checks its
/// fields (checked as it is read).
pub fn read(path: &std::path::Path) -> Result<RunState, StateError> {
    let file = path.display().to_string();
    let body = unseal(path, FORMAT)?;
    let st: RunState = serde_json::from_str(&body)
        .map_err(|e| StateError::File { file: file.clone(), message: format!("not a psicert state ({e})") })?;
    st.check(&file)?;
    Ok(st)
}

/// A state as the file `read` takes back: the state's JSON and its digest.
pub fn to_json(st: &RunState) -> String {
    seal(FORMAT, &serde_json::to_string(st).expect("a state serialises"))
}

/// The format a state file declares, if it is one (to tell a run's shards from a sweep's).
/// `seal` writes the format first, so the head of the file is enough (a part may be large).
pub fn format_of(path: &std::path::Path) -> Option<String> {
    use std::io::Read;
    let mut head = [0u8; 96];
    let n = std::fs::File::open(path).ok()?.read(&mut head).ok()?;
    let rest = std::str::from_utf8(&head[..n]).ok()?.strip_prefix("{\"format\":\"")?;
    Some(rest[..rest.find('"')?].to_string())
}

/// `body` (JSON) in a state file of `format`, with the SHA-256 digest of its exact text.
pub(crate) fn seal(format: &str, body: &str) -> String {
    format!("{{\"format\":\"{format}\",\"sha256\":\"{}\",\"state\":{body}}}\n", sha256_hex(body.as_bytes()))
}

/// The body of the state file at `path` of `format`, its digest verified.
pub(crate) fn unseal(path: &std::path::Path, format: &str) -> Result<String, StateError> {
    let file = path.display().to_string();
    let err = |message: String| StateError::File { file: file.clone(), message };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let f: StateFile = serde_json::from_str(&text).map_err(|e| err(format!("not a psicert state file ({e})")))?;
    if f.format != format {
        return Err(err(format!("format {:?}: expected {format:?}", f.format)));
    }
    let digest = sha256_hex(f.state.get().as_bytes());
    if digest != f.sha256 {
        return Err(err(format!(
            "the content does not match its digest (sha256 {digest}, recorded {}): the file was changed or damaged after psicert wrote it",
            f.sha256
        )));
    }
    Ok(f.state.get().to_string())
}

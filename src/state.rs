//! The mergeable reducer state of a run: what a shard, a checkpoint or a whole run holds, in
//! O(groups) memory and never one entry per rollout. `run` fills one (resuming from a
//! checkpoint if given), `finalize` merges any complete set of shards into the `Certificate`;
//! an unsharded run is the single shard 0/1, so a merged certificate is byte-identical to it.

use crate::backend::{Backend, BackendError};
use crate::certificate::{
    for_each_group, for_each_rollout, group_row, summarize, Certificate, Counts, GroupRow, Reference, Scorer,
    P_REF_CONFIDENCE, REFERENCE_BASE,
};
use crate::dynamics::RolloutSummary;
use crate::scenario::{Normalizer, Scenario};
use crate::stats;
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// Which part of a run: shard `index` of `count` (0-based), as `--shard I/N` (1-based) says.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Parses `I/N` with 1 ≤ I ≤ N (the form job arrays count in).
    pub fn parse(text: &str) -> Result<Self, String> {
        let bad = || format!("--shard {text}: expected I/N with 1 ≤ I ≤ N, e.g. 3/8");
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (i, n): (u64, u64) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if n == 0 || i == 0 || i > n {
            return Err(bad());
        }
        Ok(Shard { index: i - 1, count: n })
    }

    /// This shard's part of `0 .. total`: [⌊I·T/N⌋, ⌊(I+1)·T/N⌋), so the parts tile it exactly
    /// whether or not N divides T.
    pub fn part(&self, total: u64) -> Range<u64> {
        let at = |i: u64| (u128::from(total) * u128::from(i) / u128::from(self.count)) as u64;
        at(self.index)..at(self.index + 1)
    }
}

/// Why states cannot be merged or resumed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StateError {
    #[error("no parts to merge")]
    Empty,
    #[error("part {0}: made by psicert {1}, this is psicert {2}")]
    Version(usize, String, String),
    #[error("part {0}: its config differs from part 1's; shards of one run share every key")]
    Config(usize),
    #[error("part {0}: made by backend {1}, part 1 by {2}; f32 and f64 backends give slightly different numbers, so one run uses one backend")]
    Backend(usize, String, String),
    #[error("part {0}: shard {1}/{2} does not belong with shard count {3}")]
    ShardCount(usize, u64, u64, u64),
    #[error("shard {0}/{1} is missing")]
    Missing(u64, u64),
    #[error("shard {0}/{1} appears twice")]
    Duplicate(u64, u64),
    #[error("shard {0}/{1} is incomplete ({2} of {3} groups, {4} of {5} reference rollouts); resume it with --resume")]
    Incomplete(u64, u64, u64, u64, u64, u64),
    #[error("{0}")]
    Invalid(String),
}

/// The reducer state of one shard of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    pub psicert_version: String,
    pub backend: String,
    pub adapter: String,
    /// The whole config as TOML (every key).
    pub config: String,
    pub shard: Shard,
    /// H_ij of the calibrated or fixed normaliser (every shard computes the same).
    pub normalizer_values: Vec<f64>,
    /// The calibration batch's counts (the same in every shard; counted once when merged).
    pub calibration_counts: Counts,
    /// This shard's groups and the next one to run.
    pub groups: Range<u64>,
    pub next_group: u64,
    pub rows: Vec<GroupRow>,
    /// This shard's part of the reference batch (offsets from its base) and the next to run.
    pub reference: Range<u64>,
    pub next_reference: u64,
    pub reference_events: u64,
    /// Counts of this shard's groups and reference rollouts.
    pub counts: Counts,
}

impl RunState {
    /// The scenario this state was made for.
    pub fn scenario(&self) -> Result<Scenario, StateError> {
        let table: toml::Table =
            self.config.parse().map_err(|e: toml::de::Error| StateError::Invalid(e.to_string()))?;
        let mut sc = Scenario::default();
        sc.apply_table(&table).map_err(|e| StateError::Invalid(e.to_string()))?;
        Ok(sc)
    }

    pub fn complete(&self) -> bool {
        self.next_group == self.groups.end && self.next_reference == self.reference.end
    }
}

/// Rollouts between two calls of the checkpoint callback, by default.
pub const DEFAULT_STEP: u64 = 1 << 16;

/// Runs shard `shard` of `sc` on `backend`, starting from `resume` if given, and calls
/// `checkpoint` with the state after every `step` rollouts or so (whole groups). The
/// calibration batch is recomputed (it is deterministic and small) rather than stored.
pub fn run(
    backend: &dyn Backend,
    sc: &Scenario,
    shard: Shard,
    resume: Option<RunState>,
    step: u64,
    checkpoint: &mut dyn FnMut(&RunState) -> std::io::Result<()>,
    progress: &mut dyn FnMut(u64),
) -> Result<RunState, BackendError> {
    backend.check(sc)?;
    let mut calibration_counts = Counts::default();
    let scorer = Scorer::new(backend, sc, &mut calibration_counts)?;
    progress(calibration_counts.rollouts);
    let p = sc.per_group as u64;
    let (groups_per_step, reference_per_step) = ((step / p).max(1), step.max(1));
    let mut st = match resume {
        Some(st) => st,
        None => {
            let groups = shard.part(sc.groups as u64);
            let reference = shard.part(sc.reference_rollouts as u64);
            RunState {
                psicert_version: env!("CARGO_PKG_VERSION").into(),
                backend: backend.name().into(),
                adapter: backend.adapter(),
                config: sc.to_toml(),
                shard,
                normalizer_values: scorer.normalizer_values(),
                calibration_counts,
                next_group: groups.start,
                groups,
                rows: Vec::new(),
                next_reference: reference.start,
                reference,
                reference_events: 0,
                counts: Counts::default(),
            }
        }
    };
    let io = |e: std::io::Error| BackendError::Checkpoint(e.to_string());

    while st.next_group < st.groups.end {
        let last = st.groups.end.min(st.next_group + groups_per_step);
        for_each_group(backend, sc, st.next_group..last, |g, batch| {
            let refined = scorer.prepare(batch);
            let row = group_row(sc, &scorer, g, batch);
            st.counts.merge(&row.counts);
            st.counts.refined_f64 += refined;
            st.rows.push(row);
        })?;
        progress((last - st.next_group) * p);
        st.next_group = last;
        checkpoint(&st).map_err(io)?;
    }

    let score = |batch: &mut [RolloutSummary], st: &mut RunState| {
        st.counts.refined_f64 += scorer.prepare(batch);
        let z = scorer.scores(batch);
        for (s, z) in batch.iter().zip(z) {
            st.counts.add(s);
            st.reference_events += u64::from(scorer.event(s, z));
        }
    };
    if sc.normalizer == Normalizer::Group {
        // The group normaliser of the reference batch is its own maximum: hold it all.
        let mut all = Vec::new();
        let (start, n) = (st.next_reference, st.reference.end - st.next_reference);
        for_each_rollout(backend, sc, REFERENCE_BASE + start, n, |s| all.push(s))?;
        score(&mut all, &mut st);
        progress(n);
        st.next_reference = st.reference.end;
    }
    while st.next_reference < st.reference.end {
        let n = (st.reference.end - st.next_reference).min(reference_per_step);
        let mut batch = Vec::with_capacity(n as usize);
        for_each_rollout(backend, sc, REFERENCE_BASE + st.next_reference, n, |s| batch.push(s))?;
        score(&mut batch, &mut st);
        progress(n);
        st.next_reference += n;
        checkpoint(&st).map_err(io)?;
    }
    Ok(st)
}

/// Whether `sc` can be sharded or checkpointed: the reference batch must be scorable in parts.
pub fn check_splittable(sc: &Scenario) -> Result<(), String> {
    if sc.normalizer == Normalizer::Group {
        return Err(
            "normalizer = \"group\": the reference batch is normalised by its own maximum, so it cannot be split \
                    into shards or checkpoints; use \"calibrated\" (the default), \"rollout\" or a number"
                .into(),
        );
    }
    Ok(())
}

/// Merges a complete set of shard states (any order) into the certificate.
pub fn finalize(parts: &[RunState]) -> Result<Certificate, StateError> {
    let first = parts.first().ok_or(StateError::Empty)?;
    let n = first.shard.count;
    let mut seen = vec![false; n as usize];
    for (k, part) in parts.iter().enumerate() {
        if part.psicert_version != env!("CARGO_PKG_VERSION") {
            return Err(StateError::Version(k + 1, part.psicert_version.clone(), env!("CARGO_PKG_VERSION").into()));
        }
        if part.backend != first.backend {
            return Err(StateError::Backend(k + 1, part.backend.clone(), first.backend.clone()));
        }
        if part.config != first.config || part.normalizer_values != first.normalizer_values {
            return Err(StateError::Config(k + 1));
        }
        if part.shard.count != n || part.shard.index >= n {
            return Err(StateError::ShardCount(k + 1, part.shard.index + 1, part.shard.count, n));
        }
        if std::mem::replace(&mut seen[part.shard.index as usize], true) {
            return Err(StateError::Duplicate(part.shard.index + 1, n));
        }
        if !part.complete() {
            return Err(StateError::Incomplete(
                part.shard.index + 1,
                n,
                part.next_group - part.groups.start,
                part.groups.end - part.groups.start,
                part.next_reference - part.reference.start,
                part.reference.end - part.reference.start,
            ));
        }
    }
    if let Some(missing) = seen.iter().position(|s| !s) {
        return Err(StateError::Missing(missing as u64 + 1, n));
    }
    let sc = first.scenario()?;
    let mut ordered: Vec<&RunState> = parts.iter().collect();
    ordered.sort_by_key(|p| p.shard.index);

    let mut counts = first.calibration_counts;
    let mut rows = Vec::with_capacity(sc.groups);
    let mut events = 0;
    for part in &ordered {
        counts.merge(&part.counts);
        rows.extend(part.rows.iter().cloned());
        events += part.reference_events;
    }
    let n_ref = sc.reference_rollouts as u64;
    let p_ref = events as f64 / n_ref as f64;
    let reference = Reference {
        rollouts: n_ref,
        events,
        p_ref,
        interval: stats::clopper_pearson_interval(events, n_ref, 1.0 - P_REF_CONFIDENCE),
        confidence: P_REF_CONFIDENCE,
    };
    for r in rows.iter_mut() {
        r.set_satisfaction(p_ref);
    }
    let mut adapters: Vec<&str> = Vec::new();
    for part in &ordered {
        if !adapters.contains(&part.adapter.as_str()) {
            adapters.push(&part.adapter);
        }
    }
    Ok(Certificate {
        psicert_version: env!("CARGO_PKG_VERSION"),
        backend: first.backend.clone(),
        adapter: adapters.join(" + "),
        seed: sc.seed,
        summary: summarize(&sc, &rows, &reference),
        config: sc,
        normalizer_values: first.normalizer_values.clone(),
        reference,
        groups: rows,
        counts,
        replay_check: None,
    })
}

/// Reads a state file (a shard's output or a checkpoint).
pub fn read(path: &std::path::Path) -> Result<RunState, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: not a psicert state file ({e})", path.display()))
}

/// A state as the JSON that `read` takes back.
pub fn to_json(st: &RunState) -> String {
    serde_json::to_string(st).expect("a state serialises") + "\n"
}

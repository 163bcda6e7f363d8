//! The run driver: streams ranges of rollouts through a backend, group by group and then the
//! reference batch, into a mergeable state (`state`), one shard of a run at a time (`shard`),
//! checkpointing as it goes; `certify` is a whole run.

mod shard;
pub mod state;

/// The global indices of the calibration and reference batches (groups start at 0).
pub use crate::score::{CALIBRATION_BASE, REFERENCE_BASE};
pub use shard::Shard;
pub use state::{check_splittable, merge, read, to_json, RunState};

use crate::backend::{Backend, BackendError};
use crate::certificate::{Certificate, GroupBounds, GroupRow, Outcomes, GROUP_LIST_LIMIT};
use crate::dynamics::RolloutSummary;
use crate::error::{Error, StateError};
use crate::scenario::{Normalizer, Scenario, ValidScenario};
use crate::score::{score_group, Counts, Scorer};
use std::collections::HashMap;

/// Streams rollouts `start .. start + count` through the backend, handing each to `each`.
pub(crate) fn for_each_rollout(
    backend: &dyn Backend,
    sc: &ValidScenario,
    start: u64,
    count: u64,
    mut each: impl FnMut(RolloutSummary),
) -> Result<(), BackendError> {
    backend.stream(sc, start..start + count, &mut each)
}

/// Runs groups `groups` of `sc` (group g holds rollouts gP … (g+1)P − 1) in large chunks,
/// handing each complete group to `each` in order (mutable, so near-threshold f32 rollouts can
/// be re-simulated in place).
pub(crate) fn for_each_group(
    backend: &dyn Backend,
    sc: &ValidScenario,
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

/// Rollouts a certificate of `sc` simulates (calibration, reference and groups): the total of
/// what `certify_with` reports to its progress callback.
pub(crate) fn rollouts_needed(sc: &Scenario) -> u64 {
    let cal = if sc.normalizer == Normalizer::Calibrated { sc.calibration_rollouts } else { 0 };
    (cal + sc.reference_rollouts + sc.groups * sc.per_group) as u64
}

/// Runs the whole certificate of `sc` on `backend` (`psicert run`): G groups of P rollouts, the
/// calibration batch where the normaliser needs it, and the reference batch.
pub fn run_fixed(backend: &dyn Backend, sc: &ValidScenario) -> Result<Certificate, Error> {
    run_fixed_with(backend, sc, &mut |_| {})
}

/// `run_fixed`, calling `progress(n)` as each n further rollouts are done.
pub fn run_fixed_with(
    backend: &dyn Backend,
    sc: &ValidScenario,
    progress: &mut dyn FnMut(u64),
) -> Result<Certificate, Error> {
    let hooks = Hooks { progress: Some(progress), ..Default::default() };
    let state = run_shard(backend, sc, Shard::WHOLE, None, DEFAULT_STEP, hooks)?;
    Ok(merge(&[("the run".into(), state)])?.certificate())
}

/// Rollouts between two calls of the checkpoint callback, by default.
pub const DEFAULT_STEP: u64 = 1 << 16;

/// A checkpoint waits for 1/CHECKPOINT_SHARE of the rollouts its rows stand for (see `run`).
pub(crate) const CHECKPOINT_SHARE: u64 = 8;

/// A finished group as the per-group hook sees it: its row, its rollouts, their scores Z_p.
pub(crate) type GroupHook<'a> = dyn FnMut(&GroupRow, &[RolloutSummary], &[f64]) -> Result<(), Error> + 'a;

/// The state after every `step` rollouts or so: a checkpoint to write.
pub(crate) type CheckpointHook<'a> = dyn FnMut(&RunState) -> std::io::Result<()> + 'a;

/// What a run reports as it goes; any hook may be left out.
#[derive(Default)]
pub struct Hooks<'a> {
    /// The state after every `step` rollouts or so (whole groups): a checkpoint to write.
    pub checkpoint: Option<&'a mut CheckpointHook<'a>>,
    /// Each finished group, in order (per-group and per-rollout rows are streamed from here).
    pub group: Option<&'a mut GroupHook<'a>>,
    /// n, as each n further rollouts are done.
    pub progress: Option<&'a mut dyn FnMut(u64)>,
    /// Each scored batch of the reference batch: its first offset from the batch's base and the
    /// event of each rollout (the paired comparisons of a sweep are built from these).
    pub reference: Option<&'a mut ReferenceHook<'a>>,
}

/// See [`Hooks::reference`].
pub(crate) type ReferenceHook<'a> = dyn FnMut(u64, &[bool]) + 'a;

/// Runs shard `shard` of `sc` on `backend`, starting from `resume` if given (which must be a
/// state of this run, with the normaliser this run's calibration batch gives), and reports
/// through `hooks`. The calibration batch is recomputed (it is deterministic and small) rather
/// than stored.
pub fn run_shard(
    backend: &dyn Backend,
    sc: &ValidScenario,
    shard: Shard,
    resume: Option<(String, RunState)>,
    step: u64,
    mut hooks: Hooks,
) -> Result<RunState, Error> {
    backend.check(sc)?;
    if shard.count == 0 || shard.index >= shard.count {
        return Err(Error::Shard(format!("{}/{}: expected I/N with 1 ≤ I ≤ N", shard.index + 1, shard.count)));
    }
    shard.check_count(sc.groups as u64, sc.reference_rollouts as u64).map_err(Error::Shard)?;
    let mut progress = |n: u64| {
        if let Some(p) = hooks.progress.as_mut() {
            p(n)
        }
    };
    let mut calibration_counts = Counts::default();
    let scorer = Scorer::new(backend, sc, &mut calibration_counts)?;
    progress(calibration_counts.rollouts);
    let p = sc.per_group as u64;
    let (groups_per_step, reference_per_step) = ((step / p).max(1), step.max(1));
    let mut st = match resume {
        Some((file, st)) => {
            st.check(&file)?;
            let field = |field: &str, value: String, message: &str| StateError::Field {
                file: file.clone(),
                field: field.into(),
                value,
                message: message.into(),
            };
            let config = sc.to_toml();
            if st.config != config {
                let (theirs, ours) = st.config.lines().zip(config.lines()).find(|(a, b)| a != b).unwrap_or(("…", "…"));
                let message = format!(
                    "this run has {ours}: the config differs (the same preset, config file and keys resume it)"
                );
                return Err(field("config", theirs.into(), &message).into());
            }
            if st.shard != shard {
                let this = format!("this run is shard {}/{}", shard.index + 1, shard.count);
                return Err(field("shard", format!("{}/{}", st.shard.index + 1, st.shard.count), &this).into());
            }
            if st.backend != backend.name() {
                let this = format!("this run uses backend {}", backend.name());
                return Err(field("backend", st.backend.clone(), &this).into());
            }
            if st.normalizer_values != scorer.normalizer_values() {
                return Err(field(
                    "normalizer_values",
                    format!("{:?}", st.normalizer_values),
                    "differs from this run's calibration batch",
                )
                .into());
            }
            if st.calibration_counts != calibration_counts {
                return Err(field(
                    "calibration_counts",
                    format!("{:?}", st.calibration_counts),
                    "differs from this run's calibration batch",
                )
                .into());
            }
            st
        }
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
                outcomes: Outcomes::default(),
                next_reference: reference.start,
                reference,
                reference_events: 0,
                counts: Counts::default(),
            }
        }
    };
    let io = |e: std::io::Error| Error::Output(format!("writing the checkpoint: {e}"));
    // A checkpoint rewrites every row the state lists: one is written once `step` rollouts, and
    // an eighth of the rollouts its rows stand for, have run since the last. In the groups the
    // checkpoints then come at least 9/8 apart in work done, so all of them together write
    // O(G) rows (one a group would be O(G²)); a kill loses at most that much work.
    let mut since = 0u64;
    let mut due = |st: &RunState, ran: u64| {
        since += ran;
        let ready = since >= step && CHECKPOINT_SHARE * since >= st.rows.len() as u64 * p;
        if ready {
            since = 0;
        }
        ready
    };
    let listed = sc.groups <= GROUP_LIST_LIMIT;
    // The bounds of a group depend on its outcome alone: computed once per distinct outcome.
    let mut bounds: HashMap<(u64, usize), GroupBounds> = HashMap::new();

    while st.next_group < st.groups.end {
        let last = st.groups.end.min(st.next_group + groups_per_step);
        let mut failed = None;
        for_each_group(backend, sc, st.next_group..last, |g, batch| {
            if failed.is_some() {
                return;
            }
            let scored = match scorer.score(batch) {
                Ok(s) => s,
                Err(e) => {
                    failed = Some(e.into());
                    return;
                }
            };
            let score = score_group(sc, batch, &scored);
            let b = *bounds
                .entry((score.events, score.support))
                .or_insert_with(|| GroupBounds::new(score.events, score.support, p, sc.delta));
            let row = GroupRow::new(g, &score, &b);
            if let Some(hook) = hooks.group.as_mut() {
                if let Err(e) = hook(&row, batch, &scored.z) {
                    failed = Some(e);
                    return;
                }
            }
            st.counts.merge(&score.counts);
            st.counts.refined_f64 += scored.refined;
            st.outcomes.add(&score);
            if listed {
                st.rows.push(row);
            }
        })?;
        if let Some(e) = failed {
            return Err(e);
        }
        progress((last - st.next_group) * p);
        let ran = (last - st.next_group) * p;
        st.next_group = last;
        if let Some(c) = hooks.checkpoint.as_mut().filter(|_| due(&st, ran)) {
            c(&st).map_err(io)?;
        }
    }

    let mut on_reference = hooks.reference.take();
    let mut score = |batch: &mut [RolloutSummary], st: &mut RunState, first: u64| -> Result<(), BackendError> {
        let scored = scorer.score(batch)?;
        st.counts.merge(&scored.counts);
        st.counts.refined_f64 += scored.refined;
        st.reference_events += scored.events;
        if let Some(hook) = on_reference.as_mut() {
            hook(first, &scored.x);
        }
        Ok(())
    };
    if sc.normalizer == Normalizer::Group {
        // The group normaliser of the reference batch is its own maximum: hold it all.
        let mut all = Vec::new();
        let (start, n) = (st.next_reference, st.reference.end - st.next_reference);
        for_each_rollout(backend, sc, REFERENCE_BASE + start, n, |s| all.push(s))?;
        score(&mut all, &mut st, start)?;
        progress(n);
        st.next_reference = st.reference.end;
    }
    while st.next_reference < st.reference.end {
        let n = (st.reference.end - st.next_reference).min(reference_per_step);
        let mut batch = Vec::with_capacity(n as usize);
        for_each_rollout(backend, sc, REFERENCE_BASE + st.next_reference, n, |s| batch.push(s))?;
        let first = st.next_reference;
        score(&mut batch, &mut st, first)?;
        progress(n);
        st.next_reference += n;
        if let Some(c) = hooks.checkpoint.as_mut().filter(|_| due(&st, n)) {
            c(&st).map_err(io)?;
        }
    }
    Ok(st)
}

/// Rollouts a run of shard `shard` of `sc` simulates (calibration, its groups, its part of the
/// reference batch), less what `resume` already did: the total its progress reports.
pub fn rollouts_left(sc: &Scenario, shard: Shard, resume: Option<&RunState>) -> u64 {
    let calibration = if sc.normalizer == Normalizer::Calibrated { sc.calibration_rollouts as u64 } else { 0 };
    let (groups, reference) = (shard.part(sc.groups as u64), shard.part(sc.reference_rollouts as u64));
    let (g0, r0) = resume.map_or((groups.start, reference.start), |st| (st.next_group, st.next_reference));
    calibration + (groups.end - g0.min(groups.end)) * sc.per_group as u64 + (reference.end - r0.min(reference.end))
}

/// A sequential run (`psicert certify`, a sequential sweep's point): the record and the counts,
/// each scope apart — the rollouts the decision rests on, and the calibration batch before them.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SequentialRun {
    /// Every look and the decision.
    pub sequential: crate::sequential::Sequential,
    /// Counts of the sequential rollouts (0 … the last look), the decision's own.
    pub counts: Counts,
    /// Counts of the calibration batch (empty when none was run: only the margin event reads
    /// the normaliser).
    pub calibration_counts: Counts,
    /// H_ij of the calibrated or fixed normaliser (empty otherwise).
    pub normalizer_values: Vec<f64>,
}

/// Certifies P(event) < `target` with confidence 1 − `delta` sequentially (`psicert certify`):
/// rollouts are drawn until the anytime-valid bounds of `crate::sequential` decide or
/// `max_rollouts` is spent (the calibration batch first, for the margin event only).
pub fn certify(
    backend: &dyn Backend,
    sc: &ValidScenario,
    target: f64,
    delta: f64,
    max_rollouts: u64,
) -> Result<SequentialRun, Error> {
    certify_with(backend, sc, target, delta, max_rollouts, &mut |_| {})
}

/// `certify`, calling `progress(n)` as each n further rollouts are done (a sequential sweep's
/// points run it too).
pub fn certify_with(
    backend: &dyn Backend,
    sc: &ValidScenario,
    target: f64,
    delta: f64,
    max_rollouts: u64,
    progress: &mut dyn FnMut(u64),
) -> Result<SequentialRun, Error> {
    backend.check(sc)?;
    let mut calibration_counts = Counts::default();
    let scorer = Scorer::for_events(backend, sc, &mut calibration_counts)?;
    progress(calibration_counts.rollouts);
    let mut counts = Counts::default();
    let seq = crate::sequential::decide(target, delta, max_rollouts, |from, to| {
        let mut batch = Vec::new();
        let (mut events, mut failed) = (0, None);
        for_each_rollout(backend, sc, from, to - from, |s| {
            batch.push(s);
            if batch.len() >= 1 << 16 && failed.is_none() {
                match count_events(&scorer, &mut batch, &mut counts) {
                    Ok(e) => events += e,
                    Err(e) => failed = Some(e),
                }
            }
        })?;
        if let Some(e) = failed {
            return Err(e.into());
        }
        events += count_events(&scorer, &mut batch, &mut counts)?;
        progress(to - from);
        Ok::<u64, Error>(events)
    })?;
    Ok(SequentialRun { sequential: seq, counts, calibration_counts, normalizer_values: scorer.normalizer_values() })
}

/// Events of a batch, counted into `counts`; empties the batch.
fn count_events(scorer: &Scorer, batch: &mut Vec<RolloutSummary>, counts: &mut Counts) -> Result<u64, BackendError> {
    let scored = scorer.score(batch)?;
    counts.merge(&scored.counts);
    counts.refined_f64 += scored.refined;
    batch.clear();
    Ok(scored.events)
}

//! Sweeps: a certificate at every point of a grid of settings (docs/design.md §11).
//!
//! Every point runs the same rollout indices from the same seed — common random numbers:
//! rollout p draws the same start and noise at every point — so the reference batches of two
//! points are paired rollout by rollout, and the difference of their rates gets an interval
//! from the discordant pairs alone. The sweep's state (each point's run state, the base point's
//! reference events, the paired counts) is mergeable over shards and resumable from a
//! checkpoint, like a run's, and holds no rollout: memory is the batch, one bit per reference
//! rollout of the base point, and one run state per point.

use crate::backend::Backend;
use crate::certificate::Certificate;
pub use crate::error::GridError;
use crate::error::{Error, StateError};
use crate::run::{self, Hooks, RunState, Shard};
use crate::scenario::{ScenarioError, ValidScenario};
use crate::stats;
use serde::{Deserialize, Serialize};
use std::cell::{Cell, RefCell};

/// Confidence of the interval on each paired difference.
pub(crate) const PAIRED_CONFIDENCE: f64 = 0.95;

/// The most points a grid may have.
pub(crate) const MAX_POINTS: usize = 10_000;

/// One axis of the grid: a config key and its values, in order, as given (`--grid`, `[sweep]`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Axis {
    /// The config key.
    pub key: String,
    /// Its values, each as `--set` takes it.
    pub values: Vec<String>,
}

/// Keys that no sweep varies, and why: pairing needs one seed and the same rollouts everywhere.
const FIXED: [(&str, &str); 4] = [
    ("seed", "the points share one seed, and the common random numbers that pair them come from it"),
    ("groups", "every point must run the same rollouts, so that the points are paired rollout by rollout"),
    ("per_group", "every point must run the same rollouts, so that the points are paired rollout by rollout"),
    ("reference_rollouts", "every point must run the same reference rollouts, the ones the paired differences compare"),
];

/// Builds the scenario of a point from its (key, value) pairs.
pub(crate) type PointFn<'a> = dyn Fn(&[(String, String)]) -> Result<ValidScenario, ScenarioError> + 'a;

/// Receives the sweep's state at each checkpoint.
pub(crate) type SweepCheckpoint<'a> = dyn FnMut(&SweepState) -> std::io::Result<()> + 'a;

/// Parses `KEY=V1,V2,…`.
pub fn parse_axis(spec: &str) -> Result<Axis, GridError> {
    let (key, values) = spec.split_once('=').ok_or_else(|| GridError::Spec(spec.into()))?;
    let values: Vec<String> = values.split(',').map(|v| v.trim().to_string()).collect();
    if key.trim().is_empty() || values.iter().any(|v| v.is_empty()) {
        return Err(GridError::Spec(spec.into()));
    }
    Ok(Axis { key: key.trim().into(), values })
}

/// Checks a grid before any work: keys known and not fixed, none twice (nor in `fixed_keys`,
/// the keys `--set` gives), and every value one its key takes on `base` (which `point` builds
/// the scenario of a point from). Returns the number of points.
pub fn check_grid(axes: &[Axis], fixed_keys: &[String], point: &PointFn) -> Result<usize, GridError> {
    if axes.is_empty() {
        return Err(GridError::NoAxes);
    }
    // The size first, in checked arithmetic (16 axes of 256 values are 2¹²⁸ points).
    let n = match point_count(axes) {
        Some(n) if n <= MAX_POINTS as u128 => n as usize,
        n => {
            let points = n.map_or_else(|| "more than 2^128".into(), |n| n.to_string());
            return Err(GridError::TooLarge { points, most: MAX_POINTS });
        }
    };
    for (k, axis) in axes.iter().enumerate() {
        if axes[..k].iter().any(|a| a.key == axis.key) {
            return Err(GridError::TwoAxes(axis.key.clone()));
        }
        if fixed_keys.contains(&axis.key) {
            return Err(GridError::AxisAndFixed(axis.key.clone()));
        }
        if let Some((_, why)) = FIXED.iter().find(|(key, _)| *key == axis.key) {
            return Err(GridError::Fixed { key: axis.key.clone(), why });
        }
        // Each value alone on the base: the first error names the key and the value.
        for v in &axis.values {
            point(&[(axis.key.clone(), v.clone())])
                .map_err(|reason| GridError::Value { key: axis.key.clone(), reason })?;
        }
    }
    Ok(n)
}

/// The number of points of a grid, None beyond u128 (the product of the axes' lengths).
pub(crate) fn point_count(axes: &[Axis]) -> Option<u128> {
    axes.iter().try_fold(1u128, |n, a| n.checked_mul(a.values.len() as u128))
}

/// The points of the grid, the first axis slowest: each the (key, value) of every axis.
pub fn points(axes: &[Axis]) -> Vec<Vec<(String, String)>> {
    let mut out: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for axis in axes {
        out = out
            .into_iter()
            .flat_map(|p| {
                axis.values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push((axis.key.clone(), v.clone()));
                    q
                })
            })
            .collect();
    }
    out
}

/// A point's reference batch against the base point's, rollout by rollout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Paired {
    /// Reference rollouts compared.
    pub rollouts: u64,
    /// Rollouts with the event at this point and not at the base.
    pub point_only: u64,
    /// Rollouts with the event at the base and not at this point.
    pub base_only: u64,
}

impl Paired {
    /// The paired difference of the rates, p_point − p_base.
    pub(crate) fn difference(&self) -> f64 {
        if self.rollouts == 0 {
            return 0.0;
        }
        (self.point_only as f64 - self.base_only as f64) / self.rollouts as f64
    }

    /// A conservative two-sided interval on p_point − p_base at `confidence`
    /// (`stats::paired_difference_interval`).
    pub(crate) fn interval(&self, confidence: f64) -> (f64, f64) {
        stats::paired_difference_interval(self.point_only, self.base_only, self.rollouts, confidence)
    }

    fn merge(&mut self, other: &Paired) {
        self.rollouts += other.rollouts;
        self.point_only += other.point_only;
        self.base_only += other.base_only;
    }
}

/// The reducer state of one shard of a sweep: what a shard's output and a checkpoint hold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepState {
    /// The psicert that made it.
    pub psicert_version: String,
    /// The backend's name.
    pub backend: String,
    /// What ran the backend.
    pub adapter: String,
    /// The grid.
    pub axes: Vec<Axis>,
    /// Which part of every point's run.
    pub shard: Shard,
    /// Every point's whole config as TOML, in grid order.
    pub configs: Vec<String>,
    /// The run states of the points begun, in grid order; only the last may be unfinished.
    pub points: Vec<RunState>,
    /// The base point's (the first) reference events over this shard's part of the batch, one
    /// bit a rollout, 64 to a word.
    pub base_events: Vec<u64>,
    /// Each point begun against the base, over this shard's part.
    pub paired: Vec<Paired>,
}

/// The format a sweep's state file declares.
pub const FORMAT: &str = "psicert-sweep-state-1";

impl SweepState {
    /// Whether every point of this shard is done.
    pub fn complete(&self) -> bool {
        self.points.len() == self.configs.len() && self.points.iter().all(RunState::complete)
    }

    /// The state file's text: the state and its digest.
    pub fn to_json(&self) -> String {
        run::state::seal(FORMAT, &serde_json::to_string(self).expect("a state serialises"))
    }

    /// Reads a sweep state file (a shard's output or a checkpoint): its digest, then each point's
    /// run state (checked as `run::read` checks one) and the counts against the grid.
    pub fn read(path: &std::path::Path) -> Result<Self, StateError> {
        let file = path.display().to_string();
        let body = run::state::unseal(path, FORMAT)?;
        let st: SweepState = serde_json::from_str(&body).map_err(|e| StateError::File {
            file: file.clone(),
            message: format!("not a psicert sweep state ({e})"),
        })?;
        st.check(&file)?;
        Ok(st)
    }

    /// Every point begun is a valid run state of its config and shard; the counts fit.
    fn check(&self, file: &str) -> Result<(), StateError> {
        let bad = |field: &str, message: String| StateError::Field {
            file: file.into(),
            field: field.into(),
            value: "…".into(),
            message,
        };
        run::state::check_version(file, &self.psicert_version)?;
        if self.axes.is_empty() || self.axes.iter().any(|a| a.values.is_empty()) {
            return Err(bad("axes", "a grid has at least one axis, each with at least one value".into()));
        }
        let n = point_count(&self.axes).filter(|&n| n <= MAX_POINTS as u128);
        if n != Some(self.configs.len() as u128) {
            return Err(bad("configs", format!("{} configs for a grid of {n:?} points", self.configs.len())));
        }
        if self.points.len() > self.configs.len() || self.paired.len() != self.points.len() {
            return Err(bad("points", "more points, or paired counts, than the grid holds".into()));
        }
        // Every config is the grid's point: its axis values are its own (applying them changes
        // nothing), and the fixed keys are the base's.
        let mut base: Option<ValidScenario> = None;
        for (k, (values, text)) in points(&self.axes).iter().zip(&self.configs).enumerate() {
            let field = format!("configs[{k}]");
            let sc = run::state::parse_config(file, &field, text)?;
            for (key, value) in values {
                let mut again = sc.scenario().clone();
                let same = again.apply_assignment(&format!("{key}={value}")).is_ok() && again == *sc.scenario();
                if !same {
                    return Err(bad(&field, format!("point {} is not {key} = {value}, its place in the grid", k + 1)));
                }
            }
            // The keys no sweep varies (`FIXED`), as the recorded configs write them.
            let fixed = |text: &str| -> Vec<String> {
                let is_fixed = |l: &&str| FIXED.iter().any(|(k, _)| l.split(" = ").next() == Some(k));
                text.lines().filter(is_fixed).map(String::from).collect()
            };
            if fixed(text) != fixed(&self.configs[0]) {
                return Err(bad(&field, "the keys no sweep varies (seed, groups, …) are every point's".into()));
            }
            base.get_or_insert(sc);
        }
        let base = base.expect("a grid has a point");
        let sh = self.shard;
        if sh.count == 0 || sh.index >= sh.count {
            return Err(bad("shard", format!("{}/{}: must be I/N with 1 ≤ I ≤ N", sh.index + 1, sh.count)));
        }
        sh.check_count(base.groups as u64, base.reference_rollouts as u64).map_err(|m| bad("shard", m))?;
        // The base's events, one bit a reference rollout of the shard: as many words as the part
        // needs (none before the base begins), set only for rollouts done, as many as its events.
        let part = sh.part(base.reference_rollouts as u64);
        let len = part.end - part.start;
        let words = len.div_ceil(64) as usize;
        // The events among the first `upto` rollouts: whole words by popcount, then a mask.
        let ones = |upto: u64| {
            let (full, rest) = ((upto / 64) as usize, upto % 64);
            let w = &self.base_events;
            let head: u64 = w.iter().take(full).map(|x| u64::from(x.count_ones())).sum();
            let tail = w.get(full).map_or(0, |x| u64::from((x & ((1u64 << rest) - 1)).count_ones()));
            head + tail
        };
        match self.points.first() {
            None if !self.base_events.is_empty() => {
                return Err(bad("base_events", "set before the base point has begun".into()));
            }
            None => {}
            Some(_) if self.base_events.len() != words => {
                return Err(bad("base_events", "not one bit per reference rollout of the shard".into()));
            }
            Some(b) => {
                let done = b.next_reference.saturating_sub(b.reference.start).min(len);
                if ones(done) != b.reference_events || ones(len) != b.reference_events {
                    return Err(bad(
                        "base_events",
                        format!(
                            "{} bits set, the base point's reference events over its {done} rollouts done are {}",
                            ones(len),
                            b.reference_events
                        ),
                    ));
                }
            }
        }
        for (k, p) in self.points.iter().enumerate() {
            p.check(&format!("{file} (point {})", k + 1))?;
            if p.config != self.configs[k] || p.shard != self.shard || p.backend != self.backend {
                return Err(bad(
                    "points",
                    format!("point {} is not the grid's point on this shard and backend", k + 1),
                ));
            }
            if k + 1 < self.points.len() && !p.complete() {
                return Err(bad("points", format!("point {} is unfinished but a later one is begun", k + 1)));
            }
            let done = p.next_reference - p.reference.start;
            let pr = self.paired[k];
            if pr.rollouts != done {
                return Err(bad("paired", format!("point {}: {} rollouts paired, {done} done", k + 1, pr.rollouts)));
            }
            // Over the same rollouts, E_point − E_base = point_only − base_only, and each
            // discordant count is within what its rate and the other's allow.
            let (e, b) = (p.reference_events, if k == 0 { p.reference_events } else { ones(done) });
            let consistent = pr.point_only <= e.min(done - b)
                && pr.base_only <= b.min(done - e)
                && i128::from(e) - i128::from(b) == i128::from(pr.point_only) - i128::from(pr.base_only)
                && (k > 0 || (pr.point_only == 0 && pr.base_only == 0));
            if !consistent {
                return Err(bad(
                    "paired",
                    format!(
                        "point {}: {} only at the point and {} only at the base, over {done} rollouts with {e} and {b} \
                         events: the counts do not fit",
                        k + 1,
                        pr.point_only,
                        pr.base_only
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// What a sweep reports as it goes.
#[derive(Default)]
pub struct SweepHooks<'a> {
    /// The state after every `step` rollouts or so: a checkpoint to write.
    pub checkpoint: Option<&'a mut SweepCheckpoint<'a>>,
    /// n, as each n further rollouts are done.
    pub progress: Option<&'a mut dyn FnMut(u64)>,
}

/// Rollouts that shard `shard` of a sweep over `scenarios` still runs after `resume`.
pub fn rollouts_left(scenarios: &[ValidScenario], shard: Shard, resume: Option<&SweepState>) -> u64 {
    scenarios
        .iter()
        .enumerate()
        .map(|(k, sc)| match resume.and_then(|st| st.points.get(k)) {
            Some(p) if p.complete() => 0,
            Some(p) => run::rollouts_left(sc, shard, Some(p)),
            None => run::rollouts_left(sc, shard, None),
        })
        .sum()
}

/// Runs shard `shard` of the sweep whose points are `scenarios` (grid order; the first is the
/// base) on `backend`, from `resume` if given (a state of this sweep), one point after another.
pub fn run_sweep(
    backend: &dyn Backend,
    axes: &[Axis],
    scenarios: &[ValidScenario],
    shard: Shard,
    resume: Option<(String, SweepState)>,
    step: u64,
    hooks: SweepHooks,
) -> Result<SweepState, Error> {
    let configs: Vec<String> = scenarios.iter().map(|sc| sc.to_toml()).collect();
    let mut st = match resume {
        Some((file, st)) => {
            let field = |field: &str, message: String| StateError::Field {
                file: file.clone(),
                field: field.into(),
                value: "…".into(),
                message,
            };
            if st.axes != axes || st.configs != configs {
                return Err(field(
                    "configs",
                    "the grid or a fixed key differs: the same axes, preset, config file and keys resume it".into(),
                )
                .into());
            }
            if st.shard != shard {
                return Err(field("shard", format!("this sweep is shard {}/{}", shard.index + 1, shard.count)).into());
            }
            if st.backend != backend.name() {
                return Err(field("backend", format!("this sweep uses backend {}", backend.name())).into());
            }
            st
        }
        None => SweepState {
            psicert_version: env!("CARGO_PKG_VERSION").into(),
            backend: backend.name().into(),
            adapter: backend.adapter(),
            axes: axes.to_vec(),
            shard,
            configs,
            points: Vec::new(),
            base_events: Vec::new(),
            paired: Vec::new(),
        },
    };
    let SweepHooks { mut checkpoint, mut progress } = hooks;
    for (k, sc) in scenarios.iter().enumerate() {
        if st.points.get(k).is_some_and(RunState::complete) {
            continue;
        }
        let reference = shard.part(sc.reference_rollouts as u64);
        if k == 0 && st.base_events.is_empty() {
            st.base_events = vec![0; (reference.end - reference.start).div_ceil(64) as usize];
        }
        let base = RefCell::new(std::mem::take(&mut st.base_events));
        let paired = Cell::new(st.paired.get(k).copied().unwrap_or_default());
        let resume = st.points.get(k).map(|p| ("the checkpoint".to_string(), p.clone()));
        let mut on_reference = |first: u64, events: &[bool]| {
            let mut pr = paired.get();
            let mut bits = base.borrow_mut();
            for (i, &e) in events.iter().enumerate() {
                let at = (first - reference.start) as usize + i;
                let (word, bit) = (at / 64, 1u64 << (at % 64));
                if k == 0 {
                    bits[word] |= if e { bit } else { 0 };
                } else {
                    let b = bits[word] & bit != 0;
                    pr.point_only += u64::from(e && !b);
                    pr.base_only += u64::from(b && !e);
                }
            }
            pr.rollouts += events.len() as u64;
            paired.set(pr);
        };
        let prefix = &st;
        let mut on_checkpoint = |rs: &RunState| -> std::io::Result<()> {
            if let Some(c) = checkpoint.as_mut() {
                let mut snap = SweepState { base_events: base.borrow().clone(), ..prefix.clone() };
                snap.points.truncate(k);
                snap.points.push(rs.clone());
                snap.paired.truncate(k);
                snap.paired.push(paired.get());
                c(&snap)?;
            }
            Ok(())
        };
        let mut on_progress = |n: u64| {
            if let Some(p) = progress.as_mut() {
                p(n)
            }
        };
        let run_hooks = Hooks {
            checkpoint: Some(&mut on_checkpoint),
            group: None,
            progress: Some(&mut on_progress),
            reference: Some(&mut on_reference),
        };
        let rs = run::run_shard(backend, sc, shard, resume, step, run_hooks)?;
        st.base_events = base.into_inner();
        st.points.truncate(k);
        st.points.push(rs);
        st.paired.truncate(k);
        st.paired.push(paired.get());
    }
    Ok(st)
}

/// One point of a finished sweep.
#[derive(Clone, Debug, Serialize)]
pub struct SweepPoint {
    /// The (key, value) of every axis.
    pub values: Vec<(String, String)>,
    /// Its certificate (every bound, CP, p_ref with its interval, the counts).
    pub certificate: Certificate,
    /// The Clopper–Pearson upper bound at the config's δ on all G·P group rollouts pooled: one
    /// PAC bound for the point, the one figures and `--target` use.
    pub cp_pooled: f64,
    /// Its reference batch against the base point's.
    pub paired: Paired,
    /// p_point − p_base and its interval at `PAIRED_CONFIDENCE`.
    pub difference: f64,
    /// See `difference`.
    pub difference_interval: (f64, f64),
}

/// Merges a complete set of sweep shard states (any order), each named for errors, into the
/// points of the sweep; an unsharded sweep (shard 1/1) and its merged shards give the same.
pub fn merge(parts: &[(String, SweepState)]) -> Result<Vec<SweepPoint>, Error> {
    let (first_name, first) = parts.first().ok_or(StateError::Empty)?;
    for (name, part) in parts {
        if part.axes != first.axes || part.configs != first.configs {
            return Err(StateError::Config { file: name.clone(), first: first_name.clone() }.into());
        }
        if !part.complete() {
            return Err(StateError::File {
                file: name.clone(),
                message: format!(
                    "shard {}/{} of the sweep is unfinished ({} of {} points begun); resume it from its checkpoint first",
                    part.shard.index + 1,
                    part.shard.count,
                    part.points.len(),
                    part.configs.len()
                ),
            }
            .into());
        }
    }
    let grid = points(&first.axes);
    let mut out = Vec::with_capacity(grid.len());
    for (k, values) in grid.into_iter().enumerate() {
        let runs: Vec<(String, RunState)> = parts.iter().map(|(n, p)| (n.clone(), p.points[k].clone())).collect();
        let certificate = run::merge(&runs)?.certificate();
        let mut paired = Paired::default();
        parts.iter().for_each(|(_, p)| paired.merge(&p.paired[k]));
        let sc = &certificate.config;
        let events: u64 = certificate.outcomes.iter().map(|o| o.events * o.groups).sum();
        let cp_pooled = stats::clopper_pearson_upper(events, (sc.groups * sc.per_group) as u64, sc.delta);
        out.push(SweepPoint {
            values,
            cp_pooled,
            difference: paired.difference(),
            difference_interval: paired.interval(PAIRED_CONFIDENCE),
            paired,
            certificate,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests;

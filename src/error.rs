//! The crate's error: what a library call can fail with, each variant naming what was wrong.

use crate::backend::BackendError;
pub use crate::scenario::ParseError;
use crate::scenario::ScenarioError;

/// Why a run, a merge or a check could not be done.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The scenario is not a valid one (the library checks it as the command line does).
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The backend cannot run it, or failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// A state file (checkpoint or shard part) is unreadable, altered or inconsistent.
    #[error(transparent)]
    State(#[from] StateError),
    /// Writing what a run streams out as it goes (a checkpoint, per-group or per-rollout rows).
    #[error("{0}")]
    Output(String),
    /// A value given as text (a shard `I/N`, a replay plan) that does not parse.
    #[error(transparent)]
    Parse(#[from] ParseError),
    /// A shard that does not split this run (`I/N` out of range, more shards than groups).
    #[error("shard {0}")]
    Shard(String),
    /// A sweep's grid that cannot be run.
    #[error(transparent)]
    Grid(#[from] GridError),
}

/// Why a state file cannot be read, resumed or merged; each names the file (or part) and, for
/// an inconsistent one, the field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StateError {
    /// `merge` was given no parts.
    #[error("no parts to merge")]
    Empty,
    /// The file cannot be read, is not a state file, or fails its digest.
    #[error("{file}: {message}")]
    File {
        /// The state file (or part) at fault.
        /// The state file (or part) at fault.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// A field is inconsistent with the rest of the state or with its config.
    #[error("{file}: {field} = {value}: {message}")]
    Field {
        /// The state file (or part) at fault.
        /// The state file (or part) at fault.
        file: String,
        /// The field at fault.
        field: String,
        /// Its value.
        value: String,
        /// What is wrong.
        message: String,
    },
    /// Made by another psicert version (its numbers may differ).
    #[error("{file}: made by psicert {found}, this is psicert {this}")]
    Version {
        /// The state file (or part) at fault.
        /// The state file (or part) at fault.
        file: String,
        /// What the file holds.
        found: String,
        /// This psicert's version.
        this: String,
    },
    /// Its config differs from the first part's.
    #[error("{file}: its config differs from {first}'s; shards of one run share every key")]
    Config {
        /// The state file (or part) at fault.
        /// The state file (or part) at fault.
        file: String,
        /// The first part.
        first: String,
    },
    /// Made by another backend than the first part.
    #[error("{file}: made by backend {found}, {first} by {expected}; f32 and f64 backends give slightly different numbers, so one run uses one backend")]
    Backend {
        /// The state file (or part) at fault.
        /// The state file (or part) at fault.
        file: String,
        /// What the file holds.
        found: String,
        /// The first part.
        first: String,
        /// What the first part holds.
        expected: String,
    },
    /// Its shard count differs from the first part's.
    #[error("{file}: shard {index}/{count} does not belong with shard count {expected}")]
    ShardCount {
        /// The state file (or part) at fault.
        /// The state file (or part) at fault.
        file: String,
        /// The shard, 1-based.
        /// The shard, 1-based.
        index: u64,
        /// Its shard count.
        /// Its shard count.
        count: u64,
        /// What the first part holds.
        expected: u64,
    },
    /// Shards not among the parts: `missing` lists them (1-based, ranges as a..b), of `count`.
    #[error("{missing} {} missing (of {count} shards)", if *several { "are" } else { "is" })]
    Missing {
        /// The missing shards, as `shard 3/8` or `shards 2/8, 5/8 … 7/8`.
        missing: String,
        /// The shard count.
        count: u64,
        /// More than one is missing.
        several: bool,
    },
    /// A shard given twice.
    #[error("{file}: shard {index}/{count} appears twice (also in {other})")]
    Duplicate {
        /// The state file (or part) at fault.
        /// The state file (or part) at fault.
        file: String,
        /// The shard, 1-based.
        /// The shard, 1-based.
        index: u64,
        /// Its shard count.
        /// Its shard count.
        count: u64,
        /// The other file holding the same shard.
        other: String,
    },
    /// A shard whose run has not finished.
    #[error("{file}: shard {index}/{count} is incomplete ({groups} of {total_groups} groups, {reference} of {total_reference} reference rollouts); resume it from its checkpoint first")]
    Incomplete {
        /// The state file (or part) at fault.
        file: String,
        /// The shard, 1-based.
        index: u64,
        /// Its shard count.
        count: u64,
        /// Groups done.
        groups: u64,
        /// Groups of the shard.
        total_groups: u64,
        /// Reference rollouts done.
        reference: u64,
        /// Reference rollouts of the shard.
        total_reference: u64,
    },
}

/// A grid that cannot be run, found before any work.
#[derive(Debug, thiserror::Error)]
pub enum GridError {
    /// An axis without `KEY=` or with an empty value.
    #[error("{0}: expected KEY=V1,V2,… with at least one value and no empty one")]
    Spec(String),
    /// A key on two axes.
    #[error("{0} is given twice (on two axes); each key is either fixed or one axis of the grid")]
    TwoAxes(String),
    /// A key on an axis and fixed too.
    #[error("{0} is given twice (as an axis and as a fixed key); each key is either fixed or one axis of the grid")]
    AxisAndFixed(String),
    /// A key whose variation would break the pairing.
    #[error("{key} cannot be an axis of a sweep: {why}")]
    Fixed {
        /// The key.
        key: String,
        /// Why it stays fixed.
        why: &'static str,
    },
    /// No axis at all.
    #[error("a sweep needs at least one axis")]
    NoAxes,
    /// More points than a sweep runs.
    #[error("the grid has {points} points: at most {most}")]
    TooLarge {
        /// The grid's points, in words.
        points: String,
        /// The most a sweep runs.
        most: usize,
    },
    /// A value the key does not take (the scenario's own message names the key and the range;
    /// it is the message's text, not a `source`, so that a chain of causes says it once). The
    /// command line says where the axis came from (`--grid`, or a `[sweep]` table).
    #[error("axis {key}: {reason}")]
    Value {
        /// The key.
        key: String,
        /// What the scenario said.
        reason: ScenarioError,
    },
}

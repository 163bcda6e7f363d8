//! The crate's error: what a library call can fail with, each variant naming what was wrong.

use crate::backend::BackendError;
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
}

/// Why a state file cannot be read, resumed or merged; each names the file (or part) and, for
/// an inconsistent one, the field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StateError {
    #[error("no parts to merge")]
    Empty,
    #[error("{file}: {message}")]
    File { file: String, message: String },
    #[error("{file}: {field} = {value}: {message}")]
    Field { file: String, field: String, value: String, message: String },
    #[error("{file}: made by psicert {found}, this is psicert {this}")]
    Version { file: String, found: String, this: String },
    #[error("{file}: its config differs from {first}'s; shards of one run share every key")]
    Config { file: String, first: String },
    #[error("{file}: made by backend {found}, {first} by {expected}; f32 and f64 backends give slightly different numbers, so one run uses one backend")]
    Backend { file: String, found: String, first: String, expected: String },
    #[error("{file}: shard {index}/{count} does not belong with shard count {expected}")]
    ShardCount { file: String, index: u64, count: u64, expected: u64 },
    #[error("shard {0}/{1} is missing")]
    Missing(u64, u64),
    #[error("{file}: shard {index}/{count} appears twice (also in {other})")]
    Duplicate { file: String, index: u64, count: u64, other: String },
    #[error("{file}: shard {index}/{count} is incomplete ({groups} of {total_groups} groups, {reference} of {total_reference} reference rollouts); resume it with --resume")]
    Incomplete {
        file: String,
        index: u64,
        count: u64,
        groups: u64,
        total_groups: u64,
        reference: u64,
        total_reference: u64,
    },
}

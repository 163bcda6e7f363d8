//! The crate's error: what a library call can fail with, each variant naming what was wrong.

use crate::backend::BackendError;
use crate::scenario::ScenarioError;
use crate::state::StateError;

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

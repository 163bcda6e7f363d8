//! psicert: Monte Carlo PAC safety certificates for multi-agent systems under a ψ-weighted CBF
//! safety filter (Margapuri, Kazanjian, Kosaraju); docs/design.md holds the mathematics.
//!
//! The pipeline, one room each, imports pointing down: a [`Scenario`] fixes every parameter; a
//! [`Backend`] turns ranges of global rollout indices into [`RolloutSummary`] records (each
//! rollout a pure function of its index, drawn from one Philox stream; `backend`, `dynamics`,
//! `qp`, `rng`); `score` turns them into scores and events; `run` drives a run — groups, then
//! the reference batch, in shards and checkpoints — and `certificate` holds the bounds of the
//! finished run; `sequential`, `replay`, `experiment` and `sweep` build on them; `report`
//! writes files.
//!
//! ```
//! use psicert::{run_fixed, CpuBackend, Scenario};
//!
//! // The paper's setting, smaller: 10 groups of 50 rollouts, 2 000 reference rollouts.
//! let sc = Scenario { groups: 10, reference_rollouts: 2_000, calibration_rollouts: 500, ..Scenario::default() };
//! // Validated once (a bad key is an error naming it); the runs and backends take only this.
//! let sc = sc.valid()?;
//! let cert = run_fixed(&CpuBackend, &sc)?;
//! // Clopper–Pearson is exact, so every group's bound is at least its event rate.
//! assert!(cert.groups.iter().all(|g| g.cp >= g.p_hat));
//! assert!(cert.summary.p_ref > 0.0 && cert.summary.p_ref < 1.0);
//! # Ok::<(), psicert::Error>(())
//! ```
//!
//! With `default-features = false` the crate leaves out the command line (`cli`), its figures
//! and its file handling, and with them clap, indicatif and plotters.

#![warn(missing_docs)]

pub mod backend;
pub mod bench;
pub mod certificate;
pub(crate) mod dynamics;
pub mod error;
pub mod experiment;
pub(crate) mod qp;
pub mod replay;
pub mod report;
pub(crate) mod rng;
pub mod run;
pub mod scenario;
pub(crate) mod score;
pub mod sequential;
pub(crate) mod simd;
pub mod stats;
pub mod sweep;

pub use backend::{Backend, BackendError, CpuBackend, ReferenceBackend};
pub use certificate::Certificate;
pub use dynamics::RolloutSummary;
pub use error::Error;
pub use run::{certify, certify_with, run_fixed, run_fixed_with};
pub use scenario::{Scenario, ScenarioError, ValidScenario};

/// The QP solvers and the rollout loop, for the QP benchmark (`benches/swarm_qp.rs`): not part of
/// the stable face, built only with the `internals` feature.
#[cfg(feature = "internals")]
#[doc(hidden)]
pub mod internals {
    pub use crate::dynamics::simulate;
    pub use crate::qp::{DualQp, PairConstraint, Qp, QpSolver, Vec3};
}

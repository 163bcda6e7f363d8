//! psicert: Monte Carlo PAC safety certificates for multi-agent systems under a ψ-weighted CBF
//! safety filter (Margapuri, Kazanjian, Kosaraju), following `SPEC.md`.
//!
//! The pipeline: a [`Scenario`] fixes every parameter; a [`Backend`] turns ranges of global
//! rollout indices into [`RolloutSummary`] records (each rollout a pure function of its index,
//! drawn from one Philox stream); [`certify`] scores them and computes every bound of SPEC §5
//! into a [`Certificate`]; `report` writes it out.

#![warn(missing_docs)]

pub mod backend;
pub mod bench;
pub mod certificate;
#[cfg(feature = "cli")]
pub mod cli;
pub mod dynamics;
pub mod error;
pub mod experiment;
pub mod qp;
pub mod replay;
pub mod report;
pub mod rng;
pub mod run;
pub mod scenario;
pub mod score;
pub mod sequential;
pub mod simd;
pub mod stats;

pub use backend::{Backend, BackendError, CpuBackend, ReferenceBackend};
pub use certificate::Certificate;
pub use dynamics::{simulate, RolloutSummary};
pub use error::Error;
pub use run::{certify, certify_with};
pub use scenario::{Scenario, ScenarioError};

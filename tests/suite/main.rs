//! The test suite of the public API and the command line, one binary: a module per part of the
//! library it checks, and `cli` for the `psicert` binary end to end. Internals are tested beside
//! their code (`cargo test` runs both).

mod common;

mod cli;
mod determinism;
mod experiment;
mod files;
mod replay;
mod run;
mod scene;
mod sequential;
mod slurm;
mod stats;
mod swarm;
mod sweep;

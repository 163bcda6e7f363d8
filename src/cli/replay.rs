//! `psicert replay`: one rollout (any index) step by step, with the first step and pair of each
//! event.

use super::{BackendChoice, ScenarioArgs};
use crate::files::OutputSet;
use anyhow::{bail, Result};
use clap::Args;
use psicert::backend::{Backend, CpuBackend, ReferenceBackend};
use psicert::report;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args, Debug)]
pub(crate) struct ReplayArgs {
    #[command(flatten)]
    pub(crate) scenario: ScenarioArgs,
    /// The global rollout index p (groups start at 0; the reference batch at 2^63).
    #[arg(long, value_name = "P")]
    pub(crate) rollout: u64,
    /// f64 engine for the replay: cpu (default: the closed form, or the dual QP for N > 3) or
    /// reference (Clarabel).
    #[arg(long, value_enum)]
    pub(crate) backend: Option<BackendChoice>,
    /// Also write the trajectory CSV (the --trace format) to FILE.
    #[arg(long, value_name = "FILE")]
    pub(crate) csv: Option<PathBuf>,
}

pub(crate) fn replay(args: &ReplayArgs) -> Result<ExitCode> {
    let sc = args.scenario.resolve()?;
    let backend: Box<dyn Backend> = match args.backend {
        Some(BackendChoice::Reference) => Box::new(ReferenceBackend::default()),
        Some(BackendChoice::Cpu) | None => Box::new(CpuBackend),
        Some(other) => bail!("--backend {}: replay runs in f64, on cpu or reference", super::choice_name(other)),
    };
    backend.check(&sc)?;
    let mut files = OutputSet::new();
    args.scenario.inputs(&mut files)?;
    let csv_out = args.csv.as_deref().map(|p| files.add("--csv", p)).transpose()?;
    let r = psicert::replay::replay_rollout(backend.as_ref(), &sc, args.rollout)?;
    if let Some(id) = csv_out {
        files.write(id, r.trace_csv.as_bytes())?;
    }
    let name = |p: usize| r.barriers[p].name();
    let mut out = String::new();
    let _ = writeln!(out, "rollout {} ({}), seed {}, backend {}", r.index, r.place, sc.seed, backend.name());
    let mut head = format!("{:>5} {:>10} {:>5}", "step", "min dist", "pair");
    for p in 0..r.barriers.len() {
        head.push_str(&format!(" {:>12}", format!("h̃_{}", name(p))));
    }
    let _ = writeln!(out, "{head}");
    for s in &r.steps {
        let mut line = format!("{:>5} {:>10.5} {:>5}", s.step, s.min_distance, name(s.closest));
        for v in &s.h_tilde {
            line.push_str(&format!(" {v:>12.5}"));
        }
        let _ = writeln!(out, "{line}");
    }
    let show = |e: psicert::replay::FirstAt| {
        e.map_or("never".to_string(), |(k, p)| {
            let kind = if matches!(r.barriers[p], psicert::scenario::Barrier::Pair(..)) { "pair" } else { "barrier" };
            format!("first at step {k}, {kind} {}", name(p))
        })
    };
    let _ = writeln!(out, "violation (h̃ < 0):           {}", show(r.violation));
    if sc.has_scene() {
        let _ = writeln!(out, "collision (a barrier's h < 0): {}", show(r.collision));
    } else {
        let _ = writeln!(out, "collision (distance < {}):   {}", report::sig(sc.d_safe), show(r.collision));
    }
    let _ = writeln!(out, "margin event (h̃/H < θ = {}): {}", report::sig(sc.theta), show(r.margin));
    let summary = &r.summary;
    if summary.failed() {
        let _ = writeln!(
            out,
            "not computed to its end (a solver failure, a non-finite value or a failed init): an event for every event type, Z = 0"
        );
    }
    let _ = writeln!(
        out,
        "Z = {:.6}; min distance {:.6}; solver failures {}; non-finite {}; init failed {}",
        r.z, summary.min_distance, summary.solver_failures, summary.nonfinite, summary.init_failed
    );
    files.commit(out.as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

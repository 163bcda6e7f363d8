//! `psicert certify`: P[event] < TARGET decided sequentially, stopping as soon as the data decide.

use super::{EngineArgs, Progress, ScenarioArgs};
use crate::files::OutputSet;
use anyhow::{bail, Result};
use clap::Args;
use psicert::{report, run};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args, Debug)]
pub(crate) struct CertifyArgs {
    #[command(flatten)]
    pub(crate) scenario: ScenarioArgs,
    #[command(flatten)]
    pub(crate) engine: EngineArgs,
    /// The probability ε to certify P[event] below.
    #[arg(long, value_name = "EPS")]
    pub(crate) target: f64,
    /// Confidence parameter δ, spent across the checkpoints.
    #[arg(long, value_name = "D")]
    pub(crate) delta: f64,
    /// Budget of rollouts.
    #[arg(long, value_name = "M", default_value_t = 100_000_000)]
    pub(crate) max_rollouts: u64,
    /// Write the sequential certificate as JSON.
    #[arg(long, value_name = "FILE.json")]
    pub(crate) out: Option<PathBuf>,
}

pub(crate) fn certify(args: &CertifyArgs) -> Result<ExitCode> {
    super::check_target(args.target, args.delta)?;
    if args.max_rollouts == 0 {
        bail!("--max-rollouts 0: must be ≥ 1");
    }
    let sc = args.scenario.resolve()?;
    run::check_splittable(&sc)?;
    let mut files = OutputSet::new();
    args.scenario.inputs(&mut files)?;
    let out = args.out.as_deref().map(|p| files.add("--out", p)).transpose()?;
    let backend = args.engine.open(&sc)?;
    let quiet = args.engine.quiet;
    let reach = psicert::sequential::first_look(args.target, args.delta);
    if !quiet && reach.is_none_or(|n| n > args.max_rollouts) {
        note!(
            "psicert: zero events certify P < {} only after {} rollouts, beyond --max-rollouts {}: one look at the budget, which can refute but not certify",
            report::sig(args.target),
            reach.map_or(format!("more than 10^{}", psicert::sequential::PLAN_LIMIT.ilog10()), |n| n.to_string()),
            args.max_rollouts
        );
    }
    let mut bar = Progress::new(args.max_rollouts, "certify", quiet);
    let run =
        run::certify_with(backend.as_ref(), &sc, args.target, args.delta, args.max_rollouts, &mut |n| bar.inc(n))?;
    drop(bar);
    let prov = report::Provenance::new(backend.as_ref(), &sc);
    let json = serde_json::json!({
        "psicert_version": prov.version, "backend": prov.backend, "adapter": prov.adapter, "seed": sc.seed,
        "config": sc, "normalizer_values": run.normalizer_values, "event": sc.event,
        "sequential": run.sequential, "counts": run.counts, "calibration_counts": run.calibration_counts,
    });
    let seq = &run.sequential;
    if let Some(id) = out {
        files.write(id, (serde_json::to_string_pretty(&json)? + "\n").as_bytes())?;
    }
    let mut text = format!("{}\n", prov.line());
    let _ = writeln!(
        text,
        "target: P[{:?} event] < {} with confidence 1 - delta, delta = {}; budget {} rollouts",
        sc.event,
        report::sig(seq.target),
        report::sig(seq.delta),
        seq.max_rollouts
    );
    let _ = writeln!(text, "{:>12} {:>10} {:>12} {:>12} {:>12}", "rollouts", "events", "delta spent", "lower", "upper");
    for l in &seq.looks {
        let _ = writeln!(
            text,
            "{:>12} {:>10} {:>12.3e} {:>12} {:>12}",
            l.rollouts,
            l.events,
            l.delta,
            report::bound_text(l.lower, 4, true, false),
            report::bound_text(l.upper, 4, true, true)
        );
    }
    let _ = writeln!(text, "decision: {:?} after {} rollouts ({} events)", seq.decision, seq.rollouts_used, seq.events);
    text.push_str(&report::sequential_failures(&run.counts, &run.calibration_counts));
    files.commit(text.as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

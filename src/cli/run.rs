//! `psicert run`: G groups of P rollouts and the reference batch, whole or as a shard, resumed
//! from a checkpoint or not, into the certificate and its files.

use super::{EngineArgs, Progress, ScenarioArgs};
use crate::files::{FileError, OutputId, OutputSet};
use crate::split::{Checkpoints, SplitArgs};
use anyhow::{bail, Context, Result};
use clap::Args;
use psicert::backend::Backend;
use psicert::run::{self, Shard};
use psicert::scenario::ValidScenario;
use psicert::{report, RolloutSummary, Scenario};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args, Debug)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    pub(crate) scenario: ScenarioArgs,
    #[command(flatten)]
    pub(crate) engine: EngineArgs,
    /// Write the certificate (config, seed, backend, version, every bound) as JSON.
    #[arg(long, value_name = "FILE.json")]
    pub(crate) out: Option<PathBuf>,
    /// Write one CSV row per rollout of the groups (docs/design.md §8), streamed as they finish.
    #[arg(long, value_name = "FILE")]
    pub(crate) rollouts_csv: Option<PathBuf>,
    /// Write one CSV row per group (events and every bound), streamed as they finish: the
    /// per-group list of a run too large for the certificate to hold one.
    #[arg(long, value_name = "FILE")]
    pub(crate) groups_csv: Option<PathBuf>,
    /// Write the trajectories of the first K rollouts of group 0 as CSV (docs/design.md §8).
    #[arg(long, num_args = 2, value_names = ["K", "FILE"])]
    pub(crate) trace: Option<Vec<String>>,
    #[command(flatten)]
    pub(crate) split: SplitArgs,
    /// After an f32 (gpu) run, replay a seeded sample of its rollouts in f64 and report the
    /// disagreement: `off`, `N` (sample size), `strict` or `strict:N` (add the disagreement
    /// bound to the PAC bounds B, H, CP and to ε_S; the plug-in Theorem 2 line and p_ref are
    /// left as they are).
    #[arg(long, value_name = "N|strict|off", default_value = "256")]
    pub(crate) replay_check: psicert::replay::ReplayChoice,
}

/// `--trace K FILE` (two values, as docs/design.md §8 writes it): K checked against P.
fn parse_trace(trace: &[String], per_group: usize) -> Result<(usize, PathBuf)> {
    let k: usize = trace[0]
        .parse()
        .ok()
        .filter(|k| (1..=per_group).contains(k))
        .with_context(|| format!("--trace {}: K must be an integer in 1..=per_group = {per_group}", trace[0]))?;
    Ok((k, PathBuf::from(&trace[1])))
}

/// The outputs of `run`, registered (and checked) before any work.
struct RunOutputs {
    set: OutputSet,
    out: Option<OutputId>,
    rollouts_csv: Option<OutputId>,
    groups_csv: Option<OutputId>,
    trace: Option<(usize, OutputId)>,
    checkpoints: Checkpoints,
}

impl RunOutputs {
    fn register(args: &RunArgs, sc: &Scenario) -> Result<Self> {
        let mut set = OutputSet::new();
        args.scenario.inputs(&mut set)?;
        let checkpoints = args.split.register(&mut set)?;
        let mut add = |flag: &str, p: &Option<PathBuf>| p.as_deref().map(|p| set.add(flag, p)).transpose();
        let (out, rollouts_csv, groups_csv) = (
            add("--out", &args.out)?,
            add("--rollouts-csv", &args.rollouts_csv)?,
            add("--groups-csv", &args.groups_csv)?,
        );
        let trace = match args.trace.as_deref() {
            Some(t) => {
                let (k, path) = parse_trace(t, sc.per_group)?;
                Some((k, set.add("--trace", &path)?))
            }
            None => None,
        };
        Ok(Self { set, out, rollouts_csv, groups_csv, trace, checkpoints })
    }
}

/// Checks the flags of `run` against each other and the scenario.
fn check_run_flags(args: &RunArgs, sc: &Scenario, shard: Shard) -> Result<()> {
    if args.split.split() {
        run::check_splittable(sc)?;
        if args.rollouts_csv.is_some() || args.groups_csv.is_some() || args.trace.is_some() {
            bail!("--rollouts-csv, --groups-csv and --trace go with whole runs, not with --shard, --checkpoint or --resume");
        }
    }
    if args.split.sharded() && args.out.is_none() {
        bail!("--shard {}/{}: give --out PART.json for the shard's state", shard.index + 1, shard.count);
    }
    Ok(())
}

pub(crate) fn run(args: &RunArgs) -> Result<ExitCode> {
    let sc = args.scenario.resolve()?;
    let shard = args.split.shard();
    check_run_flags(args, &sc, shard)?;
    // Every output is checked (its folder writable, no two the same file, none an input)
    // before any work, and they appear together at the end or not at all.
    let mut outs = RunOutputs::register(args, &sc)?;
    let resume = match &args.split.resume {
        Some(path) => Some((path.display().to_string(), run::read(path)?)),
        None => None,
    };
    let quiet = args.engine.quiet;
    let backend = args.engine.open(&sc)?;
    let total = run::rollouts_left(&sc, shard, resume.as_ref().map(|(_, st)| st));
    if !quiet {
        note!(
            "psicert: {total} rollouts{} on backend {} ({}, {} CPU threads)",
            if shard == Shard::WHOLE { String::new() } else { format!(" (shard {}/{})", shard.index + 1, shard.count) },
            backend.name(),
            psicert::backend::running_on(backend.as_ref()),
            rayon::current_num_threads()
        );
        if backend.name() == "gpu" && !sc.closed_form() {
            // Built for N, the general module takes a software adapter a while to build.
            note!(
                "psicert: the general kernel for N = {} is built first, once a process (a software adapter \
                 may take seconds at N = 8, minutes at N = 16)",
                sc.agents
            );
        }
    }
    let started = std::time::Instant::now();
    let st = execute(args, &sc, backend.as_ref(), shard, resume, total, &mut outs)?;
    if !quiet {
        note!("psicert: done in {:.2} s", started.elapsed().as_secs_f64());
        let (handed, cut) = (backend.cpu_fallbacks(), backend.cut_short());
        if handed > 0 {
            let why = if cut > 0 {
                format!("; {cut} of them in a dispatch the driver cut short, which a smaller --gpu-steps avoids")
            } else {
                String::new()
            };
            note!(
                "psicert: {handed} rollouts had a QP that missed its f32 check or a dispatch the driver cut short, and were run on the cpu backend in f64 (docs/design.md §9; counted as rerun_f64 in the outputs{why})"
            );
        }
    }
    if args.split.sharded() {
        outs.set.write(outs.out.expect("checked: a shard has --out"), run::to_json(&st).as_bytes())?;
        let text = format!(
            "shard {}/{}: {} groups, {} reference rollouts → {} (combine all shards with `psicert merge`)\n",
            shard.index + 1,
            shard.count,
            st.groups.end - st.groups.start,
            st.reference.end - st.reference.start,
            args.out.as_ref().expect("checked: a shard has --out").display()
        );
        outs.set.commit(text.as_bytes())?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut cert = run::merge(&[("the run".into(), st)])?.certificate();
    if let (true, Some(plan)) = (backend.is_f32(), args.replay_check.0) {
        let check = psicert::replay::replay_check(backend.as_ref(), &cert, plan)?;
        if plan.strict {
            psicert::certificate::apply_strict(&mut cert, check.disagreement_upper);
        }
        cert.replay_check = Some(check);
    }
    if let Some(id) = outs.out {
        outs.set.write(id, report::certificate_json(&cert).as_bytes())?;
    }
    if let Some((k, id)) = outs.trace {
        // Streamed in blocks of 64 KiB: a trace of K rollouts × steps × agents rows costs no memory.
        let mut csv = report::Provenance::new(backend.as_ref(), &sc).csv_comment() + &report::trace_header(sc.dim);
        let mut failed = None;
        for p in 0..k as u64 {
            backend.trace(&sc, p, &mut |view| {
                report::trace_rows(&mut csv, p, sc.dim, &view);
                if csv.len() >= 1 << 16 {
                    if failed.is_none() {
                        failed = outs.set.write(id, csv.as_bytes()).err();
                    }
                    csv.clear();
                }
            });
        }
        if let Some(e) = failed {
            return Err(e.into());
        }
        outs.set.write(id, csv.as_bytes())?;
    }
    outs.set.commit(report::table(&cert).as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

/// The run itself: the state, with checkpoints written and the per-group and per-rollout CSVs
/// streamed as groups finish, and a progress bar over `total` rollouts.
fn execute(
    args: &RunArgs,
    sc: &ValidScenario,
    backend: &dyn Backend,
    shard: Shard,
    resume: Option<(String, run::RunState)>,
    total: u64,
    outs: &mut RunOutputs,
) -> Result<run::RunState> {
    let prov = report::Provenance::new(backend, sc);
    if let Some(id) = outs.rollouts_csv {
        outs.set.write(id, (prov.csv_comment() + &report::rollouts_csv_header(sc)).as_bytes())?;
    }
    if let Some(id) = outs.groups_csv {
        outs.set.write(id, (prov.csv_comment() + report::GROUPS_CSV_HEADER).as_bytes())?;
    }
    let mut bar = Progress::new(total, "certify", args.engine.quiet);
    let checkpoints = &mut outs.checkpoints;
    let mut checkpoint = |st: &run::RunState| checkpoints.write(&run::to_json(st));
    let mut progress = |n| bar.inc(n);
    let (rollouts_csv, groups_csv, set) = (outs.rollouts_csv, outs.groups_csv, &mut outs.set);
    let mut stream = |row: &psicert::certificate::GroupRow, batch: &[RolloutSummary], z: &[f64]| {
        let failed = |e: FileError| psicert::Error::Output(e.describe());
        if let Some(id) = rollouts_csv {
            let mut rows = String::new();
            report::rollouts_csv_rows(&mut rows, sc, row.group, batch, z);
            set.write(id, rows.as_bytes()).map_err(failed)?;
        }
        if let Some(id) = groups_csv {
            set.write(id, report::groups_csv_row(row).as_bytes()).map_err(failed)?;
        }
        Ok(())
    };
    let streams = rollouts_csv.is_some() || groups_csv.is_some();
    let hooks = run::Hooks {
        checkpoint: Some(&mut checkpoint),
        group: if streams { Some(&mut stream) } else { None },
        progress: Some(&mut progress),
        reference: None,
    };
    run::run_shard(backend, sc, shard, resume, args.split.checkpoint_every, hooks).map_err(super::flagged)
}

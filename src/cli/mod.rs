//! The command line: clap arguments → a validated `Scenario` → a backend → exporters.

/// `eprintln!` that never panics: a message to a closed or full stderr is dropped, so a
/// diagnostic can never cost the outputs of a command (`2>/dev/full`).
macro_rules! note {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

#[cfg(feature = "gpu")]
use crate::backend::gpu::{self, GpuBackend};
use crate::backend::GpuOptions;
use crate::backend::{Backend, CpuBackend, ReferenceBackend};
use crate::dynamics::RolloutSummary;
use crate::report::files::OutputId;
use crate::report::{self, OutputSet};
use crate::run::{self, Shard};
use crate::scenario::{Scenario, KEYS};
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

mod largep;
mod progress;
mod reproduce;
mod sweep;
mod task;

use progress::Progress;

#[derive(Parser, Debug)]
#[command(
    name = "psicert",
    version,
    about = "Monte Carlo PAC safety certificates for multi-agent systems under a ψ-weighted CBF safety filter"
)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Subcommand, Debug)]
pub(crate) enum Command {
    /// Run G groups of P rollouts and print the certificate in the paper's Table I layout.
    Run(RunArgs),
    /// Reproduce the paper's Table I and II, with intervals, figures and every file.
    Reproduce(reproduce::ReproduceArgs),
    /// Draw the trajectories of a `--trace` CSV as a PNG (paths, starts, safety discs).
    PlotTrace(reproduce::PlotTraceArgs),
    /// Certify P[event] < TARGET sequentially: stop as soon as the data decide (anytime-valid).
    Certify(largep::CertifyArgs),
    /// Replay one rollout (any index) step by step, with the first step and pair of each event.
    Replay(largep::ReplayArgs),
    /// Rollouts needed to certify a target with at most K events, per bound.
    Plan(largep::PlanArgs),
    /// Combine the shard states of one run into its certificate (or of one sweep into its files).
    Merge(largep::MergeArgs),
    /// Certify every point of a grid of settings, paired over the same rollouts.
    Sweep(sweep::SweepArgs),
    /// One task of a job array (Slurm, Kubernetes): a shard of a run or sweep into a shared
    /// folder, resumed from its checkpoint, trusted only if its own; or the merge of them all.
    Task(task::TaskArgs),
    /// Time every available backend on the same rollouts and print rollouts/s side by side.
    Bench(BenchArgs),
    /// List every config key with its default, allowed values and meaning.
    Keys,
    /// Print the resolved config (preset, file and --set applied) as TOML.
    Config(ScenarioArgs),
    /// List the wgpu adapters this machine has, best first (the one `--backend gpu` takes).
    Adapters {
        /// Also run the Philox known-answer vectors on each adapter.
        #[arg(long)]
        check: bool,
    },
}

/// Where the scenario comes from: a preset, then a file on top, then `--set` on top of both.
#[derive(Args, Debug, Clone)]
pub(crate) struct ScenarioArgs {
    /// Built-in scenario to start from (default: paper).
    #[arg(long, value_enum)]
    pub(crate) preset: Option<Preset>,
    /// TOML file of config keys, applied over the preset.
    #[arg(long, value_name = "FILE")]
    pub(crate) config: Option<PathBuf>,
    /// Override one key, e.g. `--set w_bar=0.05` (repeatable; see `psicert keys`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<String>,
}

#[derive(Copy, Clone, Debug, ValueEnum, PartialEq, Eq)]
pub(crate) enum Preset {
    /// docs/design.md §7: box start, zero nominal control, the paper's Table I setting.
    Paper,
    /// Agents on a circle swap to antipodal goals: the CBF is active and ψ matters.
    Crossing,
    /// The circle swap for N agents (default 8), the circle's radius grown with N.
    Swarm,
}

#[derive(Copy, Clone, Debug, ValueEnum, PartialEq, Eq)]
pub(crate) enum BackendChoice {
    /// A hardware GPU for N ≤ 3 if there is one, else cpu (swarms, N > 3, on cpu: their kernel is
    /// untimed on a card); never the software adapter.
    Auto,
    /// WGSL kernel on a wgpu adapter, f32: closed-form QP in-shader (N ≤ 3), beyond it the dual
    /// active-set method (N ≤ 32); what it cannot finish cleanly re-run in f64 on the cpu.
    Gpu,
    /// rayon over rollouts, f64: closed-form QP (N ≤ 3), dual active-set QP beyond (N ≤ 32).
    Cpu,
    /// rayon over rollouts, f64, Clarabel QP per step (any N ≤ 32; slow).
    Reference,
}

/// What runs the rollouts, shared by every command that runs any.
#[derive(Args, Debug, Clone, Copy)]
pub(crate) struct EngineArgs {
    /// Which engine runs the rollouts.
    #[arg(long, value_enum, default_value = "auto")]
    pub(crate) backend: BackendChoice,
    #[command(flatten)]
    pub(crate) gpu: GpuArgs,
    /// Worker threads of the CPU backends (default: one per core).
    #[arg(long, value_name = "N")]
    pub(crate) threads: Option<usize>,
    /// Print nothing on stderr but errors (no notes, no progress bar).
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

impl EngineArgs {
    /// Sets the thread count and opens the backend for `sc` (checked against it).
    pub fn open(&self, sc: &Scenario) -> Result<Box<dyn Backend>> {
        set_threads(self.threads)?;
        let backend = backend_for(self.backend, sc, &self.gpu, self.quiet)?;
        backend.check(sc)?;
        Ok(backend)
    }
}

/// `--threads N`: the worker threads of the CPU backends (every command the same rule).
fn set_threads(threads: Option<usize>) -> Result<()> {
    if let Some(n) = threads {
        let most = most_threads();
        if n == 0 || n > most {
            bail!("--threads {n}: must be in 1..={most} (the larger of 1024 and four a core)");
        }
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global().context("--threads")?;
    }
    Ok(())
}

/// The most worker threads `--threads` takes: more than four a core only costs memory and
/// switches, and an unbounded count spawns until the machine gives out.
fn most_threads() -> usize {
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    (4 * cores).max(1024)
}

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
    pub(crate) replay_check: crate::replay::ReplayChoice,
}

/// How a long job is split: shards of a job array, checkpoints, a resume (`run` and `sweep`).
#[derive(Args, Debug, Clone)]
pub(crate) struct SplitArgs {
    /// Run only shard I of N (1-based: groups and reference rollouts split into N disjoint
    /// ranges); --out then gets the shard's state, for `psicert merge`.
    #[arg(long, value_name = "I/N")]
    pub(crate) shard: Option<Shard>,
    /// Write the state to FILE atomically every --checkpoint-every rollouts.
    #[arg(long, value_name = "FILE")]
    pub(crate) checkpoint: Option<PathBuf>,
    /// Continue from the checkpoint FILE (and keep checkpointing to it, or to --checkpoint,
    /// which may be the same file).
    #[arg(long, value_name = "FILE")]
    pub(crate) resume: Option<PathBuf>,
    /// Rollouts between checkpoints.
    #[arg(long, value_name = "N", default_value_t = run::DEFAULT_STEP)]
    pub(crate) checkpoint_every: u64,
}

impl SplitArgs {
    /// The shard (the whole job without --shard).
    pub fn shard(&self) -> Shard {
        self.shard.unwrap_or(Shard::WHOLE)
    }

    /// Whether `--shard` was given (even 1/1): the output is then a state for `psicert merge`,
    /// so that a one-task job array merges like any other.
    pub fn sharded(&self) -> bool {
        self.shard.is_some()
    }

    /// Whether the job is split or checkpointed at all.
    pub fn split(&self) -> bool {
        self.shard.is_some() || self.checkpoint.is_some() || self.resume.is_some()
    }

    /// Registers the checkpoint and resume files (checked against every other file) and returns
    /// the writer of the checkpoints: `--checkpoint`, else the `--resume` file itself.
    pub fn register(&self, set: &mut OutputSet) -> Result<Checkpoints> {
        if self.checkpoint_every == 0 {
            bail!("--checkpoint-every 0: must be ≥ 1");
        }
        match (&self.checkpoint, &self.resume) {
            // One file: resumed from, then rewritten (a requeued task of a job array).
            (Some(c), Some(r)) if same_file(c, r) => set.add_live("--checkpoint", c)?,
            (Some(c), Some(r)) => {
                set.input("--resume", r)?;
                set.add_live("--checkpoint", c)?;
            }
            (None, Some(r)) => set.add_live("--resume", r)?,
            (Some(c), None) => {
                refuse_unfinished(c)?;
                set.add_live("--checkpoint", c)?
            }
            (None, None) => {}
        }
        let path = self.checkpoint.clone().or_else(|| self.resume.clone());
        Ok(Checkpoints { path, fault: fault_point(), written: 0 })
    }
}

/// Whether two paths name one existing file (resolved, by device and inode).
fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => (x.dev(), x.ino()) == (y.dev(), y.ino()),
        _ => a == b,
    }
}

/// A fresh `--checkpoint FILE` would overwrite FILE's progress: refused while FILE holds an
/// unfinished run's or sweep's checkpoint (a finished one, or any other file, is overwritten).
fn refuse_unfinished(path: &std::path::Path) -> Result<()> {
    let unfinished = match crate::run::state::format_of(path).as_deref() {
        Some(crate::sweep::FORMAT) => crate::sweep::SweepState::read(path).is_ok_and(|st| !st.complete()),
        Some(_) => run::read(path).is_ok_and(|st| !st.complete()),
        None => false,
    };
    if unfinished {
        bail!(
            "--checkpoint {0}: holds the checkpoint of an unfinished run; continue it with --resume {0}, or remove it to start \
             again",
            path.display()
        );
    }
    Ok(())
}

/// Writes each checkpoint atomically to its file (none without one).
pub(crate) struct Checkpoints {
    path: Option<PathBuf>,
    fault: Option<u64>,
    written: u64,
}

impl Checkpoints {
    /// Whether checkpoints are written at all (a hook that builds one is wasted otherwise).
    pub fn active(&self) -> bool {
        self.path.is_some()
    }

    /// Writes one checkpoint.
    pub fn write(&mut self, text: &str) -> std::io::Result<()> {
        let Some(p) = &self.path else { return Ok(()) };
        report::write_atomic(p, text.as_bytes())
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", p.display())))?;
        self.written += 1;
        if self.fault == Some(self.written) {
            // The deterministic stand-in for a crash (tests): right after the k-th checkpoint.
            std::process::abort();
        }
        Ok(())
    }
}

/// Tunables of the gpu backend.
#[derive(Args, Debug, Clone, Copy)]
pub(crate) struct GpuArgs {
    /// Rollouts per GPU batch (memory is O(batch); capped by the adapter's limits).
    #[arg(long, value_name = "N", default_value_t = GpuOptions::default().batch)]
    pub(crate) gpu_batch: u32,
    /// Invocations per workgroup of the rollout kernel.
    #[arg(long, value_name = "N", default_value_t = GpuOptions::default().workgroup)]
    pub(crate) workgroup: u32,
    /// Steps of the horizon a GPU dispatch runs (the rollouts' state kept between dispatches); a
    /// rollout in a dispatch the driver cuts short is re-run in f64 on the cpu, counted.
    #[arg(long, value_name = "K", default_value_t = GpuOptions::default().steps_per_dispatch,
          value_parser = clap::value_parser!(u32).range(1..=1_000_001))]
    pub(crate) gpu_steps: u32,
}

impl GpuArgs {
    #[cfg_attr(not(feature = "gpu"), allow(dead_code))]
    fn options(&self) -> GpuOptions {
        GpuOptions {
            batch: self.gpu_batch,
            workgroup: self.workgroup,
            steps_per_dispatch: self.gpu_steps,
            ..GpuOptions::default()
        }
    }
}

impl Preset {
    /// The name `Scenario::preset` knows it by.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Crossing => "crossing",
            Preset::Swarm => "swarm",
        }
    }
}

impl ScenarioArgs {
    /// Registers the files these arguments read (`--config`), which no output may overwrite.
    pub fn inputs(&self, outs: &mut OutputSet) -> Result<()> {
        if let Some(path) = &self.config {
            outs.input("--config", path)?;
        }
        Ok(())
    }

    /// The scenario these arguments describe, validated.
    pub fn resolve(&self) -> Result<Scenario> {
        let sc = Scenario::preset_edited(self.preset.unwrap_or(Preset::Paper).name(), &mut |sc| {
            if let Some(path) = &self.config {
                sc.apply_file(path)?;
            }
            self.set.iter().try_for_each(|a| sc.apply_assignment(a))
        })?;
        sc.validate()?;
        Ok(sc)
    }
}

/// `--backend gpu`.
#[cfg(feature = "gpu")]
fn gpu_backend(gpu: &GpuArgs) -> Result<Box<dyn Backend>, crate::BackendError> {
    Ok(Box::new(GpuBackend::new(gpu.options())?))
}

/// `--backend gpu` in a build without the gpu backend.
#[cfg(not(feature = "gpu"))]
fn gpu_backend(_: &GpuArgs) -> Result<Box<dyn Backend>, crate::BackendError> {
    Err(crate::BackendError::GpuNotBuilt)
}

/// `auto` where the closed form applies: a hardware GPU if there is one, else the cpu backend.
#[cfg(feature = "gpu")]
fn auto_closed_form(gpu: &GpuArgs, note: &dyn Fn(String)) -> Box<dyn Backend> {
    match GpuBackend::new(gpu.options()) {
        Ok(g) if !g.is_software() => {
            note(format!("gpu on the hardware adapter {}", g.adapter()));
            Box::new(g)
        }
        // A software adapter (lavapipe) is a CPU running the shader in f32, mostly slower than
        // the cpu backend's own f64 SIMD loop (BENCHMARKS.md): left to --backend gpu.
        Ok(g) => {
            note(format!("cpu backend (the only adapter, {}, is a software one; --backend gpu uses it)", g.adapter()));
            Box::new(CpuBackend)
        }
        Err(e) => {
            note(format!("cpu backend ({e})"));
            Box::new(CpuBackend)
        }
    }
}

/// `auto` in a build without the gpu backend.
#[cfg(not(feature = "gpu"))]
fn auto_closed_form(_: &GpuArgs, note: &dyn Fn(String)) -> Box<dyn Backend> {
    note("cpu backend (this build has no gpu backend)".into());
    Box::new(CpuBackend)
}

/// The backend a choice names; `auto` explains on stderr what it took and why.
pub(crate) fn backend_for(
    choice: BackendChoice,
    sc: &Scenario,
    gpu: &GpuArgs,
    quiet: bool,
) -> Result<Box<dyn Backend>> {
    let note = |msg: String| {
        if !quiet {
            note!("psicert: --backend auto: {msg}");
        }
    };
    Ok(match choice {
        BackendChoice::Cpu => Box::new(CpuBackend),
        BackendChoice::Reference => Box::new(ReferenceBackend::default()),
        BackendChoice::Gpu => gpu_backend(gpu)?,
        // The general kernel (N > 3) has not yet been timed on a hardware GPU, and on a software
        // adapter it is slower than the cpu backend (BENCHMARKS.md): auto keeps swarms on the
        // cpu backend until a card's figures say otherwise.
        BackendChoice::Auto if !sc.closed_form() => {
            note(format!(
                "cpu backend (agents = {}: beyond the closed form, the gpu general kernel is untimed on \
                 hardware and slow on a software adapter; --backend gpu runs it)",
                sc.agents
            ));
            Box::new(CpuBackend)
        }
        BackendChoice::Auto => auto_closed_form(gpu, &note),
    })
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

fn run(args: &RunArgs) -> Result<ExitCode> {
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
            crate::backend::running_on(backend.as_ref()),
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
    let mut cert = run::finalize(&[("the run".into(), st)])?;
    if let (true, Some(plan)) = (backend.is_f32(), args.replay_check.0) {
        let check = crate::replay::replay_check(backend.as_ref(), &cert, plan)?;
        if plan.strict {
            crate::certificate::apply_strict(&mut cert, check.disagreement_upper);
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
    sc: &Scenario,
    backend: &dyn Backend,
    shard: Shard,
    resume: Option<(String, run::RunState)>,
    total: u64,
    outs: &mut RunOutputs,
) -> Result<run::RunState> {
    let prov = report::Provenance::new(backend, sc);
    if let Some(id) = outs.rollouts_csv {
        outs.set.write(id, (prov.csv_comment() + &report::rollouts_csv_header(sc.agents)).as_bytes())?;
    }
    if let Some(id) = outs.groups_csv {
        outs.set.write(id, (prov.csv_comment() + report::GROUPS_CSV_HEADER).as_bytes())?;
    }
    let mut bar = Progress::new(total, "certify", args.engine.quiet);
    let checkpoints = &mut outs.checkpoints;
    let mut checkpoint = |st: &run::RunState| checkpoints.write(&run::to_json(st));
    let mut progress = |n| bar.inc(n);
    let (rollouts_csv, groups_csv, set) = (outs.rollouts_csv, outs.groups_csv, &mut outs.set);
    let mut stream = |row: &crate::certificate::GroupRow, batch: &[RolloutSummary], z: &[f64]| {
        let failed = |e: report::files::FileError| crate::Error::Output(e.describe());
        if let Some(id) = rollouts_csv {
            let mut rows = String::new();
            report::rollouts_csv_rows(&mut rows, row.group, batch, z);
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
    Ok(run::run(backend, sc, shard, resume, args.split.checkpoint_every, hooks)?)
}

/// `--FLAG v` must be a probability strictly between 0 and 1 (a target ε, a confidence δ).
pub(crate) fn check_open_unit(flag: &str, v: f64) -> Result<()> {
    if !(v.is_finite() && v > 0.0 && v < 1.0) {
        bail!("--{flag} {}: must be in the open interval (0, 1)", crate::scenario::Num(v));
    }
    Ok(())
}

/// `PSICERT_ABORT_AFTER_CHECKPOINT=k`: abort the process right after its k-th checkpoint, the
/// deterministic crash the resume tests use beside a real SIGKILL.
fn fault_point() -> Option<u64> {
    std::env::var("PSICERT_ABORT_AFTER_CHECKPOINT").ok().and_then(|v| v.parse().ok())
}

#[derive(Args, Debug)]
pub(crate) struct BenchArgs {
    /// Rollouts per repetition (K = 50 steps each unless --set steps=…).
    #[arg(long, value_name = "P", default_value_t = 1 << 17)]
    pub(crate) rollouts: u64,
    /// Agents (repeatable; default 2 and 3).
    #[arg(long, value_name = "N")]
    pub(crate) agents: Vec<usize>,
    /// Presets to time (repeatable; default both).
    #[arg(long, value_enum)]
    pub(crate) preset: Vec<Preset>,
    /// Timed repetitions after the warm-up; the median is reported.
    #[arg(long, value_name = "R", default_value_t = 5)]
    pub(crate) reps: usize,
    /// Also time the reference backend (Clarabel), on one repetition of at most 2 000 rollouts
    /// (6 000 / M for M pairs, at least 32).
    #[arg(long)]
    pub(crate) reference: bool,
    /// Time only these backends (repeatable; default cpu and gpu, plus reference with
    /// --reference). Ratios need the cpu backend in the same run.
    #[arg(long = "backend", value_enum, value_name = "NAME")]
    pub(crate) backends: Vec<Timed>,
    /// Override config keys of every timed scenario.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<String>,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub(crate) json: bool,
    #[command(flatten)]
    pub(crate) gpu: GpuArgs,
    /// Worker threads of the CPU backends (default: one per core).
    #[arg(long, value_name = "N")]
    pub(crate) threads: Option<usize>,
}

/// A backend `bench` can time.
#[derive(Copy, Clone, Debug, ValueEnum, PartialEq, Eq)]
pub(crate) enum Timed {
    /// The f64 SIMD backend.
    Cpu,
    /// The WGSL kernel.
    Gpu,
    /// Clarabel per step.
    Reference,
}

/// The rollouts the reference backend is timed on: 2 000 for N ≤ 3, fewer as Clarabel's cost
/// grows with the pairs, so that its one repetition takes about as long at every N.
fn reference_rollouts(pairs: usize) -> u64 {
    (6000 / pairs as u64).clamp(32, 2000)
}

fn bench(args: &BenchArgs) -> Result<ExitCode> {
    set_threads(args.threads)?;
    if args.rollouts == 0 {
        bail!("--rollouts 0: must be ≥ 1");
    }
    if args.reps == 0 {
        bail!("--reps 0: must be ≥ 1 (the timed repetitions after the warm-up)");
    }
    // N is what a row is labelled with: it comes from --agents, never from --set.
    if let Some(a) = args.set.iter().find(|a| a.split_once('=').is_some_and(|(k, _)| k.trim() == "agents")) {
        bail!("--set {a}: bench takes N from --agents N (repeatable), which labels each row");
    }
    let agents = if args.agents.is_empty() { vec![2, 3] } else { args.agents.clone() };
    let presets = if args.preset.is_empty() { vec![Preset::Paper, Preset::Crossing] } else { args.preset.clone() };
    let wanted = |t: Timed| {
        if args.backends.is_empty() {
            t != Timed::Reference || args.reference
        } else {
            args.backends.contains(&t)
        }
    };
    let gpu_backend = if !wanted(Timed::Gpu) {
        None
    } else {
        match gpu_backend(&args.gpu) {
            Ok(g) => Some(g),
            Err(e) if args.backends.is_empty() => {
                note!("psicert bench: no gpu backend ({e})");
                None
            }
            Err(e) => return Err(e.into()),
        }
    };
    let mut rows = Vec::new();
    for &preset in &presets {
        let name = preset.name();
        for &n in &agents {
            let sc = Scenario::preset_edited(name, &mut |sc| {
                sc.agents = n;
                args.set.iter().try_for_each(|a| sc.apply_assignment(a))
            })?;
            sc.validate()?;
            let mut backends: Vec<(&dyn Backend, u64, usize)> = Vec::new();
            let reference = ReferenceBackend::default();
            if wanted(Timed::Cpu) {
                backends.push((&CpuBackend, args.rollouts, args.reps));
            }
            if let Some(g) = &gpu_backend {
                match g.check(&sc) {
                    Ok(()) => backends.push((g.as_ref(), args.rollouts, args.reps)),
                    Err(e) => note!("psicert bench: gpu skipped for {name} N = {n}: {e}"),
                }
            }
            if wanted(Timed::Reference) {
                backends.push((&reference, args.rollouts.min(reference_rollouts(sc.pairs())), 1));
            }
            for (b, p, reps) in backends {
                note!("psicert bench: {} {name} N = {n}, {p} rollouts × {reps}", b.name());
                rows.push(crate::bench::time_backend(b, &sc, name, p, reps)?);
            }
        }
    }
    crate::bench::add_ratios(&mut rows);
    let out = if args.json {
        serde_json::to_string_pretty(&serde_json::json!({
            "psicert_version": env!("CARGO_PKG_VERSION"), "threads": rayon::current_num_threads(), "rows": rows,
        }))? + "\n"
    } else {
        crate::bench::table(&rows)
    };
    print(&out)?;
    Ok(ExitCode::SUCCESS)
}

fn keys() -> String {
    let defaults = serde_json::to_value(Scenario::default()).expect("a scenario serialises");
    let mut out = format!("{:<22} {:<12} {:<50} {}\n", "key", "default", "allowed", "meaning");
    for k in KEYS {
        let d = match &defaults[k.key] {
            serde_json::Value::String(s) => format!("\"{s}\""),
            v => v.to_string(),
        };
        out.push_str(&format!("{:<22} {:<12} {:<50} {}\n", k.key, d, k.allowed, k.meaning));
    }
    out
}

/// `psicert adapters` in a build without the gpu backend.
#[cfg(not(feature = "gpu"))]
fn adapters(_check: bool) -> Result<String> {
    Ok("no wgpu adapter looked for: this psicert was built without the `gpu` feature\n".into())
}

#[cfg(feature = "gpu")]
fn adapters(check: bool) -> Result<String> {
    let instance = gpu::instance();
    let list = gpu::adapters(&instance);
    if list.is_empty() {
        return Ok(
            "no wgpu adapter found (install a Vulkan driver; Debian's mesa-vulkan-drivers gives lavapipe)\n".into()
        );
    }
    let mut out = String::new();
    for (k, a) in list.iter().enumerate() {
        let (info, lim) = (a.get_info(), a.limits());
        out.push_str(&format!(
            "{k}: {}{}\n   max workgroups/dim {}, max invocations/workgroup {}, max storage binding {} MiB, integer kernels {}\n",
            gpu::describe(&info),
            if k == 0 { "  <- used by --backend gpu" } else { "" },
            lim.max_compute_workgroups_per_dimension,
            lim.max_compute_invocations_per_workgroup,
            lim.max_storage_buffer_binding_size >> 20,
            if a.features().contains(wgpu::Features::SHADER_INT64) { "64-bit (int64.wgsl)" } else { "32-bit (int32.wgsl)" }
        ));
        if check {
            // The same features as `open_device`, so the check runs the Philox variant in use.
            let desc = wgpu::DeviceDescriptor { required_features: gpu::wanted_features(a), ..Default::default() };
            let (device, queue) = pollster::block_on(a.request_device(&desc))?;
            let cases = crate::rng::KAT_VECTORS.map(|(ctr, key, _)| gpu::layout::GpuKatCase { ctr, key, _pad: [0; 2] });
            let got = gpu::checks::philox_kat(&device, &queue, &cases)?;
            let ok = got.iter().zip(crate::rng::KAT_VECTORS).all(|(g, (_, _, e))| *g == e);
            out.push_str(if ok {
                "   Philox4x32-10 known answers: ok\n"
            } else {
                "   Philox4x32-10 known answers: WRONG\n"
            });
            let n = gpu::checks::loop_iterations(&device, &queue)?;
            out.push_str(&if n == gpu::checks::PROBE_ITERATIONS {
                format!("   loop iterations: all {n} of a probe loop run\n")
            } else {
                format!(
                    "   loop iterations: the driver stops a kernel's loops after {n} (a dispatch it cuts is re-run in f64 on the cpu; a smaller --gpu-steps keeps dispatches below it; design.md §9)\n"
                )
            });
        }
    }
    Ok(out)
}

/// The name `--backend` knows a choice by.
pub(crate) fn choice_name(c: BackendChoice) -> String {
    c.to_possible_value().map_or_else(|| format!("{c:?}"), |v| v.get_name().to_string())
}

/// Writes a command's text to stdout; a failure says it was stdout (a closed pipe is left to
/// `main`, which exits quietly).
pub(crate) fn print(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes()).and_then(|_| out.flush()).map_err(|e| report::files::FileError::Stdout(e).into())
}

/// Runs the command line and maps its result to an exit code: 0, or 2 with the error on stderr.
/// A closed stdout (`psicert … | head`) ends the command quietly with 0; an output file that
/// cannot be written — a FIFO whose reader left, a full disk — is an error like any other.
pub fn main() -> ExitCode {
    match run_cli() {
        Ok(code) => code,
        Err(e) => {
            let stdout_closed = e.chain().any(|c| {
                matches!(c.downcast_ref::<report::files::FileError>(), Some(report::files::FileError::Stdout(io))
                    if io.kind() == std::io::ErrorKind::BrokenPipe)
            });
            if stdout_closed {
                return ExitCode::SUCCESS;
            }
            note!("psicert: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Parses the arguments and runs the command.
fn run_cli() -> Result<ExitCode> {
    // An interrupted command removes its temporary files instead of leaving them behind.
    report::files::remove_temporaries_on_signal();
    let cli = Cli::parse();
    use crate::dynamics::lanes::Simd;
    if let Some(w) = Simd::from_env()? {
        if !Simd::available().contains(&w) {
            note!("psicert: PSICERT_SIMD: this CPU lacks {}; using {}", w.name(), Simd::chosen().name());
        }
    }
    match &cli.command {
        Command::Run(args) => run(args),
        Command::Bench(args) => bench(args),
        Command::Merge(args) => largep::merge(args),
        Command::Sweep(args) => sweep::sweep(args),
        Command::Task(args) => task::task(args),
        Command::Certify(args) => largep::certify(args),
        Command::Plan(args) => largep::plan(args),
        Command::Replay(args) => largep::replay(args),
        Command::Reproduce(args) => reproduce::reproduce(args),
        Command::PlotTrace(args) => reproduce::plot_trace(args),
        Command::Keys => print(&keys()).map(|_| ExitCode::SUCCESS),
        Command::Adapters { check } => print(&adapters(*check)?).map(|_| ExitCode::SUCCESS),
        Command::Config(args) => print(&args.resolve()?.to_toml()).map(|_| ExitCode::SUCCESS),
    }
}

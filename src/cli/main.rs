//! The psicert command line: clap arguments → a validated `Scenario` → a backend → the
//! library's runs → files. One module a command; `files` writes every output atomically,
//! `plot` draws the figures, `split` holds the shard, checkpoint and resume flags.

/// `eprintln!` that never panics: a message to a closed or full stderr is dropped, so a
/// diagnostic can never cost the outputs of a command (`2>/dev/full`).
macro_rules! note {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use files::{FileError, OutputSet};
use progress::Progress;
use psicert::backend::{self, Backend, CpuBackend, GpuOptions, ReferenceBackend};
use psicert::scenario::ValidScenario;
use psicert::Scenario;
use std::path::PathBuf;
use std::process::ExitCode;

mod bench;
mod certify;
mod files;
mod keys;
mod merge;
mod plan;
mod plot;
mod progress;
mod replay;
mod reproduce;
mod run;
mod split;
mod sweep;
mod task;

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
    Run(run::RunArgs),
    /// Reproduce the paper's Table I and II, with intervals, figures and every file.
    Reproduce(reproduce::ReproduceArgs),
    /// Draw the trajectories of a `--trace` CSV as a PNG (paths, starts, safety discs).
    PlotTrace(reproduce::PlotTraceArgs),
    /// Certify P[event] < TARGET sequentially: stop as soon as the data decide (anytime-valid).
    Certify(certify::CertifyArgs),
    /// Replay one rollout (any index) step by step, with the first step and pair of each event.
    Replay(replay::ReplayArgs),
    /// Rollouts needed to certify a target with at most K events, per bound.
    Plan(plan::PlanArgs),
    /// Combine the shard states of one run into its certificate (or of one sweep into its files).
    Merge(merge::MergeArgs),
    /// Certify every point of a grid of settings, paired over the same rollouts.
    Sweep(sweep::SweepArgs),
    /// One task of a job array (Slurm, Kubernetes): a shard of a run or sweep into a shared
    /// folder, resumed from its checkpoint, trusted only if its own; or the merge of them all.
    Task(task::TaskArgs),
    /// Time every available backend on the same rollouts and print rollouts/s side by side.
    Bench(bench::BenchArgs),
    /// List every config key with its default, allowed values and meaning.
    Keys(keys::KeysArgs),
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
    /// The Robotarium testbed: its arena, radii and barrier certificates (ψ = 0, cubic class-K),
    /// ten robots (up to 20) between random starts and goals under a 0.01 m/s disturbance.
    Robotarium,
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
    pub fn open(&self, sc: &ValidScenario) -> Result<Box<dyn Backend>> {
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
    pub(crate) fn options(&self) -> GpuOptions {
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
            Preset::Robotarium => "robotarium",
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
    pub fn resolve(&self) -> Result<ValidScenario> {
        check_assignments(&self.set)?;
        let sc = Scenario::preset_edited(self.preset.unwrap_or(Preset::Paper).name(), &mut |sc| {
            if let Some(path) = &self.config {
                sc.apply_file(path)?;
            }
            self.set.iter().try_for_each(|a| sc.apply_assignment(a))
        })?;
        Ok(sc.valid()?)
    }
}

/// Every `--set` is `key=value` (named by the flag, before any key is read).
pub(crate) fn check_assignments(set: &[String]) -> Result<()> {
    match set.iter().find(|a| !a.contains('=')) {
        Some(a) => bail!("--set {a}: expected key=value"),
        None => Ok(()),
    }
}

/// A library error with the flag it came from named: a shard is `--shard`'s.
pub(crate) fn flagged(e: psicert::Error) -> anyhow::Error {
    match e {
        psicert::Error::Shard(m) => anyhow::anyhow!("--shard {m}"),
        e => e.into(),
    }
}

/// The backend a choice names; `auto` explains on stderr what it took and why.
pub(crate) fn backend_for(
    choice: BackendChoice,
    sc: &Scenario,
    gpu: &GpuArgs,
    quiet: bool,
) -> Result<Box<dyn Backend>> {
    Ok(match choice {
        BackendChoice::Cpu => Box::new(CpuBackend),
        BackendChoice::Reference => Box::new(ReferenceBackend::default()),
        BackendChoice::Gpu => backend::open_gpu(gpu.options()).map_err(|e| match e {
            backend::BackendError::NoAdapter => {
                anyhow::anyhow!("--backend gpu: {e}; `psicert adapters` lists what wgpu sees")
            }
            e => anyhow::anyhow!("--backend gpu: {e}"),
        })?,
        BackendChoice::Auto => {
            let auto = backend::auto(sc, gpu.options());
            if !quiet {
                note!("psicert: --backend auto: {}", auto.reason);
            }
            auto.backend
        }
    })
}

/// `--FLAG v` must be a probability strictly between 0 and 1 (a target ε, a confidence δ).
pub(crate) fn check_open_unit(flag: &str, v: f64) -> Result<()> {
    if !(v.is_finite() && v > 0.0 && v < 1.0) {
        bail!("--{flag} {}: must be in the open interval (0, 1)", psicert::scenario::Num(v));
    }
    Ok(())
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
    out.write_all(text.as_bytes()).and_then(|_| out.flush()).map_err(|e| FileError::Stdout(e).into())
}

/// Runs the command line and maps its result to an exit code: 0, or 2 with the error on stderr.
/// A closed stdout (`psicert … | head`) ends the command quietly with 0; an output file that
/// cannot be written — a FIFO whose reader left, a full disk — is an error like any other.
fn main() -> ExitCode {
    // Mesa's software Vulkan driver prints "XDG_RUNTIME_DIR is invalid" when it is unset; any
    // writable folder silences it. Set before any thread exists.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    match run_cli() {
        Ok(code) => code,
        Err(e) => {
            let stdout_closed = e.chain().any(|c| {
                matches!(c.downcast_ref::<FileError>(), Some(FileError::Stdout(io)) if io.kind() == std::io::ErrorKind::BrokenPipe)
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
    files::remove_temporaries_on_signal();
    let cli = Cli::parse();
    if let Some(msg) = CpuBackend::simd_note()? {
        note!("psicert: {msg}");
    }
    match &cli.command {
        Command::Run(args) => run::run(args),
        Command::Bench(args) => bench::bench(args),
        Command::Merge(args) => merge::merge(args),
        Command::Sweep(args) => sweep::sweep(args),
        Command::Task(args) => task::task(args),
        Command::Certify(args) => certify::certify(args),
        Command::Plan(args) => plan::plan(args),
        Command::Replay(args) => replay::replay(args),
        Command::Reproduce(args) => reproduce::reproduce(args),
        Command::PlotTrace(args) => reproduce::plot_trace(args),
        Command::Keys(args) => print(&keys::keys(args)).map(|_| ExitCode::SUCCESS),
        Command::Adapters { check } => print(&backend::adapter_report(*check)?).map(|_| ExitCode::SUCCESS),
        Command::Config(args) => print(&args.resolve()?.to_toml()).map(|_| ExitCode::SUCCESS),
    }
}

/// `--target` and `--delta` of `plan` and `certify`.
pub(crate) fn check_target(target: f64, delta: f64) -> Result<()> {
    check_open_unit("target", target)?;
    check_open_unit("delta", delta)
}

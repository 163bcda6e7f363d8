//! `psicert bench`: every available backend timed on the same rollouts, rollouts/s side by side.

use super::{GpuArgs, Preset};
use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use psicert::backend::{Backend, CpuBackend, ReferenceBackend};
use psicert::Scenario;
use std::process::ExitCode;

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

pub(crate) fn bench(args: &BenchArgs) -> Result<ExitCode> {
    super::set_threads(args.threads)?;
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
    super::check_assignments(&args.set)?;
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
        match psicert::backend::open_gpu(args.gpu.options()) {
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
            })?
            .valid()?;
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
                rows.push(psicert::bench::time_backend(b, &sc, name, p, reps)?);
            }
        }
    }
    psicert::bench::add_ratios(&mut rows);
    let out = if args.json {
        serde_json::to_string_pretty(&serde_json::json!({
            "psicert_version": env!("CARGO_PKG_VERSION"), "threads": rayon::current_num_threads(), "rows": rows,
        }))? + "\n"
    } else {
        psicert::bench::table(&rows)
    };
    super::print(&out)?;
    Ok(ExitCode::SUCCESS)
}

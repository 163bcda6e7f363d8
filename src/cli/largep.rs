//! Large-P work: sequential `certify`, `plan`, `merge` of shard states, and `replay` of one
//! rollout.

use super::{BackendChoice, EngineArgs, Progress, ScenarioArgs};
use crate::backend::{Backend, CpuBackend, ReferenceBackend};
use crate::report;
use crate::run;
use crate::score::Scorer;
use anyhow::{bail, Context, Result};
use clap::Args;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

/// A test on one step of a replay: (h̃ per pair, min distance, its pair) → the pair it flags.
type StepTest<'a> = &'a dyn Fn(&[f64], f64, usize) -> Option<usize>;

#[derive(Args, Debug)]
pub(crate) struct MergeArgs {
    /// Shard states written by `psicert run --shard I/N --out PART` (or by `psicert sweep
    /// --shard I/N --out PART`), in any order.
    #[arg(required = true, value_name = "PARTS")]
    pub(crate) parts: Vec<PathBuf>,
    /// Write the merged certificate as JSON (shards of a run).
    #[arg(long, value_name = "FILE.json")]
    pub(crate) out: Option<PathBuf>,
    /// Folder for the sweep's files (shards of a sweep).
    #[arg(long, value_name = "DIR")]
    pub(crate) out_dir: Option<PathBuf>,
    /// Mark the points certified below EPS (shards of a sweep; as `psicert sweep --target`).
    #[arg(long, value_name = "EPS")]
    pub(crate) target: Option<f64>,
}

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
    use crate::dynamics::{pair_constraints, pair_list, step_terms};
    let sc = args.scenario.resolve()?;
    let backend: Box<dyn Backend> = match args.backend {
        Some(BackendChoice::Reference) => Box::new(ReferenceBackend::default()),
        Some(BackendChoice::Cpu) | None => Box::new(CpuBackend),
        Some(other) => bail!("--backend {}: replay runs in f64, on cpu or reference", super::choice_name(other)),
    };
    backend.check(&sc)?;
    let mut files = report::OutputSet::new();
    args.scenario.inputs(&mut files)?;
    let csv_out = args.csv.as_deref().map(|p| files.add("--csv", p)).transpose()?;
    // The normaliser this rollout is scored with in a run.
    let mut counts = crate::score::Counts::default();
    let norm: Option<Vec<f64>> = match sc.normalizer {
        crate::scenario::Normalizer::Group => {
            let p = sc.per_group as u64;
            let g = args.rollout / p;
            let batch = backend.run(&sc, g * p..(g + 1) * p)?;
            Some(crate::score::batch_hmax(sc.pairs(), &batch))
        }
        crate::scenario::Normalizer::Rollout => None,
        _ => Some(Scorer::new(backend.as_ref(), &sc, &mut counts)?.normalizer_values()),
    };
    let pairs = pair_list(sc.agents);
    let mut cons = pair_constraints(sc.agents);
    let (mut a, mut h) = (vec![crate::qp::Vec3::ZERO; cons.len()], vec![0.0; cons.len()]);
    let mut csv = report::Provenance::new(backend.as_ref(), &sc).csv_comment() + &report::trace_header(sc.dim);
    // Per step: (k, min distance and its pair, h̃ per pair).
    let mut steps: Vec<(usize, f64, usize, Vec<f64>)> = Vec::new();
    let summary = backend.trace(&sc, args.rollout, &mut |v| {
        report::trace_rows(&mut csv, args.rollout, sc.dim, &v);
        step_terms(&sc, v.x, &mut cons, &mut a, &mut h);
        // h = r² − d_s², so the distance of each pair is sqrt(h + d_s²).
        let dist: Vec<f64> = h.iter().map(|&hp| (hp + sc.d_safe * sc.d_safe).sqrt()).collect();
        let (dp, dmin) =
            dist.iter().enumerate().fold((0, f64::INFINITY), |m, (p, &d)| if d < m.1 { (p, d) } else { m });
        let ht: Vec<f64> = match v.u {
            Some(u) => cons.iter().enumerate().map(|(p, c)| h[p] + sc.psi * a[p].dot(u[c.i] - u[c.j])).collect(),
            None => Vec::new(),
        };
        steps.push((v.step, dmin, dp, ht));
    });
    let norm = norm.unwrap_or_else(|| summary.pairs.iter().map(|p| p.hmax).collect());
    let name = |p: usize| format!("{}-{}", pairs[p].0, pairs[p].1);
    let first = |f: StepTest| steps.iter().find_map(|(k, d, dp, ht)| f(ht, *d, *dp).map(|p| (*k, p)));
    let violation = first(&|ht, _, _| ht.iter().position(|&v| v < 0.0));
    let collision = first(&|_, d, dp| (d < sc.d_safe).then_some(dp));
    let margin = first(&|ht, _, _| ht.iter().zip(&norm).position(|(&v, &n)| v / n.max(crate::stats::EPS_N) < sc.theta));
    let z = crate::score::rollout_score(&summary, norm.iter().copied());
    if let Some(id) = csv_out {
        files.write(id, csv.as_bytes())?;
    }
    let mut out = String::new();
    let _ = writeln!(
        out,
        "rollout {} ({}), seed {}, backend {}",
        args.rollout,
        rollout_place(&sc, args.rollout),
        sc.seed,
        backend.name()
    );
    let mut head = format!("{:>5} {:>10} {:>5}", "step", "min dist", "pair");
    for p in 0..pairs.len() {
        head.push_str(&format!(" {:>12}", format!("h̃_{}", name(p))));
    }
    let _ = writeln!(out, "{head}");
    for (k, d, dp, ht) in &steps {
        let mut line = format!("{k:>5} {d:>10.5} {:>5}", name(*dp));
        for v in ht {
            line.push_str(&format!(" {v:>12.5}"));
        }
        let _ = writeln!(out, "{line}");
    }
    let show = |e: Option<(usize, usize)>| {
        e.map_or("never".to_string(), |(k, p)| format!("first at step {k}, pair {}", name(p)))
    };
    let _ = writeln!(out, "violation (h̃ < 0):           {}", show(violation));
    let _ = writeln!(out, "collision (distance < {}):   {}", report::sig(sc.d_safe), show(collision));
    let _ = writeln!(out, "margin event (h̃/H < θ = {}): {}", report::sig(sc.theta), show(margin));
    if summary.failed() {
        let _ = writeln!(
            out,
            "not computed to its end (a solver failure, a non-finite value or a failed init): an event for every event type, Z = 0"
        );
    }
    let _ = writeln!(
        out,
        "Z = {z:.6}; min distance {:.6}; solver failures {}; non-finite {}; init failed {}",
        summary.min_distance, summary.solver_failures, summary.nonfinite, summary.init_failed
    );
    files.commit(out.as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

/// Where a global rollout index lies in a run: a group, the calibration batch or the reference
/// batch (docs/design.md §5's index ranges).
fn rollout_place(sc: &crate::scenario::Scenario, p: u64) -> String {
    use crate::score::{CALIBRATION_BASE, REFERENCE_BASE};
    if p >= REFERENCE_BASE {
        format!("reference rollout {} of the reference batch", p - REFERENCE_BASE)
    } else if p >= CALIBRATION_BASE {
        format!("calibration rollout {} of the calibration batch", p - CALIBRATION_BASE)
    } else {
        format!("group {} of P = {}", p / sc.per_group as u64, sc.per_group)
    }
}

fn check_target(target: f64, delta: f64) -> Result<()> {
    super::check_open_unit("target", target)?;
    super::check_open_unit("delta", delta)
}

#[derive(Args, Debug)]
pub(crate) struct PlanArgs {
    /// The probability ε to certify P[event] below.
    #[arg(long, value_name = "EPS")]
    pub(crate) target: f64,
    /// Confidence parameter δ (the certificate holds with probability 1 − δ).
    #[arg(long, value_name = "D")]
    pub(crate) delta: f64,
    /// Events allowed among the rollouts.
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub(crate) allow: u64,
}

pub(crate) fn plan(args: &PlanArgs) -> Result<ExitCode> {
    check_target(args.target, args.delta)?;
    use crate::sequential::{first_look, n_bernstein, n_clopper_pearson, n_hoeffding, PLAN_LIMIT};
    let show = |n: Option<u64>| n.map_or(format!("more than 10^{}", PLAN_LIMIT.ilog10()), |n| n.to_string());
    let (k, e, d) = (args.allow, args.target, args.delta);
    let mut out = format!(
        "rollouts needed to certify P[event] < {} with confidence 1 - delta, delta = {}, and at most {k} event(s):\n",
        report::sig(e),
        report::sig(d)
    );
    let _ = writeln!(out, "  {:<34} {:>20}", "Clopper-Pearson (exact)", show(n_clopper_pearson(k, e, d)));
    let _ = writeln!(out, "  {:<34} {:>20}", "empirical Bernstein (Theorem 3)", show(n_bernstein(k, e, d)));
    let _ = writeln!(out, "  {:<34} {:>20}", "Hoeffding", show(n_hoeffding(k, e, d)));
    let _ = writeln!(out, "  {:<34} {:>20}", "sequential certify, first look", show(first_look(e, d)));
    super::print(&out)?;
    Ok(ExitCode::SUCCESS)
}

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
    check_target(args.target, args.delta)?;
    if args.max_rollouts == 0 {
        bail!("--max-rollouts 0: must be ≥ 1");
    }
    let sc = args.scenario.resolve()?;
    run::check_splittable(&sc)?;
    let mut files = report::OutputSet::new();
    args.scenario.inputs(&mut files)?;
    let out = args.out.as_deref().map(|p| files.add("--out", p)).transpose()?;
    let backend = args.engine.open(&sc)?;
    let quiet = args.engine.quiet;
    let reach = crate::sequential::first_look(args.target, args.delta);
    if !quiet && reach.is_none_or(|n| n > args.max_rollouts) {
        note!(
            "psicert: zero events certify P < {} only after {} rollouts, beyond --max-rollouts {}: one look at the budget, which can refute but not certify",
            report::sig(args.target),
            reach.map_or(format!("more than 10^{}", crate::sequential::PLAN_LIMIT.ilog10()), |n| n.to_string()),
            args.max_rollouts
        );
    }
    let mut bar = Progress::new(args.max_rollouts, "certify", quiet);
    let run = run::sequential(backend.as_ref(), &sc, args.target, args.delta, args.max_rollouts, &mut |n| bar.inc(n))?;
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

pub(crate) fn merge(args: &MergeArgs) -> Result<ExitCode> {
    // A part that cannot be read is named as such, before its kind (run or sweep) is guessed.
    for p in &args.parts {
        std::fs::File::open(p).with_context(|| format!("merge {}", p.display()))?;
    }
    if crate::run::state::format_of(&args.parts[0]).as_deref() == Some(crate::sweep::FORMAT) {
        if args.out.is_some() {
            bail!("these are shards of a sweep: its files go into --out-dir DIR, not --out");
        }
        return super::sweep::merge(&args.parts, args.out_dir.as_deref(), args.target);
    }
    if args.out_dir.is_some() || args.target.is_some() {
        bail!("--out-dir and --target go with shards of a sweep; these are shards of a run (--out FILE.json)");
    }
    let mut files = report::OutputSet::new();
    for p in &args.parts {
        files.input("merge", p)?;
    }
    let out = args.out.as_deref().map(|p| files.add("--out", p)).transpose()?;
    let mut parts = Vec::new();
    for p in &args.parts {
        parts.push((p.display().to_string(), run::read(p)?));
    }
    let cert = run::finalize(&parts)?;
    if let Some(id) = out {
        files.write(id, report::certificate_json(&cert).as_bytes())?;
    }
    files.commit(report::table(&cert).as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

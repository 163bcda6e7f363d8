//! `psicert sweep`: a certificate at every point of a grid of settings, with paired differences
//! against the first point, its files and its figure; sharded, checkpointed and merged like a run.

use super::{EngineArgs, Preset, Progress, ScenarioArgs};
use crate::files::OutputId;
use crate::files::OutputSet;
use crate::plot::{self, Heatmap, Panel, Series, PALETTE};
use crate::split::SplitArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use psicert::report;
use psicert::run::{self, Shard};
use psicert::scenario::{parse_cli_value, read_config, Scenario, ScenarioError, ValidScenario};
use psicert::sweep::{self, Axis, SweepPoint, SweepState};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Args, Debug)]
pub(crate) struct SweepArgs {
    #[command(flatten)]
    pub(crate) scenario: ScenarioArgs,
    #[command(flatten)]
    pub(crate) engine: EngineArgs,
    /// One axis of the grid, e.g. `--grid w_bar=0,0.05,0.1` (repeatable; the points are every
    /// combination; a `[sweep]` table of arrays in --config adds axes too).
    #[arg(long = "grid", value_name = "KEY=V1,V2,…")]
    pub(crate) grid: Vec<String>,
    /// Folder for sweep.csv, sweep.md, sweep.json and sweep.png (created if missing).
    #[arg(long, value_name = "DIR", default_value = "sweep")]
    pub(crate) out_dir: PathBuf,
    /// Mark the points whose pooled Clopper–Pearson bound (at the config's δ) is below EPS; with
    /// --delta, certify P[event] < EPS at each point sequentially instead.
    #[arg(long, value_name = "EPS")]
    pub(crate) target: Option<f64>,
    /// Sequential mode: at each point, `psicert certify --target EPS --delta D` (its decision and
    /// the rollouts it took, no paired differences: each point stops when its own data decide).
    #[arg(long, value_name = "D", requires = "target")]
    pub(crate) delta: Option<f64>,
    /// Budget of rollouts per point in sequential mode.
    #[arg(long, value_name = "M", default_value_t = 100_000_000, requires = "delta")]
    pub(crate) max_rollouts: u64,
    /// Where a shard's state goes (with --shard, which runs shard I of N of every point).
    #[arg(long, value_name = "PART.json")]
    pub(crate) out: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) split: SplitArgs,
}

/// The files a sweep writes into its folder.
const FILES: [&str; 4] = ["sweep.csv", "sweep.md", "sweep.json", "sweep.png"];

/// The axes of a `[sweep]` table: each key an array of values.
fn table_axes(table: &toml::Table) -> Result<Vec<Axis>> {
    let mut axes = Vec::new();
    for (key, v) in table {
        let Some(values) = v.as_array() else {
            bail!("[sweep] {key} = {v}: expected an array of values, e.g. {key} = [1, 2]");
        };
        if values.is_empty() {
            bail!("[sweep] {key} = []: the list of values is empty");
        }
        let values = values
            .iter()
            .map(|x| match x {
                toml::Value::String(s) => s.clone(),
                other => other.to_string(),
            })
            .collect();
        axes.push(Axis { key: key.clone(), values });
    }
    Ok(axes)
}

/// The base of every point (preset, config without its `[sweep]` table, `--set`) and the grid.
struct Grid {
    preset: Preset,
    table: Option<toml::Table>,
    set: Vec<String>,
    axes: Vec<Axis>,
    /// Where the axes of a `[sweep]` table came from (the config file), for messages.
    table_axes: Option<(PathBuf, Vec<String>)>,
}

impl Grid {
    fn new(args: &ScenarioArgs, grid: &[String]) -> Result<Self> {
        super::check_assignments(&args.set)?;
        let mut table = args.config.as_deref().map(read_config).transpose()?;
        let mut axes = match table.as_mut().and_then(|t| t.remove("sweep")) {
            Some(toml::Value::Table(t)) => table_axes(&t)?,
            Some(other) => bail!("[sweep] = {other}: expected a table of arrays, e.g. [sweep] w_bar = [0, 0.05]"),
            None => Vec::new(),
        };
        let table_axes = args.config.clone().map(|c| (c, axes.iter().map(|a| a.key.clone()).collect()));
        for g in grid {
            axes.push(sweep::parse_axis(g).map_err(|e| anyhow::anyhow!("--grid {e}"))?);
        }
        Ok(Self { preset: args.preset.unwrap_or(Preset::Paper), table, set: args.set.clone(), axes, table_axes })
    }

    /// A grid error, saying where the axis came from: `--grid KEY` or the config's `[sweep]`.
    fn locate(&self, e: sweep::GridError) -> anyhow::Error {
        match e {
            sweep::GridError::Value { key, reason } => {
                let from_table = self.table_axes.as_ref().filter(|(_, keys)| keys.contains(&key));
                match from_table {
                    Some((file, _)) => anyhow::anyhow!("[sweep] {key} of {}: {reason}", file.display()),
                    None => anyhow::anyhow!("--grid {key}: {reason}"),
                }
            }
            sweep::GridError::AxisAndFixed(key) => anyhow::anyhow!(
                "{key} is given twice (as an axis and in --set); each key is either fixed or one axis of the grid"
            ),
            sweep::GridError::NoAxes => {
                anyhow::anyhow!("a sweep needs at least one axis: --grid KEY=V1,V2,… or a [sweep] table in --config")
            }
            other => other.into(),
        }
    }

    /// The scenario of the point with `values` (key, value) on the axes.
    fn point(&self, values: &[(String, String)]) -> Result<ValidScenario, ScenarioError> {
        let sc = Scenario::preset_edited(self.preset.name(), &mut |sc| {
            if let Some(t) = &self.table {
                sc.apply_table(t)?;
            }
            self.set.iter().try_for_each(|a| sc.apply_assignment(a))?;
            values.iter().try_for_each(|(k, v)| sc.set(k, &parse_cli_value(v)))
        })?;
        sc.valid()
    }

    /// Every point's scenario, checked before any work.
    fn scenarios(&self) -> Result<Vec<ValidScenario>> {
        let fixed: Vec<String> =
            self.set.iter().filter_map(|a| a.split_once('=').map(|(k, _)| k.trim().to_string())).collect();
        sweep::check_grid(&self.axes, &fixed, &|v| self.point(v)).map_err(|e| self.locate(e))?;
        sweep::points(&self.axes)
            .iter()
            .map(|values| {
                self.point(values).map_err(|e| {
                    let at: Vec<String> = values.iter().map(|(k, v)| format!("{k} = {v}")).collect();
                    anyhow::anyhow!("the point {}: {e}", at.join(", "))
                })
            })
            .collect()
    }
}

/// Every point's scenario of a sweep's arguments, checked (the grid, the [sweep] table).
pub(crate) fn scenarios_of(args: &SweepArgs) -> Result<Vec<ValidScenario>> {
    Grid::new(&args.scenario, &args.grid)?.scenarios()
}

fn check_target(target: Option<f64>) -> Result<()> {
    target.map_or(Ok(()), |t| super::check_open_unit("target", t))
}

pub(crate) fn sweep(args: &SweepArgs) -> Result<ExitCode> {
    check_target(args.target)?;
    let grid = Grid::new(&args.scenario, &args.grid)?;
    let scenarios = grid.scenarios()?;
    if let Some(delta) = args.delta {
        return sequential_sweep(args, &grid.axes, &scenarios, delta);
    }
    let shard = args.split.shard();
    if args.split.split() {
        scenarios.iter().try_for_each(|sc| run::check_splittable(sc))?;
    }
    if args.split.sharded() && args.out.is_none() {
        bail!("--shard {}/{}: give --out PART.json for the shard's state", shard.index + 1, shard.count);
    }
    if args.split.sharded() && args.target.is_some() {
        bail!("--target marks the points of the merged sweep: give it to `psicert merge PARTS --out-dir DIR --target EPS`");
    }
    if !args.split.sharded() && args.out.is_some() {
        bail!("--out goes with --shard (a whole sweep writes its files into --out-dir)");
    }
    // Every output is checked before any work, and they appear together at the end or not at all.
    let mut files = OutputSet::new();
    args.scenario.inputs(&mut files)?;
    let mut checkpoints = args.split.register(&mut files)?;
    let part = args.out.as_deref().map(|p| files.add("--out", p)).transpose()?;
    let ids = if part.is_none() { Some(register(&mut files, &args.out_dir, grid.axes.len())?) } else { None };
    let resume = match &args.split.resume {
        Some(path) => Some((path.display().to_string(), SweepState::read(path)?)),
        None => None,
    };
    let quiet = args.engine.quiet;
    let backend = args.engine.open(largest(&scenarios))?;
    scenarios.iter().try_for_each(|sc| backend.check(sc))?;
    let total = sweep::rollouts_left(&scenarios, shard, resume.as_ref().map(|(_, st)| st));
    if !quiet {
        note!(
            "psicert: sweep of {} points, {total} rollouts{} on backend {} ({})",
            scenarios.len(),
            if shard == Shard::WHOLE { String::new() } else { format!(" (shard {}/{})", shard.index + 1, shard.count) },
            backend.name(),
            psicert::backend::running_on(backend.as_ref())
        );
    }
    let started = std::time::Instant::now();
    let mut bar = Progress::new(total, "sweep", quiet);
    let mut progress = |n| bar.inc(n);
    // Without a checkpoint file no snapshot of the sweep is built at all.
    let checkpointing = checkpoints.active();
    let mut checkpoint = |st: &SweepState| checkpoints.write(&st.to_json());
    let hooks = sweep::SweepHooks {
        checkpoint: if checkpointing { Some(&mut checkpoint) } else { None },
        progress: Some(&mut progress),
    };
    let st =
        sweep::run_sweep(backend.as_ref(), &grid.axes, &scenarios, shard, resume, args.split.checkpoint_every, hooks)
            .map_err(super::flagged)?;
    drop(bar);
    if !quiet {
        note!("psicert: done in {:.2} s", started.elapsed().as_secs_f64());
    }
    if let Some(id) = part {
        files.write(id, st.to_json().as_bytes())?;
        let text = format!(
            "shard {}/{} of a sweep of {} points → {} (combine all shards with `psicert merge PARTS --out-dir DIR`)\n",
            shard.index + 1,
            shard.count,
            scenarios.len(),
            args.out.as_ref().expect("checked: a shard has --out").display()
        );
        files.commit(text.as_bytes())?;
        return Ok(ExitCode::SUCCESS);
    }
    let points = sweep::merge(&[("the sweep".into(), st)])?;
    write_outputs(files, ids.expect("a whole sweep registers its files"), &points, &grid.axes, args.target)
}

/// The point with the most agents: `--backend auto` picks for it, so that one backend runs
/// every point.
fn largest(scenarios: &[ValidScenario]) -> &ValidScenario {
    scenarios.iter().max_by_key(|s| s.agents).expect("a grid has at least one point")
}

/// Registers the sweep's files in `dir` (the figure only for one or two axes).
fn register(files: &mut OutputSet, dir: &Path, axes: usize) -> Result<Vec<OutputId>> {
    files.folder("--out-dir", dir)?;
    let names = if axes <= 2 { &FILES[..] } else { &FILES[..3] };
    names.iter().map(|name| Ok(files.add("--out-dir", &dir.join(name))?)).collect()
}

/// Writes the sweep's files and prints its table.
fn write_outputs(
    mut files: OutputSet,
    ids: Vec<OutputId>,
    points: &[SweepPoint],
    axes: &[Axis],
    target: Option<f64>,
) -> Result<ExitCode> {
    files.write(ids[0], report::sweep::sweep_csv(points, axes, target).as_bytes())?;
    files.write(ids[1], report::sweep::sweep_markdown(points, axes, target).as_bytes())?;
    files.write(ids[2], report::sweep::sweep_json(points, axes, target).as_bytes())?;
    let mut text = report::sweep::sweep_text(points, axes, target);
    match (figure(points, axes, target)?, ids.get(3)) {
        (Some(png), Some(&id)) => files.write(id, &png)?,
        _ => text.push_str("(no figure: figures are drawn for one or two axes)\n"),
    }
    files.commit(text.as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

/// The x positions of an axis: its values where they are all numbers, else 0, 1, 2, …
fn positions(axis: &Axis) -> (Vec<f64>, String) {
    let nums: Option<Vec<f64>> = axis.values.iter().map(|v| v.parse::<f64>().ok().filter(|x| x.is_finite())).collect();
    match nums {
        Some(x) => (x, axis.key.clone()),
        None => {
            let legend: Vec<String> = axis.values.iter().enumerate().map(|(k, v)| format!("{k} = {v}")).collect();
            ((0..axis.values.len()).map(|k| k as f64).collect(), format!("{} ({})", axis.key, legend.join(", ")))
        }
    }
}

/// One axis: the rate and the bounds against it; two: a heatmap of the pooled CP bound.
fn figure(points: &[SweepPoint], axes: &[Axis], target: Option<f64>) -> Result<Option<Vec<u8>>> {
    let prov = report::sweep::provenance(points).line();
    match axes {
        [axis] => {
            let (x, _) = positions(axis);
            let series = |name: &str, f: &dyn Fn(&SweepPoint) -> f64, c: usize| {
                Series::new(name, x.iter().zip(points).map(|(&x, p)| (x, f(p))).collect(), PALETTE[c])
            };
            let mut p_ref = series("p_ref (95% CI)", &|p| p.certificate.summary.p_ref, 5);
            p_ref.bars = x
                .iter()
                .zip(points)
                .map(|(&x, p)| (x, p.certificate.summary.p_ref_interval.0, p.certificate.summary.p_ref_interval.1))
                .collect();
            p_ref.dashed = true;
            let s = |p: &SweepPoint| p.certificate.summary.clone();
            let list = vec![
                series("p_hat (mean over groups)", &|p| s(p).p_hat, 0),
                series("Bernstein p_hat + eps_B (mean)", &|p| s(p).p_hat + s(p).eps_b, 1),
                series("Hoeffding p_hat + eps_H (mean)", &|p| s(p).p_hat + s(p).eps_h, 2),
                series("Clopper-Pearson (mean)", &|p| s(p).cp, 4),
                series("Clopper-Pearson, groups pooled", &|p| p.cp_pooled, 3),
                p_ref,
            ];
            Ok(Some(line_figure(axis, list, target, "bounds and rate", &prov)?))
        }
        [ax, ay] => {
            let legend = match target {
                Some(t) => format!(
                    "pooled Clopper-Pearson upper bound per point; framed with a check: below the target {}",
                    report::sig(t)
                ),
                None => {
                    "pooled Clopper-Pearson upper bound per point (give --target to mark the certified ones)".into()
                }
            };
            let marked = |k: usize| target.is_some_and(|t| report::sweep::certified(&points[k], t));
            Ok(Some(heatmap_figure(ax, ay, &|k| points[k].cp_pooled, &marked, &legend, &prov)?))
        }
        _ => Ok(None),
    }
}

/// `series` against the values of `axis`, with the target as a dashed line.
fn line_figure(axis: &Axis, mut series: Vec<Series>, target: Option<f64>, what: &str, prov: &str) -> Result<Vec<u8>> {
    let (x, label) = positions(axis);
    if let Some(t) = target {
        let mut line =
            Series::new(format!("target {}", report::sig(t)), x.iter().map(|&x| (x, t)).collect(), PALETTE[6]);
        line.dashed = true;
        series.push(line);
    }
    let panel = Panel {
        title: format!("{what} against {}", axis.key),
        x_label: label,
        y_label: "probability".into(),
        series,
        ..Panel::default()
    };
    Ok(plot::figure_png(&format!("sweep over {}", axis.key), &[panel], prov)?)
}

/// A heatmap of `value(k)` over two axes (point k = column · |ay| + row: the first axis runs
/// slowest), the cells where `marked(k)` framed.
fn heatmap_figure(
    ax: &Axis,
    ay: &Axis,
    value: &dyn Fn(usize) -> f64,
    marked: &dyn Fn(usize) -> bool,
    legend: &str,
    prov: &str,
) -> Result<Vec<u8>> {
    let (nx, ny) = (ax.values.len(), ay.values.len());
    let values: Vec<Vec<f64>> = (0..ny).map(|r| (0..nx).map(|c| value(c * ny + r)).collect()).collect();
    let marks: Vec<Vec<bool>> = (0..ny).map(|r| (0..nx).map(|c| marked(c * ny + r)).collect()).collect();
    let map = Heatmap {
        title: &format!("sweep over {} and {}", ax.key, ay.key),
        x: (&ax.key, &ax.values),
        y: (&ay.key, &ay.values),
        values: &values,
        marked: &marks,
        legend,
    };
    Ok(plot::heatmap_png(&map, prov)?)
}

/// `--target EPS --delta D`: the sequential procedure at every point.
fn sequential_sweep(args: &SweepArgs, axes: &[Axis], scenarios: &[ValidScenario], delta: f64) -> Result<ExitCode> {
    let target = args.target.expect("clap: --delta requires --target");
    super::check_open_unit("delta", delta)?;
    if args.max_rollouts == 0 {
        bail!("--max-rollouts 0: must be ≥ 1");
    }
    if args.split.split() || args.out.is_some() {
        bail!("--shard, --out, --checkpoint and --resume go with full certificates, not with the sequential mode (--delta)");
    }
    scenarios.iter().try_for_each(|sc| run::check_splittable(sc))?;
    let mut files = OutputSet::new();
    args.scenario.inputs(&mut files)?;
    let ids = register(&mut files, &args.out_dir, axes.len())?;
    let backend = args.engine.open(largest(scenarios))?;
    scenarios.iter().try_for_each(|sc| backend.check(sc))?;
    let quiet = args.engine.quiet;
    let started = std::time::Instant::now();
    let mut bar = Progress::new(args.max_rollouts * scenarios.len() as u64, "sweep", quiet);
    let mut points = Vec::with_capacity(scenarios.len());
    for (values, sc) in sweep::points(axes).into_iter().zip(scenarios) {
        let mut ran = 0;
        let run = run::certify_with(backend.as_ref(), sc, target, delta, args.max_rollouts, &mut |n| {
            ran += n;
            bar.inc(n)
        })?;
        // A point that decided early leaves the rest of its budget: the bar moves past it.
        bar.inc(args.max_rollouts.saturating_sub(ran));
        points.push(report::sweep::SequentialPoint { values, config: sc.scenario().clone(), run });
    }
    drop(bar);
    if !quiet {
        note!("psicert: done in {:.2} s", started.elapsed().as_secs_f64());
    }
    let prov = report::Provenance::new(backend.as_ref(), &scenarios[0]);
    files.write(ids[0], report::sweep::sequential_csv(&prov, &points, axes).as_bytes())?;
    files.write(ids[1], report::sweep::sequential_markdown(&prov, &points, axes).as_bytes())?;
    files.write(ids[2], report::sweep::sequential_json(&prov, &points, axes).as_bytes())?;
    let last = |k: usize| report::sweep::final_bounds(&points[k]);
    let certified = |k: usize| points[k].run.sequential.decision == psicert::sequential::Decision::Certified;
    let png = match axes {
        [axis] => {
            let (x, _) = positions(axis);
            let series = |name: &str, f: &dyn Fn(usize) -> f64, c: usize| {
                Series::new(name, x.iter().enumerate().map(|(k, &x)| (x, f(k))).collect(), PALETTE[c])
            };
            let list = vec![
                series("upper bound at the decision", &|k| last(k).1, 3),
                series("lower bound", &|k| last(k).0, 0),
            ];
            Some(line_figure(axis, list, Some(target), "sequential bounds", &prov.line())?)
        }
        [ax, ay] => {
            let legend =
                format!("upper bound at the decision; framed with a check: certified below {}", report::sig(target));
            Some(heatmap_figure(ax, ay, &|k| last(k).1, &certified, &legend, &prov.line())?)
        }
        _ => None,
    };
    let mut text = report::sweep::sequential_text(&prov, &points, axes);
    match (png, ids.get(3)) {
        (Some(png), Some(&id)) => files.write(id, &png)?,
        _ => text.push_str("(no figure: figures are drawn for one or two axes)\n"),
    }
    files.commit(text.as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

/// `psicert merge` of sweep shard states: the files of the whole sweep into `dir`.
pub(crate) fn merge(parts: &[PathBuf], dir: Option<&Path>, target: Option<f64>) -> Result<ExitCode> {
    check_target(target)?;
    let dir = dir.context("these are shards of a sweep: give --out-dir DIR for its files")?;
    let mut files = OutputSet::new();
    for p in parts {
        files.input("merge", p)?;
    }
    let mut states = Vec::new();
    for p in parts {
        states.push((p.display().to_string(), SweepState::read(p)?));
    }
    check_shards(&states)?;
    let axes = states[0].1.axes.clone();
    let ids = register(&mut files, dir, axes.len())?;
    let points = sweep::merge(&states)?;
    write_outputs(files, ids, &points, &axes, target)
}

/// Every shard of the sweep once, each from the same sweep.
fn check_shards(states: &[(String, SweepState)]) -> Result<()> {
    let n = states[0].1.shard.count;
    // Held by part, never by shard count.
    let mut seen: std::collections::BTreeMap<u64, &str> = std::collections::BTreeMap::new();
    for (name, st) in states {
        if st.shard.count != n {
            bail!("{name}: shard {}/{} does not belong with shard count {n}", st.shard.index + 1, st.shard.count);
        }
        if let Some(other) = seen.insert(st.shard.index, name) {
            bail!("{name}: shard {}/{n} appears twice (also in {other})", st.shard.index + 1);
        }
    }
    let present: Vec<u64> = seen.keys().copied().collect();
    if let Some((missing, k)) = Shard::missing(&present, n) {
        bail!("{missing} of the sweep {} missing", if k > 1 { "are" } else { "is" });
    }
    Ok(())
}

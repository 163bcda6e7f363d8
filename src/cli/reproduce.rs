//! `psicert reproduce` (the paper's tables, figures and files) and `psicert plot-trace`.

use super::{EngineArgs, Progress, ScenarioArgs};
use crate::files::OutputId;
use crate::files::OutputSet;
use crate::plot::{self, Panel, Series, PALETTE};
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use psicert::backend::Backend;
use psicert::experiment::{self, Table1, Table2Row, TABLE2_ROLLOUTS};
use psicert::report::{tables, Provenance};
use psicert::scenario::Scenario;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Copy, Clone, Debug, ValueEnum, PartialEq, Eq)]
pub(crate) enum Which {
    Table1,
    Table2,
    All,
}

#[derive(Args, Debug)]
pub(crate) struct ReproduceArgs {
    /// Which experiment.
    #[arg(value_enum, default_value = "all")]
    pub(crate) which: Which,
    #[command(flatten)]
    pub(crate) scenario: ScenarioArgs,
    #[command(flatten)]
    pub(crate) engine: EngineArgs,
    /// Folder for every table, figure and JSON file (created if missing).
    #[arg(long, value_name = "DIR", default_value = "reproduce")]
    pub(crate) out_dir: PathBuf,
    /// Rollouts per ψ in Table II (the paper: 100).
    #[arg(long, value_name = "N", default_value_t = TABLE2_ROLLOUTS)]
    pub(crate) rollouts: usize,
}

#[derive(Args, Debug)]
pub(crate) struct PlotTraceArgs {
    /// A trace CSV written by `psicert run --trace K FILE`.
    pub(crate) trace: PathBuf,
    /// The PNG to write (default: the trace's name with .png).
    #[arg(long, value_name = "FILE.png")]
    pub(crate) out: Option<PathBuf>,
    /// Safety distance d_s: discs of this diameter are drawn at the closest approach.
    #[arg(long, value_name = "D", default_value_t = 1.0)]
    pub(crate) d_safe: f64,
}

/// The files `reproduce` writes into `--out-dir`: registered (and checked) before any work,
/// committed together at the end.
struct Files {
    set: OutputSet,
    dir: PathBuf,
    ids: Vec<(&'static str, OutputId)>,
}

impl Files {
    fn new(dir: &Path, inputs: &ScenarioArgs, which: Which) -> Result<Self> {
        let mut set = OutputSet::new();
        inputs.inputs(&mut set)?;
        set.folder("--out-dir", dir)?;
        let mut names = Vec::new();
        if matches!(which, Which::Table1 | Which::All) {
            names.extend(TABLE1_FILES);
        }
        if matches!(which, Which::Table2 | Which::All) {
            names.extend(TABLE2_FILES);
        }
        let mut ids = Vec::new();
        for name in names {
            ids.push((name, set.add("--out-dir", &dir.join(name))?));
        }
        Ok(Self { set, dir: dir.to_path_buf(), ids })
    }

    fn put(&mut self, name: &str, bytes: &[u8]) -> Result<()> {
        let id = self.ids.iter().find(|(n, _)| *n == name).expect("registered file").1;
        Ok(self.set.write(id, bytes)?)
    }
}

/// What Table I and Table II write.
const TABLE1_FILES: [&str; 6] =
    ["table1.txt", "table1.md", "table1.csv", "table1.json", "fig_table1_bounds.png", "fig_z_distribution.png"];
const TABLE2_FILES: [&str; 5] = ["table2.txt", "table2.md", "table2.csv", "table2.json", "fig_psi_sensitivity.png"];

fn table1_figures(t: &Table1, backend: &dyn Backend, prov: &Provenance, files: &mut Files) -> Result<()> {
    let mut panels = Vec::new();
    let mut z_series = Vec::new();
    let mut theta = 0.0;
    for (k, &agents) in experiment::TABLE1_AGENTS.iter().enumerate() {
        let rows: Vec<_> = t.rows.iter().filter(|r| r.agents == agents).collect();
        let series = |label: &str, f: &dyn Fn(&psicert::certificate::Averages) -> f64, c: usize| {
            Series::new(label, rows.iter().map(|r| (r.w_bar, f(&r.summary))).collect(), PALETTE[c])
        };
        let mut p_ref = series("p_ref (95% CI)", &|s| s.p_ref, 5);
        p_ref.bars = rows.iter().map(|r| (r.w_bar, r.summary.p_ref_interval.0, r.summary.p_ref_interval.1)).collect();
        p_ref.dashed = true;
        panels.push(Panel {
            title: format!("N = {agents}: mean over groups"),
            x_label: "disturbance bound w_bar".into(),
            y_label: "probability".into(),
            series: vec![
                series("p_hat", &|s| s.p_hat, 0),
                series("Bernstein p_hat + ε_B", &|s| s.p_hat + s.eps_b, 1),
                series("Hoeffding p_hat + ε_H", &|s| s.p_hat + s.eps_h, 2),
                series("scenario ε_S (bounds P[Z < min Z], not P[event])", &|s| s.eps_s, 3),
                series("Clopper–Pearson", &|s| s.cp, 4),
                p_ref,
            ],
            ..Panel::default()
        });
        // The distribution of Z at w̄ = 0.03 (the middle row).
        if let Some(cert) = t.certificates.iter().find(|c| c.config.agents == agents && c.config.w_bar == 0.03) {
            let mut z = experiment::group_scores(backend, cert)?;
            z.sort_by(f64::total_cmp);
            let n = z.len() as f64;
            theta = cert.config.theta;
            let pts = z.iter().enumerate().map(|(i, &v)| (v, (i + 1) as f64 / n)).collect();
            z_series.push(Series::new(format!("N = {agents} ({} rollouts)", z.len()), pts, PALETTE[k]));
        }
    }
    let title = "Table I: the bounds on P[event], and ε_S, against w_bar, with the reference rate p_ref";
    files.put("fig_table1_bounds.png", &plot::figure_png(title, &panels, &prov.line())?)?;
    {
        let panel = Panel {
            title: "empirical CDF of Z_p over the groups, w_bar = 0.03".into(),
            x_label: "margin-aware score Z".into(),
            y_label: "fraction of rollouts ≤ Z".into(),
            series: z_series,
            vlines: vec![(theta, format!("θ = {theta}"))],
            steps: true,
        };
        let png = plot::figure_png("Distribution of the margin-aware score", &[panel], &prov.line())?;
        files.put("fig_z_distribution.png", &png)?;
    }
    Ok(())
}

fn table2_figure(rows: &[Table2Row], prov: &Provenance, files: &mut Files) -> Result<()> {
    let mut rate = Vec::new();
    let mut dist = Vec::new();
    for (k, &agents) in experiment::TABLE2_AGENTS.iter().enumerate() {
        let rs: Vec<_> = rows.iter().filter(|r| r.agents == agents).collect();
        let mut s = Series::new(format!("N = {agents}"), rs.iter().map(|r| (r.psi, r.rate)).collect(), PALETTE[k]);
        s.bars = rs.iter().map(|r| (r.psi, r.rate_ci.lo, r.rate_ci.hi)).collect();
        rate.push(s);
        let mut s =
            Series::new(format!("N = {agents}"), rs.iter().map(|r| (r.psi, r.mean_min_distance)).collect(), PALETTE[k]);
        s.bars = rs.iter().map(|r| (r.psi, r.mean_min_distance_ci.lo, r.mean_min_distance_ci.hi)).collect();
        dist.push(s);
    }
    let n = rows.first().map_or(0, |r| r.rollouts);
    let panels = [
        Panel {
            title: "event rate p_v (95% Clopper–Pearson)".into(),
            x_label: "ψ".into(),
            y_label: "p_v".into(),
            series: rate,
            ..Panel::default()
        },
        Panel {
            title: "mean minimum distance (95% t-interval)".into(),
            x_label: "ψ".into(),
            y_label: "min distance".into(),
            series: dist,
            ..Panel::default()
        },
    ];
    let title = format!("Table II: ψ-sensitivity, w_bar = 0.03, {n} rollouts per ψ (common random numbers)");
    files.put("fig_psi_sensitivity.png", &plot::figure_png(&title, &panels, &prov.line())?)?;
    Ok(())
}

pub(crate) fn reproduce(args: &ReproduceArgs) -> Result<ExitCode> {
    let base = args.scenario.resolve()?;
    if args.rollouts < 2 {
        bail!("--rollouts {}: must be ≥ 2", args.rollouts);
    }
    // Table II holds each ψ's rollouts whole, as a group is held.
    let most = Scenario { agents: *experiment::TABLE2_AGENTS.iter().max().unwrap_or(&3), ..base.scenario().clone() }
        .most_held();
    if args.rollouts as u64 > most {
        bail!("--rollouts {}: at most {most}: Table II scores each ψ's rollouts together, in memory", args.rollouts);
    }
    let quiet = args.engine.quiet;
    // Open (and check) the backend for the largest N of the grids.
    let backend = args.engine.open(&Scenario { agents: 3, ..base.scenario().clone() }.valid()?)?;
    let prov = Provenance::new(backend.as_ref(), &base);
    let mut files = Files::new(&args.out_dir, &args.scenario, args.which)?;
    let mut stdout = String::new();
    writeln!(stdout, "{}", prov.line())?;

    if matches!(args.which, Which::Table1 | Which::All) {
        let mut bar = Progress::new(experiment::table1_rollouts(&base), "Table I", quiet);
        let t = experiment::table1(backend.as_ref(), &base, &mut |n| bar.inc(n))?;
        drop(bar);
        let c = &base;
        let head = format!(
            "Table I — bound satisfaction: G = {} groups × P = {}, K = {}, θ = {}, δ = {}, ψ = {}, event = {:?}, normalizer = {}, p_ref from {} rollouts\n",
            c.groups, c.per_group, c.steps, c.theta, c.delta, c.psi, c.event, c.normalizer, c.reference_rollouts
        );
        let text = head.clone() + &tables::table1_text(&t);
        write!(stdout, "\n{text}")?;
        files.put("table1.txt", format!("{}\n{text}", prov.line()).as_bytes())?;
        let md = format!("### {}\n{}\n{}", head.trim(), prov.markdown(), tables::table1_markdown(&t));
        files.put("table1.md", md.as_bytes())?;
        files.put("table1.csv", (prov.csv_comment() + &tables::table1_csv(&t)).as_bytes())?;
        let json = serde_json::json!({
            "psicert_version": prov.version, "backend": prov.backend, "adapter": prov.adapter, "seed": prov.seed,
            "config": base, "rows": t.rows, "certificates": t.certificates,
        });
        files.put("table1.json", (serde_json::to_string_pretty(&json)? + "\n").as_bytes())?;
        table1_figures(&t, backend.as_ref(), &prov, &mut files)?;
    }

    if matches!(args.which, Which::Table2 | Which::All) {
        let mut bar = Progress::new(experiment::table2_rollouts(&base, args.rollouts), "Table II", quiet);
        let rows = experiment::table2(backend.as_ref(), &base, args.rollouts, &mut |n| bar.inc(n))?;
        drop(bar);
        let head = format!(
            "Table II — ψ-sensitivity: w̄ = {}, {} rollouts per ψ (indices 0…{}, the same for every ψ), θ = {}, event = {:?}\n",
            experiment::TABLE2_W_BAR,
            args.rollouts,
            args.rollouts - 1,
            base.theta,
            base.event
        );
        let text = head.clone() + &tables::table2_text(&rows);
        write!(stdout, "\n{text}")?;
        files.put("table2.txt", format!("{}\n{text}", prov.line()).as_bytes())?;
        let md = format!("### {}\n{}\n{}", head.trim(), prov.markdown(), tables::table2_markdown(&rows));
        files.put("table2.md", md.as_bytes())?;
        files.put("table2.csv", (prov.csv_comment() + &tables::table2_csv(&rows)).as_bytes())?;
        let json = serde_json::json!({
            "psicert_version": prov.version, "backend": prov.backend, "adapter": prov.adapter, "seed": prov.seed,
            "config": base, "w_bar": experiment::TABLE2_W_BAR, "rollouts_per_psi": args.rollouts,
            "confidence": experiment::CONFIDENCE, "rows": rows,
        });
        files.put("table2.json", (serde_json::to_string_pretty(&json)? + "\n").as_bytes())?;
        table2_figure(&rows, &prov, &mut files)?;
    }

    writeln!(stdout, "\nwrote:")?;
    for (name, _) in &files.ids {
        writeln!(stdout, "  {}", files.dir.join(name).display())?;
    }
    files.set.commit(stdout.as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

pub(crate) fn plot_trace(args: &PlotTraceArgs) -> Result<ExitCode> {
    let most = psicert::scenario::F32_SAMPLED_RANGE.1;
    if !(args.d_safe.is_finite() && args.d_safe > 0.0 && args.d_safe <= most) {
        bail!(
            "--d-safe {}: must be > 0 and at most {most:e} (a window of that size still holds the trace)",
            psicert::scenario::Num(args.d_safe)
        );
    }
    let text = std::fs::read_to_string(&args.trace).with_context(|| format!("reading {}", args.trace.display()))?;
    let rollouts = plot::parse_trace(&text).map_err(|e| anyhow::anyhow!("{}: {e}", args.trace.display()))?;
    let provenance: Vec<&str> =
        text.lines().take_while(|l| l.starts_with('#')).map(|l| l.trim_start_matches("# ")).collect();
    let title = format!("{} rollout(s) from {}", rollouts.len().min(6), args.trace.display());
    // A scene's trace records its arena, obstacles and radii in its config line: drawn too.
    let scene = provenance
        .iter()
        .find_map(|l| l.strip_prefix("config: "))
        .and_then(|c| c.split("; ").collect::<Vec<_>>().join("\n").parse::<toml::Table>().ok())
        .and_then(|t| {
            let mut sc = Scenario::default();
            sc.apply_table(&t).ok().map(|_| sc)
        })
        .filter(Scenario::has_scene);
    let png = plot::trace_png(&rollouts, args.d_safe, scene.as_ref(), &title, &provenance.join("\n"))?;
    let out = args.out.clone().unwrap_or_else(|| args.trace.with_extension("png"));
    let mut files = OutputSet::new();
    files.input("plot-trace", &args.trace)?;
    let id = files.add("--out", &out)?;
    files.write(id, &png)?;
    files.commit(format!("wrote {}\n", out.display()).as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

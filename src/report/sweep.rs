//! The outputs of a sweep (docs/design.md §11): one row per point — the grid's values, then the
//! point's numbers — as CSV, Markdown and text, and every certificate as JSON; each with the
//! provenance of the first point (the adapters of every point agree, or are all listed).

use super::{bound_text, short, sig, Provenance};
use crate::sweep::{Axis, SweepPoint, PAIRED_CONFIDENCE};

/// The provenance of a sweep: the first point's certificate (its config the base's) and the grid.
pub fn provenance(points: &[SweepPoint]) -> Provenance {
    let c = &points[0].certificate;
    Provenance {
        version: c.psicert_version,
        backend: c.backend.clone(),
        adapter: crate::certificate::merged_adapters(points.iter().map(|p| p.certificate.adapter.as_str())),
        seed: c.seed,
        config: c.config.to_toml().lines().collect::<Vec<_>>().join("; "),
    }
}

/// `key = v1, v2; …`: the grid in one line.
pub(crate) fn grid_line(axes: &[Axis]) -> String {
    axes.iter().map(|a| format!("{} = {}", a.key, a.values.join(", "))).collect::<Vec<_>>().join("; ")
}

/// Names of the number columns, after one column per axis.
const COLUMNS: [&str; 14] = [
    "p_hat",
    "eps_b",
    "eps_h",
    "eps_s",
    "cp",
    "cp_pooled",
    "p_ref",
    "p_ref_lo",
    "p_ref_hi",
    "diff",
    "diff_lo",
    "diff_hi",
    "events",
    "solver_failures",
];

fn numbers(p: &SweepPoint) -> [String; 14] {
    let s = &p.certificate.summary;
    let (lo, hi) = p.difference_interval;
    let events: u64 = p.certificate.outcomes.iter().map(|o| o.events * o.groups).sum();
    [
        sig(s.p_hat),
        sig(s.eps_b),
        sig(s.eps_h),
        sig(s.eps_s),
        sig(s.cp),
        sig(p.cp_pooled),
        sig(s.p_ref),
        sig(s.p_ref_interval.0),
        sig(s.p_ref_interval.1),
        sig(p.difference),
        sig(lo),
        sig(hi),
        events.to_string(),
        p.certificate.counts.solver_failures.to_string(),
    ]
}

/// Whether a point is certified below `target`: its pooled Clopper–Pearson bound is.
pub fn certified(p: &SweepPoint, target: f64) -> bool {
    p.cp_pooled < target
}

/// `sweep.csv`: `#` provenance lines, the header, one row per point.
pub fn sweep_csv(points: &[SweepPoint], axes: &[Axis], target: Option<f64>) -> String {
    let prov = provenance(points);
    let mut out = prov.csv_comment();
    out.push_str(&format!("# grid: {}\n", grid_line(axes)));
    out.push_str(&format!(
        "# diff = p_ref(point) - p_ref(point 1), paired over the same reference rollouts, {}% interval\n",
        PAIRED_CONFIDENCE * 100.0
    ));
    let mut head: Vec<String> = axes.iter().map(|a| a.key.clone()).collect();
    head.extend(COLUMNS.iter().map(|c| c.to_string()));
    if let Some(t) = target {
        head.push(format!("certified_below_{}", sig(t)));
    }
    out.push_str(&head.join(","));
    out.push('\n');
    for p in points {
        let mut row: Vec<String> = p.values.iter().map(|(_, v)| v.clone()).collect();
        row.extend(numbers(p));
        if let Some(t) = target {
            row.push(certified(p, t).to_string());
        }
        out.push_str(&row.join(","));
        out.push('\n');
    }
    out
}

/// The rows for people: the grid's values, the pooled CP bound, p_ref with its interval, the
/// paired difference with its interval, failures; `[ok]` where certified below `target`.
fn person_rows(points: &[SweepPoint], axes: &[Axis], target: Option<f64>) -> (Vec<String>, Vec<Vec<String>>) {
    let mut head: Vec<String> = axes.iter().map(|a| a.key.clone()).collect();
    head.extend(["p̂", "CP (mean)", "CP pooled", "p_ref (95% CI)", "p_ref − base (95% CI)", "fails"].map(String::from));
    if let Some(t) = target {
        head.push(format!("< {}", sig(t)));
    }
    let rows = points
        .iter()
        .map(|p| {
            let s = &p.certificate.summary;
            let (lo, hi) = p.difference_interval;
            let mut row: Vec<String> = p.values.iter().map(|(_, v)| v.clone()).collect();
            row.push(short(s.p_hat, 4));
            row.push(bound_text(s.cp, 4, false, true));
            row.push(bound_text(p.cp_pooled, 4, false, true));
            row.push(format!(
                "{} [{}, {}]",
                short(s.p_ref, 4),
                bound_text(s.p_ref_interval.0, 4, false, false),
                bound_text(s.p_ref_interval.1, 4, false, true)
            ));
            row.push(format!(
                "{:+.4} [{}, {}]",
                p.difference,
                bound_text(lo, 4, false, false),
                bound_text(hi, 4, false, true)
            ));
            row.push(p.certificate.counts.solver_failures.to_string());
            if let Some(t) = target {
                row.push(if certified(p, t) { "yes".into() } else { "no".into() });
            }
            row
        })
        .collect();
    (head, rows)
}

/// `sweep.md`: the provenance, the grid and the table.
pub fn sweep_markdown(points: &[SweepPoint], axes: &[Axis], target: Option<f64>) -> String {
    let (head, rows) = person_rows(points, axes, target);
    let note = "point 1 is the base of the paired differences";
    markdown(&provenance(points), axes, note, &head, &rows)
}

/// The table `psicert sweep` prints.
pub fn sweep_text(points: &[SweepPoint], axes: &[Axis], target: Option<f64>) -> String {
    let (head, rows) = person_rows(points, axes, target);
    text(&provenance(points), axes, &head, &rows)
}

fn markdown(prov: &Provenance, axes: &[Axis], note: &str, head: &[String], rows: &[Vec<String>]) -> String {
    let mut out = prov.markdown();
    out.push_str(&format!("\nGrid: `{}`; {note}.\n\n", grid_line(axes)));
    out.push_str(&format!("| {} |\n", head.join(" | ")));
    out.push_str(&format!("|{}\n", "---|".repeat(head.len())));
    for r in rows {
        out.push_str(&format!("| {} |\n", r.join(" | ")));
    }
    out
}

fn text(prov: &Provenance, axes: &[Axis], head: &[String], rows: &[Vec<String>]) -> String {
    let width =
        |k: usize| rows.iter().map(|r| r[k].chars().count()).chain([head[k].chars().count()]).max().unwrap_or(0);
    let widths: Vec<usize> = (0..head.len()).map(width).collect();
    let line = |cells: &[String]| {
        let parts: Vec<String> =
            cells.iter().zip(&widths).map(|(c, &w)| format!("{}{c}", " ".repeat(w - c.chars().count()))).collect();
        parts.join("  ").trim_end().to_string() + "\n"
    };
    let mut out = format!("{}\ngrid: {}\n", prov.line(), grid_line(axes));
    out.push_str(&line(head));
    for r in rows {
        out.push_str(&line(r));
    }
    out
}

/// `sweep.json`: the provenance, the grid, and every point with its certificate.
pub fn sweep_json(points: &[SweepPoint], axes: &[Axis], target: Option<f64>) -> String {
    let extra = serde_json::json!({ "paired_confidence": PAIRED_CONFIDENCE, "target": target });
    json(&provenance(points), axes, &points[0].certificate.config, extra, points)
}

/// The JSON of a sweep: provenance, grid and base config, then `extra`'s fields, then `points`.
fn json(
    prov: &Provenance,
    axes: &[Axis],
    base: &crate::scenario::Scenario,
    extra: serde_json::Value,
    points: &(impl serde::Serialize + ?Sized),
) -> String {
    let mut map = serde_json::json!({
        "psicert_version": prov.version,
        "backend": prov.backend,
        "adapter": prov.adapter,
        "seed": prov.seed,
        "grid": axes,
        "base_config": base,
    });
    if let (Some(m), serde_json::Value::Object(e)) = (map.as_object_mut(), extra) {
        m.extend(e);
        m.insert("points".into(), serde_json::to_value(points).expect("a sweep serialises"));
    }
    serde_json::to_string_pretty(&map).expect("a sweep serialises") + "\n"
}

/// One point of a sequential sweep (`psicert sweep --target EPS --delta D`): `certify` there.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SequentialPoint {
    /// The (key, value) of every axis.
    pub values: Vec<(String, String)>,
    /// Every config key of the point.
    pub config: crate::scenario::Scenario,
    /// The sequential record, its counts (the decision's rollouts and the calibration batch
    /// apart) and the normaliser values.
    #[serde(flatten)]
    pub run: crate::run::SequentialRun,
}

/// The (lower, upper) bounds of a sequential point's final look (its deciding one).
pub fn final_bounds(p: &SequentialPoint) -> (f64, f64) {
    p.run.sequential.looks.last().map_or((0.0, 1.0), |l| (l.lower, l.upper))
}

/// `sweep.csv` of a sequential sweep.
pub fn sequential_csv(prov: &Provenance, points: &[SequentialPoint], axes: &[Axis]) -> String {
    let mut out = prov.csv_comment();
    out.push_str(&format!("# grid: {}\n", grid_line(axes)));
    let s = &points[0].run.sequential;
    out.push_str(&format!(
        "# sequential certify per point: target {}, delta {}, budget {} rollouts\n",
        sig(s.target),
        sig(s.delta),
        s.max_rollouts
    ));
    let mut head: Vec<String> = axes.iter().map(|a| a.key.clone()).collect();
    head.extend(["decision", "rollouts", "events", "lower", "upper", "solver_failures"].map(String::from));
    out.push_str(&head.join(","));
    out.push('\n');
    for p in points {
        out.push_str(&sequential_cells(p, &|x, _| sig(x)).join(","));
        out.push('\n');
    }
    out
}

/// A sequential point's row: the axes' values, the decision, rollouts, events, the final lower
/// and upper bounds (`bound(x, up)`), failures.
fn sequential_cells(p: &SequentialPoint, bound: &dyn Fn(f64, bool) -> String) -> Vec<String> {
    let (lo, hi) = final_bounds(p);
    let mut row: Vec<String> = p.values.iter().map(|(_, v)| v.clone()).collect();
    row.extend([
        format!("{:?}", p.run.sequential.decision).to_lowercase(),
        p.run.sequential.rollouts_used.to_string(),
        p.run.sequential.events.to_string(),
        bound(lo, false),
        bound(hi, true),
        p.run.counts.solver_failures.to_string(),
    ]);
    row
}

fn sequential_rows(points: &[SequentialPoint], axes: &[Axis]) -> (Vec<String>, Vec<Vec<String>>) {
    let mut head: Vec<String> = axes.iter().map(|a| a.key.clone()).collect();
    head.extend(["decision", "rollouts", "events", "lower", "upper", "fails"].map(String::from));
    let rows = points.iter().map(|p| sequential_cells(p, &|x, up| bound_text(x, 3, true, up))).collect();
    (head, rows)
}

/// `sweep.md` of a sequential sweep.
pub fn sequential_markdown(prov: &Provenance, points: &[SequentialPoint], axes: &[Axis]) -> String {
    let (head, rows) = sequential_rows(points, axes);
    let s = &points[0].run.sequential;
    let note = format!("each point certified sequentially: target {}, delta {}", sig(s.target), sig(s.delta));
    markdown(prov, axes, &note, &head, &rows)
}

/// The table a sequential sweep prints.
pub fn sequential_text(prov: &Provenance, points: &[SequentialPoint], axes: &[Axis]) -> String {
    let (head, rows) = sequential_rows(points, axes);
    text(prov, axes, &head, &rows)
}

/// `sweep.json` of a sequential sweep.
pub fn sequential_json(prov: &Provenance, points: &[SequentialPoint], axes: &[Axis]) -> String {
    json(prov, axes, &points[0].config, serde_json::json!({}), &points)
}

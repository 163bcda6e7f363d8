//! Tables I and II as the paper lays them out (text), and as Markdown and CSV.

use crate::certificate::Averages;
use crate::experiment::{Table1, Table2Row};
use std::fmt::Write as _;

fn agents_title(n: usize) -> String {
    match n {
        2 => "Two Agents".into(),
        3 => "Three Agents".into(),
        n => format!("{n} Agents"),
    }
}

/// Table I's columns: the paper's (w̄ … S_sat), then psicert's.
pub(crate) const TABLE1_COLUMNS: [&str; 12] =
    ["w̄", "p̂", "ε_B", "ε_H", "ε_S", "B_sat", "H_sat", "S_sat", "CP", "CP_sat", "p_ref (95% CI)", "fails"];
/// Text widths of those columns.
const WIDTHS: [usize; 12] = [5, 6, 6, 6, 6, 6, 6, 6, 7, 6, 28, 6];

/// The formatted cells of one Table I row (`fails`: solver-failure steps).
pub(crate) fn table1_cells(s: &Averages, fails: u64) -> [String; 12] {
    [
        super::short(s.w_bar, 2),
        format!("{:.3}", s.p_hat),
        format!("{:.3}", s.eps_b),
        format!("{:.3}", s.eps_h),
        format!("{:.3}", s.eps_s),
        format!("{:.2}", s.b_sat),
        format!("{:.2}", s.h_sat),
        format!("{:.2}", s.s_sat),
        super::bound_text(s.cp, 4, false, true),
        format!("{:.2}", s.cp_sat),
        format!(
            "{:.5} [{}, {}]",
            s.p_ref,
            super::bound_text(s.p_ref_interval.0, 5, false, false),
            super::bound_text(s.p_ref_interval.1, 5, false, true)
        ),
        fails.to_string(),
    ]
}

/// One line of right-aligned cells in the text layout.
pub(crate) fn text_line(cells: &[impl AsRef<str>]) -> String {
    let mut line = String::new();
    for (k, (c, w)) in cells.iter().zip(WIDTHS).enumerate() {
        line.push_str(if k == 8 {
            " | "
        } else if k > 0 {
            " "
        } else {
            ""
        });
        let _ = write!(line, "{:>w$}", c.as_ref());
    }
    line
}

/// The rows in blocks of equal N (rows come sorted by N): `head` writes a block's heading at
/// its first row, `row` every row. One grouping for every table writer.
fn blocks<R>(
    rows: &[R],
    agents: impl Fn(&R) -> usize,
    mut head: impl FnMut(&mut String, &R),
    mut row: impl FnMut(&mut String, &R),
) -> String {
    let mut out = String::new();
    let mut last = 0;
    for r in rows {
        if agents(r) != last {
            last = agents(r);
            head(&mut out, r);
        }
        row(&mut out, r);
    }
    out
}

/// Table I: one block per N, the paper's columns then psicert's (CP, CP_sat, p_ref, counts).
pub fn table1_text(t: &Table1) -> String {
    blocks(
        &t.rows,
        |r| r.agents,
        |out, r| {
            let _ = writeln!(out, "{}", agents_title(r.agents));
            let _ = writeln!(out, "{}", text_line(&TABLE1_COLUMNS));
        },
        |out, r| {
            let _ = writeln!(out, "{}", text_line(&table1_cells(&r.summary, r.counts.solver_failures)));
        },
    )
}

/// Table I as Markdown, one block per N.
pub fn table1_markdown(t: &Table1) -> String {
    blocks(
        &t.rows,
        |r| r.agents,
        |out, r| {
            let _ = writeln!(out, "\n**{}**\n", agents_title(r.agents));
            let _ = writeln!(out, "| {} |", TABLE1_COLUMNS.join(" | "));
            let _ = writeln!(out, "|{}", "---|".repeat(TABLE1_COLUMNS.len()));
        },
        |out, r| {
            let _ = writeln!(out, "| {} |", table1_cells(&r.summary, r.counts.solver_failures).join(" | "));
        },
    )
}

/// Table I's CSV header.
pub const TABLE1_CSV_HEADER: &str = "agents,w_bar,p_hat,eps_b,eps_h,eps_s,b_sat,h_sat,s_sat,cp,cp_sat,plugin,p_ref,p_ref_lo,p_ref_hi,rollouts,solver_failures,nonfinite,init_failed,rerun_f64";

/// Table I as CSV.
pub fn table1_csv(t: &Table1) -> String {
    let mut out = format!("{TABLE1_CSV_HEADER}\n");
    for r in &t.rows {
        let s = &r.summary;
        let _ = writeln!(
            out,
            "{},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{},{},{},{},{}",
            r.agents,
            r.w_bar,
            s.p_hat,
            s.eps_b,
            s.eps_h,
            s.eps_s,
            s.b_sat,
            s.h_sat,
            s.s_sat,
            s.cp,
            s.cp_sat,
            s.plugin,
            s.p_ref,
            s.p_ref_interval.0,
            s.p_ref_interval.1,
            r.counts.rollouts,
            r.counts.solver_failures,
            r.counts.nonfinite,
            r.counts.init_failed,
            r.counts.rerun_f64
        );
    }
    out
}

fn mark(supported: bool) -> &'static str {
    if supported {
        "*"
    } else {
        " "
    }
}

/// Table II: the paper's columns (ψ, p̂_v, min dist) with intervals, and the paired difference
/// against ψ = 0; `*` marks a difference whose 95% interval excludes 0.
pub fn table2_text(rows: &[Table2Row]) -> String {
    let head = |out: &mut String, r: &Table2Row| {
        let _ = writeln!(out, "{} ({} rollouts per ψ, the same for every ψ)", agents_title(r.agents), r.rollouts);
        let _ = writeln!(
            out,
            "{:>4} {:>6} {:>17} {:>9} {:>19} {:>8} | {:>24} {:>24}",
            "ψ", "p̂_v", "95% CI", "min dist", "95% CI", "smallest", "Δp̂_v vs ψ=0 [95% CI]", "Δdist vs ψ=0 [95% CI]"
        );
    };
    let mut out = blocks(
        rows,
        |r| r.agents,
        head,
        |out, r| {
            let _ = writeln!(
            out,
            "{:>4} {:>6.3} [{:>6.3}, {:>6.3}] {:>9.3} [{:>7.3}, {:>7.3}] {:>8.3} | {:>+6.3} [{:>+6.3}, {:>+6.3}]{} {:>+6.3} [{:>+6.3}, {:>+6.3}]{}",
            r.psi,
            r.rate,
            r.rate_ci.lo,
            r.rate_ci.hi,
            r.mean_min_distance,
            r.mean_min_distance_ci.lo,
            r.mean_min_distance_ci.hi,
            r.smallest_min_distance,
            r.rate_diff,
            r.rate_diff_ci.lo,
            r.rate_diff_ci.hi,
            mark(r.rate_diff_supported),
            r.distance_diff,
            r.distance_diff_ci.lo,
            r.distance_diff_ci.hi,
            mark(r.distance_diff_supported)
        );
        },
    );
    out.push_str("* the 95% interval of the paired difference excludes 0\n");
    out
}

/// Table II as Markdown.
pub fn table2_markdown(rows: &[Table2Row]) -> String {
    let head = |out: &mut String, r: &Table2Row| {
        let _ = writeln!(out, "\n**{}** ({} rollouts per ψ)\n", agents_title(r.agents), r.rollouts);
        let _ = writeln!(out, "| ψ | p̂_v [95% CI] | min dist, mean [95% CI] | smallest | Δp̂_v vs ψ = 0 [95% CI] | Δ min dist vs ψ = 0 [95% CI] |");
        let _ = writeln!(out, "|---|---|---|---|---|---|");
    };
    let mut out = blocks(
        rows,
        |r| r.agents,
        head,
        |out, r| {
            let _ = writeln!(
            out,
            "| {} | {:.3} [{:.3}, {:.3}] | {:.3} [{:.3}, {:.3}] | {:.3} | {:+.3} [{:+.3}, {:+.3}]{} | {:+.3} [{:+.3}, {:+.3}]{} |",
            r.psi,
            r.rate,
            r.rate_ci.lo,
            r.rate_ci.hi,
            r.mean_min_distance,
            r.mean_min_distance_ci.lo,
            r.mean_min_distance_ci.hi,
            r.smallest_min_distance,
            r.rate_diff,
            r.rate_diff_ci.lo,
            r.rate_diff_ci.hi,
            if r.rate_diff_supported { " *" } else { "" },
            r.distance_diff,
            r.distance_diff_ci.lo,
            r.distance_diff_ci.hi,
            if r.distance_diff_supported { " *" } else { "" }
        );
        },
    );
    out.push_str("\n\\* the 95% interval of the paired difference excludes 0.\n");
    out
}

/// Table II's CSV header.
pub const TABLE2_CSV_HEADER: &str = "agents,psi,rollouts,events,rate,rate_lo,rate_hi,mean_min_distance,mean_min_distance_lo,mean_min_distance_hi,smallest_min_distance,rate_diff,rate_diff_lo,rate_diff_hi,rate_diff_supported,distance_diff,distance_diff_lo,distance_diff_hi,distance_diff_supported";

/// Table II as CSV.
pub fn table2_csv(rows: &[Table2Row]) -> String {
    let mut out = format!("{TABLE2_CSV_HEADER}\n");
    for r in rows {
        let _ = writeln!(
            out,
            "{},{:?},{},{},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{},{:?},{:?},{:?},{}",
            r.agents,
            r.psi,
            r.rollouts,
            r.events,
            r.rate,
            r.rate_ci.lo,
            r.rate_ci.hi,
            r.mean_min_distance,
            r.mean_min_distance_ci.lo,
            r.mean_min_distance_ci.hi,
            r.smallest_min_distance,
            r.rate_diff,
            r.rate_diff_ci.lo,
            r.rate_diff_ci.hi,
            u8::from(r.rate_diff_supported),
            r.distance_diff,
            r.distance_diff_ci.lo,
            r.distance_diff_ci.hi,
            u8::from(r.distance_diff_supported)
        );
    }
    out
}

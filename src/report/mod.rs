//! Exporters: the Table I text table, the JSON certificate, per-rollout and trajectory CSV;
//! `tables` for the paper's Tables I and II, `plot` for the figures.
//! Every file is written atomically (temp file in the same folder, fsync, rename), so an
//! interrupted run leaves either the old file or the new one, never half of one.

pub mod sweep;
pub mod tables;

use crate::certificate::Certificate;
use crate::dynamics::{RolloutSummary, StepView};
use crate::scenario::Scenario;
use std::fmt::Write as _;

/// What made an output: recorded in every file psicert writes (JSON fields, `#` lines at the
/// top of CSV files, a paragraph in Markdown, a text chunk in PNG).
#[derive(Clone, Debug, PartialEq)]
pub struct Provenance {
    /// The psicert version.
    pub version: &'static str,
    /// The backend's name.
    pub backend: String,
    /// What ran it.
    pub adapter: String,
    /// The seed.
    pub seed: u64,
    /// Every config key, `key = value; …`.
    pub config: String,
}

impl Provenance {
    /// The provenance of a run of `sc` on `backend`.
    pub fn new(backend: &dyn crate::backend::Backend, sc: &Scenario) -> Self {
        Self {
            version: env!("CARGO_PKG_VERSION"),
            backend: backend.name().into(),
            adapter: backend.adapter(),
            seed: sc.seed,
            config: sc.to_toml().lines().filter(|l| !l.is_empty()).collect::<Vec<_>>().join("; "),
        }
    }

    /// One line: version, backend, adapter, seed.
    pub fn line(&self) -> String {
        format!("psicert {} · backend {} · adapter {} · seed {}", self.version, self.backend, self.adapter, self.seed)
    }

    /// Two `#` lines for the top of a CSV file (read with e.g. pandas' `comment='#'`).
    pub fn csv_comment(&self) -> String {
        format!(
            "# {}
# config: {}
",
            self.line(),
            self.config
        )
    }

    /// A Markdown line.
    pub fn markdown(&self) -> String {
        format!("_Made by {}._ Config: `{}`\n", self.line(), self.config)
    }
}

/// A number for a person: shortest round-trip digits, in scientific form outside [1e-4, 1e6)
/// (Rust's `{}` would print 1e-300 with three hundred digits).
pub fn sig(x: f64) -> String {
    if x == 0.0 || !x.is_finite() || (1e-4..1e6).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// `x` with `decimals` digits after the point, or in scientific form where that would print
/// too many digits or none that are not zero (a column stays narrow for w̄ = 1e300 or 1e-9).
pub(crate) fn short(x: f64, decimals: usize) -> String {
    let tiny = 0.5 * 10f64.powi(-(decimals as i32));
    if x == 0.0 || !x.is_finite() || (tiny..1e6).contains(&x.abs()) {
        format!("{x:.decimals$}")
    } else {
        format!("{x:.decimals$e}")
    }
}

/// `x` with `decimals` digits after the point (in scientific form when `sci`), rounded away
/// from the side a bound must not err to: up for an upper bound, down for a lower one, so a
/// printed bound is never tighter than the computed one.
pub fn bound_text(x: f64, decimals: usize, sci: bool, up: bool) -> String {
    let fmt = |v: f64| if sci { format!("{v:.decimals$e}") } else { format!("{v:.decimals$}") };
    let text = fmt(x);
    let shown: f64 = text.parse().unwrap_or(x);
    if !x.is_finite() || shown == x || (shown > x) == up {
        return text;
    }
    let exponent = if sci && x != 0.0 { x.abs().log10().floor() as i32 } else { 0 };
    let step = 10f64.powi(exponent - decimals as i32);
    fmt(if up { shown + step } else { shown - step })
}

/// The certificate as pretty JSON.
pub fn certificate_json(cert: &Certificate) -> String {
    serde_json::to_string_pretty(cert).expect("a certificate serialises") + "\n"
}

/// A scene in a line: its barriers and what shapes them.
pub fn scene_line(c: &Scenario) -> String {
    let axes: Vec<&str> = c.arena.axes().map(|(k, _, _)| crate::scenario::AXIS_NAMES[k]).collect();
    let mut parts = vec![format!("{} barriers ({} pairs", c.barriers(), c.pairs())];
    if !c.obstacle.is_empty() {
        parts.push(format!("{} obstacle(s)", c.obstacle.len()));
    }
    if !axes.is_empty() {
        parts.push(format!("walls on {}", axes.join(", ")));
    }
    let mut line = parts.join(", ") + ")";
    line.push_str(&format!("; class-K {}", format!("{:?}", c.class_k).to_lowercase()));
    if let Some(a) = c.wall_gain {
        line.push_str(&format!(", wall gain {}", sig(a)));
    }
    match c.init {
        crate::scenario::Init::Listed => line.push_str(&format!("; listed agents, jitter {}", sig(c.jitter))),
        crate::scenario::Init::Arena => line.push_str("; starts uniform in the arena"),
        _ => {}
    }
    line
}

/// The run's statistics in the paper's Table I layout, plus CP, CP_sat and p_ref.
pub fn table(cert: &Certificate) -> String {
    let s = &cert.summary;
    let c = &cert.config;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "psicert {} · backend {} · {} · seed {}",
        cert.psicert_version, cert.backend, cert.adapter, cert.seed
    );
    let _ = writeln!(
        out,
        "N = {}, n = {}, K = {}, dt = {}, psi = {}, G = {} groups × P = {}, theta = {}, delta = {}, event = {:?}, normalizer = {}",
        c.agents,
        c.dim,
        c.steps,
        sig(c.dt),
        sig(c.psi),
        c.groups,
        c.per_group,
        sig(c.theta),
        sig(c.delta),
        c.event,
        c.normalizer
    );
    if c.has_scene() {
        let _ = writeln!(out, "scene: {}", scene_line(c));
    }
    let _ = writeln!(out, "{}", tables::text_line(&tables::TABLE1_COLUMNS));
    let _ = writeln!(out, "{}", tables::text_line(&tables::table1_cells(s, cert.counts.solver_failures)));
    let _ = writeln!(
        out,
        "plug-in Theorem 2 bound (violation event h̃ < 0): mean {:.4}{}",
        s.plugin,
        s.plugin_sat.map(|v| format!(", sat {v:.2}")).unwrap_or_default()
    );
    if let Some(r) = &cert.replay_check {
        let _ = writeln!(
            out,
            "replay check (f64 vs f32): {} of {} replayed rollouts labelled differently, disagreement rate ≤ {}{}; largest margin difference {:.2e}; {} near-threshold rollouts re-simulated in f64",
            r.disagreements,
            r.sample,
            bound_text(r.disagreement_upper, 3, true, true),
            if r.strict { " (added to B, H, CP and ε_S; not to the plug-in line or p_ref)" } else { "" },
            r.max_margin_difference,
            cert.counts.refined_f64
        );
        if r.exceeds_band() {
            let _ = writeln!(
                out,
                "WARNING: the largest margin difference {:.2e} exceeds the band {:.0e} that the f64 re-simulation \
                 assumed: labels outside it may differ from the f64 system's; --replay-check strict adds the \
                 disagreement bound to the PAC bounds, --backend cpu needs none",
                r.max_margin_difference, r.band
            );
        }
    }
    let k = &cert.counts;
    let _ = writeln!(
        out,
        "rollouts {} (groups {}, reference {}{}); {}",
        k.rollouts,
        c.groups * c.per_group,
        cert.reference.rollouts,
        if cert.normalizer_values.is_empty() || !matches!(c.normalizer, crate::scenario::Normalizer::Calibrated) {
            String::new()
        } else {
            format!(", calibration {}", c.calibration_rollouts)
        },
        failures(k)
    );
    out
}

/// The failure counts of a set of rollouts, each rollout with one an event (docs/design.md §3),
/// and the f32 rollouts run again in f64 where there were any.
fn failures(k: &crate::score::Counts) -> String {
    let mut text = format!(
        "solver failures {} steps in {} rollouts; non-finite {}; init failed {}",
        k.solver_failures, k.rollouts_with_solver_failures, k.nonfinite, k.init_failed
    );
    if k.rerun_f64 > 0 {
        let _ = write!(text, "; f32 rollouts run again in f64 {}", k.rerun_f64);
    }
    text
}

/// The failure counts of the rollouts `certify` decided on, and of its calibration batch (not
/// part of the decision) when it ran one: each scope on a line of its own.
pub fn sequential_failures(decided: &crate::score::Counts, calibration: &crate::score::Counts) -> String {
    let mut out = format!(
        "in the {} rollouts decided on: {} (each such rollout an event)\n",
        decided.rollouts,
        failures(decided)
    );
    if calibration.rollouts > 0 {
        let _ = writeln!(
            out,
            "in the calibration batch of {} rollouts (not part of the decision): {}",
            calibration.rollouts,
            failures(calibration)
        );
    }
    out
}

/// The per-rollout CSV header (docs/design.md §8): per barrier hmin and hmax (a pair i-j as
/// `hmin_i_j`, a scene's `hmin_0_o1`, `hmin_0_x_lo`), and a scene's `min_clearance`.
pub fn rollouts_csv_header(sc: &Scenario) -> String {
    let mut h = String::from("rollout,group");
    for b in sc.barrier_list() {
        let n = b.name().replace('-', "_");
        let _ = write!(h, ",hmin_{n},hmax_{n}");
    }
    h.push_str(",min_distance,violated,collided,solver_failures,nonfinite,init_failed,z");
    h.push_str(if sc.has_scene() { ",min_clearance\n" } else { "\n" });
    h
}

/// Appends one group's rows; floats use `{:?}`, which round-trips.
pub fn rollouts_csv_rows(out: &mut String, sc: &Scenario, group: usize, batch: &[RolloutSummary], z: &[f64]) {
    let scene = sc.has_scene();
    for (s, z) in batch.iter().zip(z) {
        let _ = write!(out, "{},{}", s.index, group);
        for p in &s.pairs {
            let _ = write!(out, ",{:?},{:?}", p.hmin, p.hmax);
        }
        let _ = write!(
            out,
            ",{:?},{},{},{},{},{},{:?}",
            s.min_distance,
            u8::from(s.violated),
            u8::from(s.collided),
            s.solver_failures,
            u8::from(s.nonfinite),
            u8::from(s.init_failed),
            z
        );
        if scene {
            let _ = write!(out, ",{:?}", s.min_clearance);
        }
        out.push('\n');
    }
}

/// The per-group CSV header (`--groups-csv`): a row's fields as the certificate names them, less
/// the satisfaction flags (p_ref is known only at the end; compare with the certificate's).
pub const GROUPS_CSV_HEADER: &str = "group,events,p_hat,variance,eps_b,bound_b,eps_h,bound_h,support,eps_s,cp,plugin,plugin_h_min,plugin_sigma2,plugin_c,z_min,rollouts,solver_failures,rollouts_with_solver_failures,nonfinite,init_failed,rerun_f64\n";

/// One group's row of the per-group CSV; floats use `{:?}`, which round-trips.
pub fn groups_csv_row(r: &crate::certificate::GroupRow) -> String {
    let c = &r.counts;
    format!(
        "{},{},{:?},{:?},{:?},{:?},{:?},{:?},{},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{},{},{},{},{},{}\n",
        r.group,
        r.events,
        r.p_hat,
        r.variance,
        r.eps_b,
        r.bound_b,
        r.eps_h,
        r.bound_h,
        r.support,
        r.eps_s,
        r.cp,
        r.plugin,
        r.plugin_h_min,
        r.plugin_sigma2,
        r.plugin_c,
        r.z_min,
        c.rollouts,
        c.solver_failures,
        c.rollouts_with_solver_failures,
        c.nonfinite,
        c.init_failed,
        c.rerun_f64
    )
}

/// The trajectory CSV header (docs/design.md §8).
pub fn trace_header(dim: usize) -> String {
    let cols = |p: &str| (0..dim).map(|d| format!("{p}{d}")).collect::<Vec<_>>().join(",");
    format!("rollout,step,agent,{},{},{}\n", cols("x"), cols("u"), cols("unom"))
}

/// Appends the rows of one step of rollout `rollout` (u empty at the final state).
pub fn trace_rows(out: &mut String, rollout: u64, dim: usize, view: &StepView) {
    for (i, x) in view.x.iter().enumerate() {
        let _ = write!(out, "{rollout},{},{i}", view.step);
        for v in &x.to_array()[..dim] {
            let _ = write!(out, ",{v:?}");
        }
        for vecs in [view.u, view.u_nom] {
            for d in 0..dim {
                match vecs {
                    Some(u) => {
                        let _ = write!(out, ",{:?}", u[i][d]);
                    }
                    None => out.push(','),
                }
            }
        }
        out.push('\n');
    }
}

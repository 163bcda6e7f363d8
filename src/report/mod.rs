//! Exporters: the Table I text table, the JSON certificate, per-rollout and trajectory CSV;
//! `tables` for the paper's Tables I and II, `plot` for the figures.
//! Every file is written atomically (temp file in the same folder, fsync, rename), so an
//! interrupted run leaves either the old file or the new one, never half of one.

pub mod plot;
pub mod tables;

use crate::certificate::{Certificate, Scorer};
use crate::dynamics::{pair_list, RolloutSummary, StepView};
use crate::scenario::Scenario;
use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;

/// What made an output: recorded in every file psicert writes (JSON fields, `#` lines at the
/// top of CSV files, a paragraph in Markdown, a text chunk in PNG).
#[derive(Clone, Debug, PartialEq)]
pub struct Provenance {
    pub version: &'static str,
    pub backend: String,
    pub adapter: String,
    pub seed: u64,
    /// Every config key, `key = value; …`.
    pub config: String,
}

impl Provenance {
    pub fn new(backend: &dyn crate::backend::Backend, sc: &Scenario) -> Self {
        Self {
            version: env!("CARGO_PKG_VERSION"),
            backend: backend.name().into(),
            adapter: backend.adapter(),
            seed: sc.seed,
            config: sc.to_toml().lines().collect::<Vec<_>>().join("; "),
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

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// The certificate as pretty JSON.
pub fn certificate_json(cert: &Certificate) -> String {
    serde_json::to_string_pretty(cert).expect("a certificate serialises") + "\n"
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
        c.agents, c.dim, c.steps, c.dt, c.psi, c.groups, c.per_group, c.theta, c.delta, c.event, c.normalizer
    );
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
            if r.strict { " (added to every bound)" } else { "" },
            r.max_margin_difference,
            cert.counts.refined_f64
        );
    }
    let k = &cert.counts;
    let _ = writeln!(
        out,
        "rollouts {} (groups {}, reference {}{}); solver failures {} steps in {} rollouts; non-finite {}; init failed {}",
        k.rollouts,
        c.groups * c.per_group,
        cert.reference.rollouts,
        if cert.normalizer_values.is_empty() || !matches!(c.normalizer, crate::scenario::Normalizer::Calibrated) {
            String::new()
        } else {
            format!(", calibration {}", c.calibration_rollouts)
        },
        k.solver_failures,
        k.rollouts_with_solver_failures,
        k.nonfinite,
        k.init_failed
    );
    out
}

/// The per-rollout CSV header (SPEC §7).
pub fn rollouts_csv_header(agents: usize) -> String {
    let mut h = String::from("rollout,group");
    for (i, j) in pair_list(agents) {
        let _ = write!(h, ",hmin_{i}_{j},hmax_{i}_{j}");
    }
    h.push_str(",min_distance,violated,collided,solver_failures,nonfinite,init_failed,z\n");
    h
}

/// Appends one group's rows; floats use `{:?}`, which round-trips.
pub fn rollouts_csv_rows(out: &mut String, group: usize, batch: &[RolloutSummary], z: &[f64]) {
    for (s, z) in batch.iter().zip(z) {
        let _ = write!(out, "{},{}", s.index, group);
        for p in &s.pairs {
            let _ = write!(out, ",{:?},{:?}", p.hmin, p.hmax);
        }
        let _ = writeln!(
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
    }
}

/// The whole per-rollout CSV of a run's groups (recomputed from the same indices: a rollout is a
/// pure function of its index).
pub fn rollouts_csv(
    backend: &dyn crate::backend::Backend,
    sc: &Scenario,
    scorer: &Scorer,
) -> Result<String, crate::backend::BackendError> {
    let mut out = Provenance::new(backend, sc).csv_comment() + &rollouts_csv_header(sc.agents);
    crate::certificate::for_each_group(backend, sc, 0..sc.groups as u64, |g, batch| {
        scorer.prepare(batch);
        rollouts_csv_rows(&mut out, g, batch, &scorer.scores(batch))
    })?;
    Ok(out)
}

/// The trajectory CSV header (SPEC §7).
pub fn trace_header(dim: usize) -> String {
    let cols = |p: &str| (0..dim).map(|d| format!("{p}{d}")).collect::<Vec<_>>().join(",");
    format!("rollout,step,agent,{},{},{}\n", cols("x"), cols("u"), cols("unom"))
}

/// Appends the rows of one step of rollout `rollout` (u empty at the final state).
pub fn trace_rows(out: &mut String, rollout: u64, dim: usize, view: &StepView) {
    for (i, x) in view.x.iter().enumerate() {
        let _ = write!(out, "{rollout},{},{i}", view.step);
        for v in &x[..dim] {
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

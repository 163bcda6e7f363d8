//! A scenario of your own: three agents in a plane, set from a TOML text (the same keys as
//! `psicert keys` lists and `--config FILE` reads), checked, and certified for the collision
//! event on the cpu backend — the f64 engine that runs any scenario `validate` accepts.
//!
//! Run with `cargo run --release --example custom_scenario`.

use psicert::scenario::Scenario;
use psicert::{run_fixed, CpuBackend};

const CONFIG: &str = r#"
agents = 3
init = "circle"          # starts on a circle, goals at the antipodes: the agents must pass
radius = 3.0
nominal = "goal"
v_max = 0.8
w_bar = 0.3              # ten times the presets' disturbance bound
psi = 2.0
robust_margin = false    # no disturbance margin in the constraints: the noise can win
event = "collision"      # the event X_p: some pair closer than d_safe
groups = 20
reference_rollouts = 20000
"#;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut sc = Scenario::default();
    sc.apply_table(&CONFIG.parse::<toml::Table>()?)?;
    // Every key is checked against its range before any work (a bad value names the key).
    let sc = sc.valid()?;
    let cert = run_fixed(&CpuBackend, &sc)?;
    let s = &cert.summary;
    println!(
        "{}",
        sc.to_toml()
            .lines()
            .filter(|l| l.starts_with("event") || l.starts_with("w_bar"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("P[collision] ≈ {:.5}, 95% interval [{:.5}, {:.5}]", s.p_ref, s.p_ref_interval.0, s.p_ref_interval.1);
    println!("mean Clopper–Pearson bound over {} groups of {}: {:.4}", sc.groups, sc.per_group, s.cp);
    Ok(())
}

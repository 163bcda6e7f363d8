//! psicert as a library: certify that two agents crossing a circle, with the ψ-weighted CBF
//! filter active, come within θ of the safety margin rarely — in about thirty lines.
//!
//! Run with `cargo run --release --example certify`.

use psicert::scenario::Scenario;
use psicert::{run_fixed, CpuBackend};

fn main() -> Result<(), psicert::Error> {
    // The crossing preset: agents on a circle, driven to the antipode through the centre.
    // The event: a rollout's margin score Z falls below θ = 0.01 (a close call).
    let sc = Scenario { psi: 4.0, groups: 20, reference_rollouts: 20_000, ..Scenario::preset("crossing")? }.valid()?;
    // The f64 cpu backend; `psicert::backend::GpuBackend` runs the same rollouts in f32.
    let cert = run_fixed(&CpuBackend, &sc)?;
    let s = &cert.summary;
    println!("P[close call] ≈ {:.4} (p_ref, {} reference rollouts)", s.p_ref, cert.reference.rollouts);
    println!("mean Clopper–Pearson upper bound over {} groups of {}: {:.4}", sc.groups, sc.per_group, s.cp);
    println!("fraction of groups whose bound holds: {:.2} (at least {:.2} expected)", s.cp_sat, s.target_sat);
    // Every group's bound, for a table of your own.
    for g in cert.groups.iter().take(3) {
        println!("group {}: {} events, CP {:.4}, Bernstein {:.4}", g.group, g.events, g.cp, g.bound_b);
    }
    Ok(())
}

//! A small sweep by hand: the crossing preset at three values of ψ, each point certified on the
//! same seed, so every point sees the same starts and the same noise (common random numbers)
//! and the differences between points are the controller's, not the dice's. `psicert sweep`
//! does this for a whole grid, with paired intervals on the differences, shards and the files.
//!
//! Run with `cargo run --release --example sweep`.

use psicert::scenario::Scenario;
use psicert::{run_fixed, CpuBackend};

fn main() -> Result<(), psicert::Error> {
    let base = Scenario { groups: 20, reference_rollouts: 20_000, ..Scenario::preset("crossing")? };
    println!("{:>5} {:>9} {:>24} {:>9}", "psi", "p_ref", "95% interval", "mean CP");
    for psi in [0.0, 1.0, 4.0] {
        let cert = run_fixed(&CpuBackend, &Scenario { psi, ..base.clone() }.valid()?)?;
        let s = &cert.summary;
        let (lo, hi) = s.p_ref_interval;
        println!("{psi:>5} {:>9.5} [{lo:>9.5}, {hi:>9.5}] {:>9.4}", s.p_ref, s.cp);
    }
    Ok(())
}

//! Rollouts per second of the cpu and gpu backends: P ∈ {2¹⁰, 2¹⁴, 2¹⁷}, N ∈ {2, 3}, K = 50,
//! both presets. Each iteration streams every summary through the backend, so a GPU timing
//! includes submit, wait-until-done and readback. Run: `cargo bench --bench rollouts`.

#[path = "harness.rs"]
mod harness;

use psicert::backend::gpu::{describe, open_device, GpuBackend, GpuOptions};
use psicert::backend::{Backend, CpuBackend};
use psicert::bench::time_once;
use psicert::scenario::Scenario;

fn main() {
    let gpu = match open_device() {
        Ok((device, queue, info)) => {
            eprintln!("gpu adapter: {}", describe(&info));
            Some(GpuBackend::with_device(&device, &queue, &info, GpuOptions::default()).expect("gpu engine"))
        }
        Err(e) => {
            eprintln!("no gpu adapter ({e}): timing the cpu backend only");
            None
        }
    };
    let mut backends: Vec<&dyn Backend> = vec![&CpuBackend];
    if let Some(g) = &gpu {
        backends.push(g);
    }
    for preset in ["paper", "crossing"] {
        for agents in [2, 3] {
            let sc = Scenario { agents, ..Scenario::preset(preset).unwrap() }.valid().unwrap();
            for &p in &[1u64 << 10, 1 << 14, 1 << 17] {
                for b in &backends {
                    let name = format!("{preset}/N{agents}/{}/{p}", b.name());
                    harness::bench(&name, p, || time_once(*b, &sc, p).expect("backend run"));
                }
            }
        }
    }
}

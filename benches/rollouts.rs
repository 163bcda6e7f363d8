//! Rollouts per second of the cpu and gpu backends: P ∈ {2¹⁰, 2¹⁴, 2¹⁷}, N ∈ {2, 3}, K = 50,
//! both presets. Each iteration streams every summary through the backend, so a GPU timing
//! includes submit, wait-until-done and readback. Run: `cargo bench --bench rollouts`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use psicert::backend::gpu::{describe, open_device, GpuBackend, GpuOptions};
use psicert::backend::{Backend, CpuBackend};
use psicert::bench::time_once;
use psicert::scenario::Scenario;
use std::time::Duration;

fn rollouts(c: &mut Criterion) {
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
            let sc = Scenario { agents, ..Scenario::preset(preset).unwrap() };
            let mut group = c.benchmark_group(format!("{preset}/N{agents}"));
            group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
            for &p in &[1u64 << 10, 1 << 14, 1 << 17] {
                group.throughput(Throughput::Elements(p));
                for b in &backends {
                    group.bench_with_input(BenchmarkId::new(b.name(), p), &p, |bench, &p| {
                        bench.iter(|| time_once(*b, &sc, p).expect("backend run"))
                    });
                }
            }
            group.finish();
        }
    }
}

criterion_group!(benches, rollouts);
criterion_main!(benches);

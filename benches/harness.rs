//! The benches' timing loop: one warm-up, then `SAMPLES` timed runs; the median, its spread and
//! the throughput, one line a figure. (A statistics crate would add a minute to every CI build
//! for what `psicert bench` and this loop already say.)

use std::time::Instant;

/// Timed runs a figure.
const SAMPLES: usize = 10;

/// Times `f`, which handles `elements` items a run, and prints `name`'s median time, the fastest
/// and slowest run, and the items a second at the median.
pub fn bench<R>(name: &str, elements: u64, mut f: impl FnMut() -> R) {
    std::hint::black_box(f());
    let mut times: Vec<f64> = (0..SAMPLES)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let median = times[SAMPLES / 2];
    println!(
        "{name:<40} median {:>10.3} ms  [{:.3} … {:.3}]  {:>12.0} elements/s",
        median * 1e3,
        times[0] * 1e3,
        times[SAMPLES - 1] * 1e3,
        elements as f64 / median
    );
}

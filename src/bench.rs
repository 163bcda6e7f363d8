//! Timing backends on the same rollouts (`psicert bench`): warm-up, then the median of several
//! repetitions, each streaming every summary through the backend (GPU timings therefore
//! include submit, wait-until-done and readback), with the peak resident memory of each.

use crate::backend::{Backend, BackendError};
use crate::scenario::ValidScenario;
use serde::Serialize;
use std::time::Instant;

/// One backend's figures in one run of `psicert bench`.
#[derive(Clone, Debug, Serialize)]
pub struct BenchRow {
    /// The backend's name.
    pub backend: String,
    /// What ran it.
    pub adapter: String,
    /// The preset timed.
    pub preset: String,
    /// N.
    pub agents: usize,
    /// Rollouts per repetition.
    pub rollouts: u64,
    /// K, steps per rollout.
    pub steps: usize,
    /// Timed repetitions (the median is reported).
    pub repetitions: usize,
    /// Median wall time of a repetition, seconds.
    pub seconds: f64,
    /// Rollouts per second (median).
    pub rollouts_per_s: f64,
    /// Rollout-steps per second (median).
    pub rollout_steps_per_s: f64,
    /// Peak resident set size during this backend's repetitions, MiB (Linux; None elsewhere).
    pub peak_mib: Option<f64>,
    /// rollouts/s of this backend over that of the cpu backend in the same run.
    pub vs_cpu: Option<f64>,
    /// The share of the timed rollouts that the backend re-ran on the cpu backend
    /// (`Backend::cpu_fallbacks`), whose f64 time is in the figures.
    pub cpu_fallback_share: f64,
}

/// Resets the kernel's peak-RSS mark of this process (Linux `clear_refs` 5), so that the next
/// reading is the peak of what follows.
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Peak resident set size since the last reset, MiB (VmHWM of /proc/self/status).
fn peak_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Streams `rollouts` rollouts through `backend` once; returns the seconds taken and a checksum
/// of the summaries (so the work cannot be skipped, and runs can be compared).
pub fn time_once(backend: &dyn Backend, sc: &ValidScenario, rollouts: u64) -> Result<(f64, u64), BackendError> {
    let start = Instant::now();
    let (mut events, mut counts) = (0u64, crate::score::Counts::default());
    backend.stream(sc, 0..rollouts, &mut |s| {
        events += u64::from(s.violated) + u64::from(s.min_distance < 1.5);
        counts.add(&s);
    })?;
    let seconds = start.elapsed().as_secs_f64();
    // A speed of rollouts that never started would be no speed at all.
    crate::score::check_starts(sc, &counts)?;
    Ok((seconds, events))
}

/// Times `backend` on rollouts 0 … `rollouts` − 1 of `sc`: one warm-up (which also builds GPU
/// pipelines), then the median of `reps` repetitions.
pub fn time_backend(
    backend: &dyn Backend,
    sc: &ValidScenario,
    preset: &str,
    rollouts: u64,
    reps: usize,
) -> Result<BenchRow, BackendError> {
    time_once(backend, sc, rollouts.min(4096))?;
    reset_peak();
    let fallbacks = backend.cpu_fallbacks();
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        times.push(time_once(backend, sc, rollouts)?.0);
    }
    let fallbacks = backend.cpu_fallbacks() - fallbacks;
    times.sort_by(f64::total_cmp);
    let seconds = times[times.len() / 2];
    let rate = rollouts as f64 / seconds;
    Ok(BenchRow {
        backend: backend.name().into(),
        adapter: crate::backend::running_on(backend),
        preset: preset.into(),
        agents: sc.agents,
        rollouts,
        steps: sc.steps,
        repetitions: times.len(),
        seconds,
        rollouts_per_s: rate,
        rollout_steps_per_s: rate * sc.steps as f64,
        peak_mib: peak_mib(),
        vs_cpu: None,
        cpu_fallback_share: fallbacks as f64 / (rollouts as f64 * times.len() as f64),
    })
}

/// Fills `vs_cpu` from the cpu rows of the same (preset, N).
pub fn add_ratios(rows: &mut [BenchRow]) {
    let cpu: Vec<(String, usize, f64)> =
        rows.iter().filter(|r| r.backend == "cpu").map(|r| (r.preset.clone(), r.agents, r.rollouts_per_s)).collect();
    for r in rows.iter_mut() {
        r.vs_cpu = cpu.iter().find(|c| c.0 == r.preset && c.1 == r.agents).map(|c| r.rollouts_per_s / c.2);
    }
}

/// The table `psicert bench` prints.
pub fn table(rows: &[BenchRow]) -> String {
    let mut out = format!(
        "{:<10} {:<9} {:>2} {:>9} {:>14} {:>16} {:>9} {:>7}  adapter\n",
        "backend", "preset", "N", "P", "rollouts/s", "rollout-steps/s", "peak MiB", "vs cpu"
    );
    for r in rows {
        out.push_str(&format!(
            "{:<10} {:<9} {:>2} {:>9} {:>14.0} {:>16.3e} {:>9} {:>7}  {}\n",
            r.backend,
            r.preset,
            r.agents,
            r.rollouts,
            r.rollouts_per_s,
            r.rollout_steps_per_s,
            r.peak_mib.map_or("-".into(), |m| format!("{m:.0}")),
            // Two significant digits below 0.1 (the reference backend is ~0.001×).
            r.vs_cpu.map_or("-".into(), |v| if v < 0.1 { format!("{v:.1e}×") } else { format!("{v:.2}×") }),
            r.adapter
        ));
    }
    for r in rows.iter().filter(|r| r.cpu_fallback_share > 0.0) {
        out.push_str(&format!(
            "note: {} {} N = {}: {:.1}% of the rollouts were re-run on the cpu backend (a QP missed its f32 check, or the driver cut a dispatch; docs/design.md §2.2), and their time is in the figure\n",
            r.backend,
            r.preset,
            r.agents,
            100.0 * r.cpu_fallback_share
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::{table, time_backend};
    use crate::backend::{Backend, BackendError, CpuBackend};
    use crate::dynamics::RolloutSummary;
    use crate::scenario::{Scenario, ValidScenario};
    use std::ops::Range;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// The cpu backend, claiming to have handed every third rollout back to the cpu.
    struct HandsBack(AtomicU64);

    impl Backend for HandsBack {
        fn name(&self) -> &'static str {
            "gpu"
        }
        fn adapter(&self) -> String {
            "test".into()
        }
        fn check(&self, sc: &ValidScenario) -> Result<(), BackendError> {
            CpuBackend.check(sc)
        }
        fn run(&self, sc: &ValidScenario, range: Range<u64>) -> Result<Vec<RolloutSummary>, BackendError> {
            self.0.fetch_add(range.clone().filter(|i| i % 3 == 0).count() as u64, Ordering::Relaxed);
            CpuBackend.run(sc, range)
        }
        fn cpu_fallbacks(&self) -> u64 {
            self.0.load(Ordering::Relaxed)
        }
    }

    #[test]
    fn bench_counts_the_rollouts_handed_back_to_the_cpu() {
        let sc = Scenario { steps: 5, ..Scenario::default() }.valid().unwrap();
        // 300 rollouts a repetition, 100 of them handed back; the warm-up's are not counted.
        let row = time_backend(&HandsBack(AtomicU64::new(0)), &sc, "paper", 300, 3).unwrap();
        assert_eq!(row.cpu_fallback_share, 1.0 / 3.0);
        assert!(table(&[row]).contains("note: gpu paper N = 2: 33.3% of the rollouts were re-run on the cpu backend"));
        let row = time_backend(&CpuBackend, &sc, "paper", 300, 1).unwrap();
        assert_eq!(row.cpu_fallback_share, 0.0);
        assert!(!table(&[row]).contains("note:"));
    }
}

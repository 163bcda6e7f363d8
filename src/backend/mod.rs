//! Backends compute `RolloutSummary` records for a range of global rollout indices. A rollout is
//! a pure function of (scenario, index), so any split of the range gives the same records.

pub(crate) mod cpu;
#[cfg(feature = "gpu")]
pub mod gpu;
pub(crate) mod reference;

pub use cpu::CpuBackend;
#[cfg(feature = "gpu")]
pub use gpu::GpuBackend;
pub use reference::ReferenceBackend;

use crate::dynamics::{RolloutSummary, StepView};
use crate::scenario::{Scenario, ValidScenario};
use std::ops::Range;

/// Every backend's name, as `--backend` takes it and state files record it.
pub(crate) const NAMES: [&str; 3] = ["cpu", "gpu", "reference"];

/// Rollouts per `run` call when a CPU backend streams a large range.
pub(crate) const STREAM_CHUNK: u64 = 1 << 16;

/// Tunables of the gpu backend's engine (a plain struct: the CLI takes them whether or not the
/// `gpu` feature is built). None changes a number: the same rollouts give the same summaries
/// whatever the batch, the workgroup and the steps a dispatch (tested), unless a driver cuts a
/// dispatch short, and then the rollouts it cut are re-run in f64 on the cpu, counted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GpuOptions {
    /// Rollouts per batch (capped by the adapter's buffer limits and by `BATCH_BYTES`).
    pub batch: u32,
    /// Invocations per workgroup (the `WORKGROUP_SIZE` override of the kernel).
    pub workgroup: u32,
    /// Philox and the ball test in 64-bit integers where the device has SHADER_INT64 (int64.wgsl);
    /// false forces int32.wgsl (the same results; for tests of the fallback on any device).
    pub int64: bool,
    /// Steps a dispatch runs (the rollouts' state kept in a buffer between dispatches): short
    /// dispatches keep a display GPU's watchdog and a driver's loop limit (lavapipe: 65 535
    /// iterations an invocation group) away, and cost one submission each.
    pub steps_per_dispatch: u32,
}

/// See [`GpuOptions::steps_per_dispatch`]: the default, 64 steps, so that the presets' horizon
/// (50 steps) is one dispatch and a long one is cut into dispatches of a fraction of a second on
/// a card (each dispatch stores and reloads the rollouts' state, BENCHMARKS.md).
pub const STEPS_PER_DISPATCH: u32 = 64;

impl Default for GpuOptions {
    fn default() -> Self {
        Self { batch: 1 << 18, workgroup: 64, int64: true, steps_per_dispatch: STEPS_PER_DISPATCH }
    }
}

/// Why a backend cannot run a scenario.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BackendError {
    /// The backend does not support this many agents.
    #[error("agents = {agents}: the {backend} backend supports {min}..={max} agents{hint}")]
    Agents {
        /// The backend's name.
        backend: &'static str,
        /// The scenario's N.
        agents: usize,
        /// The fewest agents the backend runs.
        min: usize,
        /// The most.
        max: usize,
        /// What to use instead.
        hint: &'static str,
    },
    /// The gpu backend with no wgpu adapter.
    #[error(
        "no wgpu adapter found (install a Vulkan driver; `mesa-vulkan-drivers` gives the software adapter lavapipe)"
    )]
    NoAdapter,
    /// The device, a shader or a buffer failed.
    #[error("gpu: {0}")]
    Gpu(String),
    /// The gpu backend was asked of a build without the `gpu` feature.
    #[error("the gpu backend is not in this build (built without the `gpu` feature); the cpu backend runs any scenario in f64")]
    GpuNotBuilt,
    /// The scenario is not a valid one: every backend checks, so a library call errs, never panics.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
}

/// A way to run rollouts.
pub trait Backend: Sync {
    /// The name used by `--backend` and recorded in certificates.
    fn name(&self) -> &'static str;
    /// What runs the rollouts, as far as the numbers depend on it (a device and its driver; the
    /// CPU backends' is the same on every CPU, whose SIMD level changes no bit): the provenance
    /// every output records, and the same for every shard of a run on any mix of CPUs.
    fn adapter(&self) -> String;
    /// What the speed depends on beyond the adapter (the cpu backend's SIMD level), for the
    /// messages and `psicert bench`, never recorded in a certificate.
    fn speed_detail(&self) -> Option<String> {
        None
    }
    /// Rejects scenarios this backend cannot run (before any work is done): beyond what every
    /// valid scenario is, the backend's own limits (the gpu backend's f32 ranges).
    fn check(&self, sc: &ValidScenario) -> Result<(), BackendError>;
    /// The relative tolerance of this backend's margins against the f64 ones: 0 for the f64
    /// backends; for an f32 one (the gpu backend) rollouts within it of a threshold are
    /// re-simulated in f64 before they are labelled, and `run` offers a replay check.
    fn tolerance(&self) -> f64 {
        0.0
    }
    /// The relative tolerance of this backend's h̃ extremes (hmin, hmax) against the f64 ones
    /// for `sc`: the band of the violation and margin thresholds. `tolerance()` unless a kernel
    /// states a wider one (the gpu backend's general kernel, whose f32 QP answer is only as close
    /// to the optimum as its KKT check demands; docs/design.md §9).
    fn h_tolerance(&self, sc: &Scenario) -> f64 {
        let _ = sc;
        self.tolerance()
    }
    /// True when the dynamics run in f32.
    fn is_f32(&self) -> bool {
        self.tolerance() > 0.0
    }
    /// Rollouts this backend handed to the cpu backend so far, whose records are therefore the
    /// cpu backend's (the gpu backend's rollouts with a QP that missed its f32 check, or in a
    /// dispatch the driver cut short): a speed figure of this backend includes their f64 time.
    fn cpu_fallbacks(&self) -> u64 {
        0
    }
    /// Of `cpu_fallbacks`, those in a dispatch the driver cut short.
    fn cut_short(&self) -> u64 {
        0
    }
    /// The summaries of rollouts `range`, in index order.
    fn run(&self, sc: &ValidScenario, range: Range<u64>) -> Result<Vec<RolloutSummary>, BackendError>;
    /// Hands the summaries of `range` to `each` in index order, holding O(batch) of them: the
    /// way large runs consume a backend. By default `run` over chunks of `STREAM_CHUNK`.
    fn stream(
        &self,
        sc: &ValidScenario,
        range: Range<u64>,
        each: &mut dyn FnMut(RolloutSummary),
    ) -> Result<(), BackendError> {
        let mut at = range.start;
        while at < range.end {
            let next = range.end.min(at.saturating_add(STREAM_CHUNK));
            self.run(sc, at..next)?.into_iter().for_each(&mut *each);
            at = next;
        }
        Ok(())
    }
    /// Rollout `index` step by step, for `--trace`: the f64 loop of the cpu backend, whose QP
    /// solver follows N (the closed form to N = 3, the dual method beyond), unless a backend has
    /// a solver of its own (the reference backend's Clarabel). An f32 backend's trace is the f64
    /// trajectory of the rollout, as its re-runs are.
    fn trace(&self, sc: &ValidScenario, index: u64, observer: &mut dyn FnMut(StepView)) -> RolloutSummary {
        cpu::rollout_f64(sc, index, Some(observer))
    }
}

/// The gpu backend on the best adapter, or why there is none (no adapter, or a build without
/// the `gpu` feature).
pub fn open_gpu(options: GpuOptions) -> Result<Box<dyn Backend>, BackendError> {
    #[cfg(feature = "gpu")]
    return Ok(Box::new(GpuBackend::new(options)?));
    #[cfg(not(feature = "gpu"))]
    {
        let _ = options;
        Err(BackendError::GpuNotBuilt)
    }
}

/// What `auto` took, and why.
pub struct AutoChoice {
    /// The backend.
    pub backend: Box<dyn Backend>,
    /// Why it, in a few words ("gpu on the hardware adapter …", "cpu backend (…)").
    pub reason: String,
}

/// The backend `auto` picks for `sc`: the gpu backend on a hardware adapter where the closed
/// form applies, else the cpu backend. The general kernel (beyond the closed form) has not been
/// timed on a hardware GPU and a software adapter is slower than the cpu backend's own loop
/// (BENCHMARKS.md), so those stay on the cpu until a card's figures say otherwise.
pub fn auto(sc: &Scenario, options: GpuOptions) -> AutoChoice {
    let cpu = |reason: String| AutoChoice { backend: Box::new(CpuBackend), reason };
    if !sc.closed_form() {
        let why = if sc.has_scene() { "a scene".to_string() } else { format!("agents = {}", sc.agents) };
        return cpu(format!(
            "cpu backend ({why}: beyond the closed form, the gpu general kernel is untimed on hardware and slow \
             on a software adapter; --backend gpu runs it)"
        ));
    }
    #[cfg(feature = "gpu")]
    match GpuBackend::new(options) {
        Ok(g) if !g.is_software() => {
            AutoChoice { reason: format!("gpu on the hardware adapter {}", g.adapter()), backend: Box::new(g) }
        }
        Ok(g) => {
            cpu(format!("cpu backend (the only adapter, {}, is a software one; --backend gpu uses it)", g.adapter()))
        }
        Err(e) => cpu(format!("cpu backend ({e})")),
    }
    #[cfg(not(feature = "gpu"))]
    {
        let _ = options;
        cpu("cpu backend (this build has no gpu backend)".into())
    }
}

/// `psicert adapters`: the wgpu adapters this machine has, best first (`check`: with the
/// Philox known answers and the driver's loop limit measured on each).
pub fn adapter_report(check: bool) -> Result<String, BackendError> {
    #[cfg(feature = "gpu")]
    return gpu::adapter_report(check);
    #[cfg(not(feature = "gpu"))]
    {
        let _ = check;
        Ok("no wgpu adapter looked for: this psicert was built without the `gpu` feature\n".into())
    }
}

/// The adapter and what the speed depends on, as a message or a benchmark row shows it.
pub fn running_on(backend: &dyn Backend) -> String {
    match backend.speed_detail() {
        Some(d) => format!("{} {d}", backend.adapter()),
        None => backend.adapter(),
    }
}

/// The CPU description shared by the rayon backends. The thread count is left out: it changes
/// no result, and shards run with different counts must merge to the same certificate.
pub(crate) fn rayon_adapter() -> String {
    "CPU (rayon)".into()
}

#[cfg(test)]
mod tests;

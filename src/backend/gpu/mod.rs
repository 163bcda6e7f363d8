//! The `gpu` backend: WGSL rollout kernels (f32) with the QP in-shader — the closed form for
//! N ≤ 3, the dual active-set method for any N — streamed through fixed-size batches on any
//! wgpu adapter: a real GPU, or the software Vulkan adapter (lavapipe) that CI and GPU-less
//! machines use to check the kernels. A rollout the kernel could not finish cleanly (a solve
//! that failed its check, or a dispatch the driver cut short) is re-run in f64 on the cpu.

pub(crate) mod checks;
mod device;
mod engine;
pub(crate) mod layout;

pub use crate::backend::{GpuOptions, STEPS_PER_DISPATCH};
#[cfg(test)]
pub(crate) use device::compute_pipeline;
pub(crate) use engine::GpuEngine;

use super::{Backend, BackendError};
use crate::dynamics::RolloutSummary;
use crate::scenario::{Scenario, ValidScenario};
use std::ops::Range;
use std::sync::Mutex;

/// The most agents the kernels run: every N a scenario may have.
pub(crate) const GPU_AGENTS: usize = crate::scenario::MAX_AGENTS;

/// The most barriers a general module holds: every loop over them is written out (layout.rs,
/// `unroll_loops`) and the QP keeps a dozen words of each an invocation. N = 32 with walls on
/// three axes has 688; the rest is room for obstacles.
pub(crate) const GPU_BARRIERS: usize = 1024;

/// The stated f32-vs-f64 tolerance: |h_gpu − h_cpu| ≤ F32_TOLERANCE · (1 + |h_cpu|) for hmin and
/// hmax of every pair at N ≤ 3 and for the smallest squared distance r² (what the collision
/// band tests) at every N (docs/guide.md, "GPU vs CPU tolerance"); also the width of the band
/// around each threshold inside which a GPU rollout is re-simulated in f64 before it is
/// labelled (the h̃ thresholds of the general kernel take `SWARM_H_TOLERANCE`).
pub(crate) const F32_TOLERANCE: f64 = 1e-4;

/// The stated tolerance of the general kernel's (N > 3) hmin and hmax, in the same form; its
/// distances keep `F32_TOLERANCE`. The f32 QP answer (accepted by the KKT check with the f32 τ)
/// and the f32 state feed each other along a jammed swarm's steps, and h̃ = h + ψA·(u_i − u_j)
/// carries both, so it differs from the f64 one by more than `F32_TOLERANCE` (docs/design.md
/// §9, BENCHMARKS.md).
pub(crate) const SWARM_H_TOLERANCE: f64 = 2e-2;

/// A wgpu instance over every backend compiled in (Vulkan).
pub(crate) fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    // Validation layers are a development aid; certificates need none of their noise.
    desc.flags = wgpu::InstanceFlags::empty();
    wgpu::Instance::new(desc)
}

/// Every adapter wgpu sees, best first: hardware GPUs, then software adapters.
pub(crate) fn adapters(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    let mut list = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
    list.sort_by_key(|a| rank(&a.get_info()));
    list
}

fn rank(info: &wgpu::AdapterInfo) -> u8 {
    match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// True for a software adapter (lavapipe, SwiftShader, WARP).
pub(crate) fn is_software(info: &wgpu::AdapterInfo) -> bool {
    info.device_type == wgpu::DeviceType::Cpu
}

/// One line naming an adapter, as certificates and `psicert adapters` print it.
pub fn describe(info: &wgpu::AdapterInfo) -> String {
    let mut s = format!("{} ({:?}, {:?}", info.name, info.backend, info.device_type);
    if !info.driver.is_empty() {
        s.push_str(&format!(", {} {}", info.driver, info.driver_info));
    }
    s.push(')');
    s
}

/// The optional features psicert asks of an adapter: 64-bit integers for Philox and the ball
/// test where the driver has them (int64.wgsl).
pub(crate) fn wanted_features(adapter: &wgpu::Adapter) -> wgpu::Features {
    adapter.features() & wgpu::Features::SHADER_INT64
}

/// A device on the best adapter, with that adapter's own limits (large batches need them).
pub fn open_device() -> Result<(wgpu::Device, wgpu::Queue, wgpu::AdapterInfo), BackendError> {
    let instance = instance();
    let adapter = adapters(&instance).into_iter().next().ok_or(BackendError::NoAdapter)?;
    let info = adapter.get_info();
    let desc = wgpu::DeviceDescriptor {
        label: Some("psicert"),
        required_features: wanted_features(&adapter),
        required_limits: adapter.limits(),
        memory_hints: wgpu::MemoryHints::Performance,
        ..Default::default()
    };
    let (device, queue) = pollster::block_on(adapter.request_device(&desc))
        .map_err(|e| BackendError::Gpu(format!("request_device on {}: {e}", describe(&info))))?;
    Ok((device, queue, info))
}

/// `psicert adapters`: every adapter, best first, with its limits; with `check`, the Philox
/// known answers and the driver's loop limit measured on each.
pub fn adapter_report(check: bool) -> Result<String, BackendError> {
    let list = adapters(&instance());
    if list.is_empty() {
        return Ok(
            "no wgpu adapter found (install a Vulkan driver; Debian's mesa-vulkan-drivers gives lavapipe)\n".into()
        );
    }
    let mut out = String::new();
    for (k, a) in list.iter().enumerate() {
        let (info, lim) = (a.get_info(), a.limits());
        out.push_str(&format!(
            "{k}: {}{}\n   max workgroups/dim {}, max invocations/workgroup {}, max storage binding {} MiB, integer kernels {}\n",
            describe(&info),
            if k == 0 { "  <- used by --backend gpu" } else { "" },
            lim.max_compute_workgroups_per_dimension,
            lim.max_compute_invocations_per_workgroup,
            lim.max_storage_buffer_binding_size >> 20,
            if a.features().contains(wgpu::Features::SHADER_INT64) { "64-bit (int64.wgsl)" } else { "32-bit (int32.wgsl)" }
        ));
        if check {
            // The same features as `open_device`, so the check runs the Philox variant in use.
            let desc = wgpu::DeviceDescriptor { required_features: wanted_features(a), ..Default::default() };
            let (device, queue) = pollster::block_on(a.request_device(&desc))
                .map_err(|e| BackendError::Gpu(format!("request_device on {}: {e}", describe(&info))))?;
            let cases = crate::rng::KAT_VECTORS.map(|(ctr, key, _)| layout::GpuKatCase { ctr, key, _pad: [0; 2] });
            let got = checks::philox_kat(&device, &queue, &cases)?;
            let ok = got.iter().zip(crate::rng::KAT_VECTORS).all(|(g, (_, _, e))| *g == e);
            out.push_str(if ok {
                "   Philox4x32-10 known answers: ok\n"
            } else {
                "   Philox4x32-10 known answers: WRONG\n"
            });
            let n = checks::loop_iterations(&device, &queue)?;
            out.push_str(&if n == checks::PROBE_ITERATIONS {
                format!("   loop iterations: all {n} of a probe loop run\n")
            } else {
                format!(
                    "   loop iterations: the driver stops a kernel's loops after {n} (a dispatch it cuts is re-run in f64 on the cpu; a smaller --gpu-steps keeps dispatches below it; design.md §9)\n"
                )
            });
        }
    }
    Ok(out)
}

/// The gpu backend: one engine (shader and buffers built once), shared behind a lock.
pub struct GpuBackend {
    engine: Mutex<GpuEngine>,
    adapter: String,
    software: bool,
    /// Rollouts re-run in f64 on the cpu (a solve that failed its f32 check, or a dispatch
    /// the driver cut short), so far.
    fallbacks: std::sync::atomic::AtomicU64,
    /// Of those, the rollouts in a dispatch the driver cut short.
    cut: std::sync::atomic::AtomicU64,
}

impl GpuBackend {
    /// Opens the best adapter and builds the engine.
    pub fn new(opts: GpuOptions) -> Result<Self, BackendError> {
        let (device, queue, info) = open_device()?;
        Self::with_device(&device, &queue, &info, opts)
    }

    /// Builds the engine on a device the caller owns (tests and benches inject their own).
    pub fn with_device(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        info: &wgpu::AdapterInfo,
        opts: GpuOptions,
    ) -> Result<Self, BackendError> {
        let engine = GpuEngine::new(device, queue, opts)?;
        // Where a driver cuts dispatches, the steps a dispatch decide which rollouts are the
        // cpu backend's: a setting other than the default is recorded with the adapter.
        let mut adapter = describe(info);
        if opts.steps_per_dispatch != STEPS_PER_DISPATCH {
            adapter.push_str(&format!("; steps a dispatch: {}", opts.steps_per_dispatch));
        }
        Ok(Self {
            engine: Mutex::new(engine),
            adapter,
            software: is_software(info),
            fallbacks: Default::default(),
            cut: Default::default(),
        })
    }

    /// Whether the adapter is a software one (lavapipe).
    pub(crate) fn is_software(&self) -> bool {
        self.software
    }
}

/// Why a rollout of the kernel is re-run in f64.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Redo {
    No,
    /// A solve failed its check.
    Failed,
    /// The driver cut its dispatch short.
    Cut,
}

/// The largest term of a step the f32 kernel is given: a factor of 10² below f32's largest
/// (3.4e38), for the sums and products of one step.
const F32_STEP_LIMIT: f64 = 1e36;

/// Refuses a scenario the f32 kernel cannot represent: a dynamics key outside the magnitudes the
/// sampler allows (`scenario::F32_SAMPLED_RANGE`), or starts whose largest barrier term
/// a·(1 + ψ)·α(4n·E² + D²) — E the largest coordinate of a start (of a scene's entries), D the
/// largest sum of radii, α the identity or the cube, a the larger gain — is beyond
/// `F32_STEP_LIMIT` (every rollout would turn non-finite, or lose its digits, in f32).
fn check_f32_range(sc: &Scenario) -> Result<(), BackendError> {
    use crate::scenario::{Init, Num, ScenarioError};
    let (lo, hi) = crate::scenario::F32_SAMPLED_RANGE;
    let out = |key: &str, v: f64, allowed: String| {
        Err(BackendError::Scenario(ScenarioError::OutOfRange { key: key.into(), value: Num(v).to_string(), allowed }))
    };
    let keys = [
        ("dt", sc.dt),
        ("d_safe", sc.d_safe),
        ("psi", sc.psi),
        ("alpha", sc.alpha),
        ("epsilon", sc.epsilon),
        ("kp", sc.kp),
        ("v_max", sc.v_max),
    ];
    for (key, v) in keys {
        if v.abs() > hi || (v != 0.0 && v.abs() < lo) {
            let range = format!("0 or {} to {}", Num(lo), Num(hi));
            return out(
                key,
                v,
                format!("{range} on the gpu backend, which computes in f32; the cpu backend runs it in f64"),
            );
        }
    }
    let (key, e) = match sc.init {
        Init::Box if sc.box_lo.abs() > sc.box_hi.abs() => ("box_lo", sc.box_lo),
        Init::Box => ("box_hi", sc.box_hi),
        Init::Circle => ("radius", sc.radius),
        Init::Listed | Init::Arena => ("", 0.0),
    };
    let (key, e) = if sc.has_scene() { scene_extent(sc, (key.to_string(), e)) } else { (key.to_string(), e) };
    let key = key.as_str();
    let h = 4.0 * sc.dim as f64 * e * e + sc.pair_reach2().1.max(sc.d_safe * sc.d_safe);
    let (a, h) = match sc.class_k {
        crate::scenario::ClassK::Linear => (sc.alpha.max(1.0), h),
        crate::scenario::ClassK::Cubic => (sc.alpha.max(sc.wall_alpha()).max(1.0), h * h * h),
    };
    let term = a * (1.0 + sc.psi) * h;
    if term > F32_STEP_LIMIT {
        return out(
            key,
            e,
            format!(
                "smaller on the gpu backend, which computes in f32: with this {key}, alpha{cubic} and psi a \
                 step's barrier terms reach {} (allowed {}); a smaller {key}, alpha or psi, or the cpu backend (f64)",
                Num(term),
                Num(F32_STEP_LIMIT),
                cubic = if sc.class_k == crate::scenario::ClassK::Cubic { ", the cubic class_k" } else { "" },
            ),
        );
    }
    Ok(())
}

/// The largest coordinate a scene's rollout starts from or is kept to, and the entry it is
/// (`start`'s own for a random init): its arena, listed starts and goals (with the jitter),
/// obstacles' centres and radii.
fn scene_extent(sc: &Scenario, start: (String, f64)) -> (String, f64) {
    let mut best = start;
    let mut take = |name: String, v: f64| {
        if v.abs() > best.1.abs() {
            best = (name, v);
        }
    };
    if sc.init == crate::scenario::Init::Arena {
        // (An axis without walls draws from the box.)
        let (key, v) = if sc.box_lo.abs() > sc.box_hi.abs() { ("box_lo", sc.box_lo) } else { ("box_hi", sc.box_hi) };
        take(key.into(), v);
    }
    for (k, lo, hi) in sc.arena.axes() {
        take(format!("arena.{}", crate::scenario::AXIS_NAMES[k]), lo.abs().max(hi.abs()));
    }
    for (i, a) in sc.agent.iter().enumerate() {
        let most = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        take(format!("agent {}'s start", i + 1), most(&a.start) + sc.jitter);
        take(format!("agent {}'s goal", i + 1), most(&a.goal));
    }
    for (o, ob) in sc.obstacle.iter().enumerate() {
        let most = ob.center.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        take(format!("obstacle {}'s center", o + 1), most + ob.radius);
    }
    best
}

impl Backend for GpuBackend {
    fn name(&self) -> &'static str {
        "gpu"
    }

    fn adapter(&self) -> String {
        self.adapter.clone()
    }

    fn tolerance(&self) -> f64 {
        F32_TOLERANCE
    }

    fn h_tolerance(&self, sc: &Scenario) -> f64 {
        if sc.closed_form() {
            F32_TOLERANCE
        } else {
            SWARM_H_TOLERANCE
        }
    }

    /// Rollouts re-run in f64 on the cpu backend (a solve that missed its f32 check, or a
    /// dispatch the driver cut short), so far.
    fn cpu_fallbacks(&self) -> u64 {
        self.fallbacks.load(std::sync::atomic::Ordering::Relaxed)
    }

    fn cut_short(&self) -> u64 {
        self.cut.load(std::sync::atomic::Ordering::Relaxed)
    }

    fn check(&self, sc: &ValidScenario) -> Result<(), BackendError> {
        if sc.agents > GPU_AGENTS {
            return Err(BackendError::Agents { backend: "gpu", agents: sc.agents, min: 2, max: GPU_AGENTS, hint: "" });
        }
        if sc.barriers() > GPU_BARRIERS {
            use crate::scenario::ScenarioError;
            return Err(BackendError::Scenario(ScenarioError::OutOfRange {
                key: "obstacle".into(),
                value: format!("{} entries ({} barriers with the pairs and walls)", sc.obstacle.len(), sc.barriers()),
                allowed: format!(
                    "at most {GPU_BARRIERS} barriers on the gpu backend, whose kernel writes out its loops over them; \
                     the cpu backend runs any number"
                ),
            }));
        }
        check_f32_range(sc)
    }

    fn run(&self, sc: &ValidScenario, range: Range<u64>) -> Result<Vec<RolloutSummary>, BackendError> {
        let mut out = Vec::with_capacity((range.end - range.start) as usize);
        self.stream(sc, range, &mut |s| out.push(s))?;
        Ok(out)
    }

    /// Batch by batch through the engine, the readback of one overlapping the next's compute.
    fn stream(
        &self,
        sc: &ValidScenario,
        range: Range<u64>,
        each: &mut dyn FnMut(RolloutSummary),
    ) -> Result<(), BackendError> {
        self.check(sc)?;
        let barriers = sc.barriers();
        let form = layout::Form::of(sc);
        let (slots, words) = (form.barrier_slots(), form.record_words());
        debug_assert!(form == layout::Form::Closed || slots == barriers, "a general module holds the scene's barriers");
        let mut engine = self.engine.lock().map_err(|_| BackendError::Gpu("engine lock poisoned".into()))?;
        // A fast device returns more records than one host thread converts: convert each batch
        // on every core, then hand the summaries over in order.
        let mut converted: Vec<(RolloutSummary, Redo)> = Vec::new();
        engine.rollouts(sc, range, &mut |first, batch| {
            use rayon::prelude::*;
            // One rule for every N: a rollout the f32 kernel could not finish cleanly — a solve
            // that failed its check (the kernel stops it there) or a dispatch the driver cut
            // short (its numbers are wrong) — is the cpu backend's, in f64, counted.
            batch
                .par_chunks_exact(words)
                .enumerate()
                .map(|(k, r)| {
                    let s = layout::decode(r, slots, barriers, first + k as u64);
                    let redo = if layout::record_flags(r) & layout::FLAG_TRUNCATED != 0 {
                        Redo::Cut
                    } else if s.solver_failures > 0 {
                        Redo::Failed
                    } else {
                        return (s, Redo::No);
                    };
                    (RolloutSummary { rerun_f64: true, ..crate::backend::cpu::rollout_f64(sc, s.index, None) }, redo)
                })
                .collect_into_vec(&mut converted);
            use std::sync::atomic::Ordering::Relaxed;
            self.fallbacks.fetch_add(converted.iter().filter(|(_, r)| *r != Redo::No).count() as u64, Relaxed);
            self.cut.fetch_add(converted.iter().filter(|(_, r)| *r == Redo::Cut).count() as u64, Relaxed);
            converted.drain(..).for_each(|(s, _)| each(s));
        })
    }
}

#[cfg(test)]
mod shader_tests;
#[cfg(test)]
mod tests;

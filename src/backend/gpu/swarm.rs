//! The gpu backend for N > 3: shaders/swarm.wgsl, one module per N, on the engine's device.
//! The host draws each rollout's start (the cpu backend's own draw, so init failures match it
//! exactly) and the kernel runs the horizon in dispatches of a few steps, the rollout's state
//! kept in a buffer between them: a driver that caps the loop iterations of a dispatch
//! (lavapipe: 65 535 in all) then runs any N and any horizon (docs/design.md §2.2).

use super::checks::{loop_iterations, PROBE_ITERATIONS};
use super::device::{
    encode_dispatch, grid, map_for_reading, read_mapped, wait_mapped, ErrorSlot, GpuOptions, Kernel, SwarmQp,
};
use super::layout::{init_words, record_words, rollout_module_for, state_words, GpuParams, QP_MAX_SWEEPS};
use crate::backend::BackendError;
use crate::dynamics::init_shape;
use crate::rng::{sample_initial_into, Stream};
use crate::scenario::Scenario;
use std::collections::HashMap;
use std::ops::Range;

/// How a swarm run is cut into dispatches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    /// Steps a dispatch runs.
    pub steps_per_dispatch: u32,
    /// The QP's sweep cap (the `QP_SWEEPS` override of shaders/qp_swarm.wgsl; 0: no sweeps
    /// behind the dual method, whose failed solves go to the cpu).
    pub sweeps: u32,
    /// The dual method's caps a solve: its iterations (0: the sweeps alone) and the rounds of
    /// drops of its warm start (`QP_DUAL_ITERATIONS`, `QP_DUAL_DROP_ROUNDS`; `u32::MAX`: none).
    pub dual_iterations: u32,
    pub drop_rounds: u32,
}

/// Fewest sweeps a step may be given; a driver that cannot fit them is refused.
const MIN_SWEEPS: u32 = 16;

/// Loop iterations of one dispatch outside its steps, a margin: the module's loops over agents,
/// pairs and Philox rounds are written out (`layout::unroll_loops`), so loading, starting and
/// storing the rollout's records (shaders/swarm.wgsl) runs none.
pub(crate) const DISPATCH_ITERATIONS: u64 = 64;

/// The most loop iterations one step of the kernel runs with a sweep cap of `sweeps` and the
/// dual method's `dual` (`dual_loops`): the step loop's own, one a QP sweep (the pair updates
/// and checks within a sweep are written out), the noise draws (4N: an agent takes 1.9 draws on
/// average in dim 3, and the step only stops early past 4 with a vanishing chance) and the dual
/// method's. A bound for a group of lanes in lockstep, not only for one lane: the sweeps and
/// the dual method's passes are each one loop whose iterations the group takes together, each
/// capped. A step the driver cuts all the same is seen by the kernel and its rollout re-run on
/// the cpu.
pub(crate) fn step_iterations(n: u64, sweeps: u64, dual: u64) -> u64 {
    (1 + sweeps + 4 * n + 1).saturating_add(dual)
}

/// Where a driver limits the loops, the array form's caps a solve (the written-out method keeps
/// its own, `dual::dual_caps`): rounds of drops of the warm start, the last the one that finds
/// none to drop (0.5 drops a solve at N = 32 on the cpu backend), and iterations (1.7 and 2.6 a
/// solve on average at N = 24 and 32 in the f32 replay, BENCHMARKS.md); fewer iterations where
/// they do not fit.
const ARRAY_DROP_ROUNDS: u64 = 4;
const ARRAY_ITERATIONS: u64 = 8;

/// The dual method's caps a solve that a plan starts from: its own where it is written out,
/// else the array form's aimed ones.
fn planned_caps(agents: usize, dim: usize) -> (u64, u64) {
    if super::dual::written_out(agents, dim) {
        super::dual::dual_caps(agents, dim)
    } else {
        (ARRAY_ITERATIONS, ARRAY_DROP_ROUNDS)
    }
}

/// The loop iterations of one of the dual method's iterations. Written out, one pass of its one
/// loop (src/backend/gpu/dual.rs). In the array form (shaders/qp_dual_arrays.wgsl; each loop
/// over the active set at most nN long, its loops over pairs and agents written out): the
/// directions (two solves with R, two subtractions, R·step: 2.5(nN)² + 7.5nN), the step (2nN)
/// and an addition or a drop (1.5(nN)² + 1.5nN; a group in lockstep may run both), and the pass.
fn dual_iteration_loops(agents: usize, dim: usize) -> u64 {
    let nv = (agents * dim) as u64;
    if super::dual::written_out(agents, dim) {
        1
    } else {
        4 * nv * nv + 16 * nv + 16
    }
}

/// The most loop iterations the dual method runs in a solve with `iterations` iterations and
/// `drops` rounds of drops, and the pass that finds no violated constraint. Written out, one
/// pass of its loop each. In the array form also the warm start (at most nN candidates, a
/// column of Cholesky and its addition each), each round of drops and the one that ends them (a
/// solve with R, two scans, a drop), and the answer (its v and its multipliers, two loops of
/// nN).
pub(crate) fn dual_loops(agents: usize, dim: usize, iterations: u64, drops: u64) -> u64 {
    let nv = (agents * dim) as u64;
    if super::dual::written_out(agents, dim) {
        return drops + iterations + 1;
    }
    let warm = nv * (1 + nv * (nv + 1) / 2 + nv);
    let drop = 3 * nv * nv + 6 * nv + 1;
    warm + (drops + 1) * drop + (iterations + 1) * dual_iteration_loops(agents, dim) + 2 * nv
}

/// The plan for `agents` agents in `dim` dimensions over `steps` steps with a sweep cap of `cap`
/// and the QP method `qp` (which decides, given whether the driver limits its loops, where the
/// dual method runs and whether the sweeps stand behind it), on a driver that stops a
/// dispatch's loops after `limit` iterations (`None`: no limit found): the whole horizon in one
/// dispatch and no caps on the dual method but its own where there is no limit; else as many
/// steps as fit with the full sweep cap and the dual method's planned caps (`planned_caps`: the
/// same whatever the steps a dispatch, so that the plan changes no number); else one step with
/// the full sweep cap and the dual iterations that fit; else the steps that fit the full cap
/// without the dual method; else one step with the sweeps that fit.
pub fn plan(
    agents: usize,
    dim: usize,
    steps: usize,
    limit: Option<u32>,
    cap: u32,
    qp: SwarmQp,
) -> Result<Plan, BackendError> {
    if !(1..=QP_MAX_SWEEPS).contains(&cap) {
        return Err(BackendError::Gpu(format!("the QP sweep cap is {cap}: it must be in 1 … {QP_MAX_SWEEPS}")));
    }
    let dual = qp.dual(agents, limit.is_some());
    // The sweeps a step with the dual method.
    let dual_sweeps = if qp.sweeps_behind(agents, dim, limit.is_some()) { cap } else { 0 };
    let n = agents as u64;
    let horizon = steps as u64 + 1;
    let sweeps_alone =
        |steps_per_dispatch: u32, sweeps: u32| Plan { steps_per_dispatch, sweeps, dual_iterations: 0, drop_rounds: 0 };
    let Some(limit) = limit else {
        let steps_per_dispatch = horizon.min(u64::from(u32::MAX)) as u32;
        let (sweeps, unlimited) = if dual { (dual_sweeps, u32::MAX) } else { (cap, 0) };
        return Ok(Plan { steps_per_dispatch, sweeps, dual_iterations: unlimited, drop_rounds: unlimited });
    };
    let room = u64::from(limit).saturating_sub(DISPATCH_ITERATIONS);
    let bare = step_iterations(n, u64::from(cap), 0);
    if dual {
        let (iterations, drop_rounds) = planned_caps(agents, dim);
        let drops = drop_rounds as u32;
        let full = step_iterations(n, u64::from(dual_sweeps), dual_loops(agents, dim, iterations, drop_rounds));
        if room >= full {
            let steps_per_dispatch = (room / full).min(horizon) as u32;
            let dual_iterations = iterations as u32;
            return Ok(Plan { steps_per_dispatch, sweeps: dual_sweeps, dual_iterations, drop_rounds: drops });
        }
        let base = step_iterations(n, u64::from(dual_sweeps), dual_loops(agents, dim, 0, drop_rounds));
        let fit = room.saturating_sub(base) / dual_iteration_loops(agents, dim);
        if room >= base && fit >= 1 {
            let dual_iterations = fit as u32;
            return Ok(Plan { steps_per_dispatch: 1, sweeps: dual_sweeps, dual_iterations, drop_rounds: drops });
        }
    }
    if room >= bare {
        return Ok(sweeps_alone((room / bare).min(horizon) as u32, cap));
    }
    let sweeps = room.saturating_sub(step_iterations(n, 0, 0));
    let least = MIN_SWEEPS.min(cap);
    if sweeps < u64::from(least) {
        return Err(BackendError::Gpu(format!(
            "this adapter stops a dispatch's loops after {limit} iterations, too few for one step of \
             {agents} agents ({least} QP sweeps need {}): use --backend cpu",
            DISPATCH_ITERATIONS + step_iterations(n, u64::from(least), 0)
        )));
    }
    Ok(sweeps_alone(1, sweeps as u32))
}

/// The buffers of one batch.
struct Slot {
    /// N and n: the bind group is of that module's layout.
    agents: usize,
    dim: usize,
    capacity: u32,
    params: wgpu::Buffer,
    out: wgpu::Buffer,
    staging: wgpu::Buffer,
    inits: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

/// The swarm kernels and one set of batch buffers.
pub struct SwarmEngine {
    device: wgpu::Device,
    queue: wgpu::Queue,
    int64: bool,
    opts: GpuOptions,
    errors: ErrorSlot,
    max_groups: u32,
    /// Where the driver stops a dispatch's loops, probed on first use (`Some(None)`: no limit).
    loop_limit: Option<Option<u32>>,
    /// A plan a test takes instead of the one made for the driver.
    #[cfg(test)]
    forced_plan: Option<Plan>,
    /// One module per N and n (the dual method written out for both, or in its array form).
    kernels: HashMap<(usize, usize), Kernel>,
    pipelines: HashMap<([u32; 5], u32, u32, u32), wgpu::ComputePipeline>,
    slot: Option<Slot>,
}

/// Bytes of one batch's buffers: batches of swarm rollouts stay within this. A driver with a
/// loop limit is a software one (lavapipe), where a batch is then a few seconds of work, so
/// progress and checkpoints stay frequent.
fn batch_budget(limited: bool) -> u64 {
    if limited {
        4 << 20
    } else {
        256 << 20
    }
}

impl SwarmEngine {
    /// An engine on the device of the gpu engine (`errors` its error slot).
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, int64: bool, opts: GpuOptions, errors: ErrorSlot) -> Self {
        SwarmEngine {
            device: device.clone(),
            queue: queue.clone(),
            int64,
            opts,
            errors,
            max_groups: device.limits().max_compute_workgroups_per_dimension,
            loop_limit: None,
            #[cfg(test)]
            forced_plan: None,
            kernels: HashMap::new(),
            pipelines: HashMap::new(),
            slot: None,
        }
    }

    /// The driver's loop limit (`None`: none found), probed once.
    pub fn loop_limit(&mut self) -> Result<Option<u32>, BackendError> {
        if self.loop_limit.is_none() {
            let ran = loop_iterations(&self.device, &self.queue)?;
            self.loop_limit = Some((ran < PROBE_ITERATIONS).then_some(ran));
        }
        Ok(self.loop_limit.expect("probed above"))
    }

    /// Takes `limit` as the driver's loop limit instead of probing it: a test runs one horizon
    /// under two plans.
    #[cfg(test)]
    pub fn assume_loop_limit(&mut self, limit: Option<u32>) {
        self.loop_limit = Some(limit);
    }

    /// Takes `plan` for every run instead of planning for the driver: a test runs the dual
    /// method under its own caps one step a dispatch, within lavapipe's limit.
    #[cfg(test)]
    pub fn force_plan(&mut self, plan: Plan) {
        self.forced_plan = Some(plan);
    }

    /// The plan of `sc` on this device.
    pub fn plan(&mut self, sc: &Scenario) -> Result<Plan, BackendError> {
        #[cfg(test)]
        if let Some(p) = self.forced_plan {
            return Ok(p);
        }
        let limit = self.loop_limit()?;
        plan(sc.agents, sc.dim, sc.steps, limit, self.opts.sweeps, self.opts.swarm_qp)
    }

    fn pipeline(&mut self, sc: &Scenario, plan: Plan) -> Result<wgpu::ComputePipeline, BackendError> {
        let shape = GpuParams::new(sc, 0, 0, 0).shape();
        let key = (shape, plan.sweeps, plan.dual_iterations, plan.drop_rounds);
        if !self.pipelines.contains_key(&key) {
            if !self.kernels.contains_key(&(sc.agents, sc.dim)) {
                use wgpu::BufferBindingType as B;
                let kernel = Kernel::new(
                    &self.device,
                    &rollout_module_for(sc.agents, sc.dim, self.int64),
                    "swarm_steps",
                    &[
                        (0, B::Uniform),
                        (1, B::Storage { read_only: false }),
                        (2, B::Storage { read_only: true }),
                        (3, B::Storage { read_only: false }),
                    ],
                )?;
                self.kernels.insert((sc.agents, sc.dim), kernel);
            }
            let kernel = &self.kernels[&(sc.agents, sc.dim)];
            let mut constants: Vec<(&str, f64)> =
                super::layout::SHAPE_OVERRIDES.iter().zip(shape).map(|(&n, v)| (n, f64::from(v))).collect();
            constants.push(("QP_SWEEPS", f64::from(plan.sweeps)));
            constants.push(("QP_DUAL_ITERATIONS", f64::from(plan.dual_iterations)));
            constants.push(("QP_DUAL_DROP_ROUNDS", f64::from(plan.drop_rounds)));
            let pipeline = kernel.pipeline(&self.device, self.opts.workgroup, &constants)?;
            self.pipelines.insert(key, pipeline);
        }
        Ok(self.pipelines[&key].clone())
    }

    /// Rollouts a batch of `agents` agents holds (after the loop probe).
    fn capacity(&self, agents: usize) -> u32 {
        let limits = self.device.limits();
        let per = 4 * (record_words(agents) + init_words(agents) + state_words(agents)) as u64;
        let most =
            limits.max_storage_buffer_binding_size.min(limits.max_buffer_size) / (4 * state_words(agents) as u64);
        let budget = batch_budget(self.loop_limit.flatten().is_some()) / per;
        u64::from(self.opts.batch).min(most).min(budget).clamp(1, u64::from(u32::MAX)) as u32
    }

    fn ensure_slot(&mut self, agents: usize, dim: usize) {
        if self.slot.as_ref().is_some_and(|s| s.agents == agents && s.dim == dim) {
            return;
        }
        let capacity = self.capacity(agents);
        let buffer = |what: &str, words: usize, usage: wgpu::BufferUsages| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(what),
                size: 4 * words as u64 * u64::from(capacity),
                usage,
                mapped_at_creation: false,
            })
        };
        use wgpu::BufferUsages as U;
        let params = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("swarm params"),
            size: std::mem::size_of::<GpuParams>() as u64,
            usage: U::UNIFORM | U::COPY_DST,
            mapped_at_creation: false,
        });
        let out = buffer("swarm summaries", record_words(agents), U::STORAGE | U::COPY_SRC);
        let staging = buffer("swarm readback", record_words(agents), U::MAP_READ | U::COPY_DST);
        let inits = buffer("swarm starts", init_words(agents), U::STORAGE | U::COPY_DST);
        let states = buffer("swarm states", state_words(agents), U::STORAGE);
        let bgl = &self.kernels[&(agents, dim)].bgl;
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("swarm"),
            layout: bgl,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: params.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: out.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: inits.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: states.as_entire_binding() },
            ],
        });
        self.slot = Some(Slot { agents, dim, capacity, params, out, staging, inits, bind });
    }

    /// Runs rollouts `range`, handing each batch (first index, its summaries' words, one
    /// `record_words(sc.agents)` record a rollout) to `each` in order.
    pub fn run(
        &mut self,
        sc: &Scenario,
        range: Range<u64>,
        each: &mut dyn FnMut(u64, &[u32]),
    ) -> Result<(), BackendError> {
        let plan = self.plan(sc)?;
        let pipeline = self.pipeline(sc, plan)?;
        self.ensure_slot(sc.agents, sc.dim);
        let capacity = self.slot.as_ref().expect("made above").capacity;
        let mut first = range.start;
        while first < range.end {
            let count = (range.end - first).min(u64::from(capacity)) as u32;
            // A rollout the driver cut short comes back as a failed solve, re-run on the cpu
            // (shaders/swarm.wgsl): no record is refused here.
            self.batch(sc, &pipeline, plan, first, count, &mut |summaries| {
                each(first, summaries);
                Ok(())
            })?;
            first += u64::from(count);
        }
        Ok(())
    }

    /// One batch: the starts drawn and written, the dispatches of the horizon, the read-back.
    fn batch(
        &self,
        sc: &Scenario,
        pipeline: &wgpu::ComputePipeline,
        plan: Plan,
        first: u64,
        count: u32,
        f: &mut dyn FnMut(&[u32]) -> Result<(), BackendError>,
    ) -> Result<(), BackendError> {
        let s = self.slot.as_ref().expect("made by run");
        self.queue.write_buffer(&s.inits, 0, bytemuck::cast_slice(&starts(sc, first, count)));
        let (gx, gy, row_stride) = grid(count, self.opts.workgroup, self.max_groups);
        let horizon = sc.steps as u32 + 1;
        let bytes = 4 * record_words(sc.agents) as u64 * u64::from(count);
        let mut begin = 0;
        let mut submission = None;
        while begin < horizon {
            let end = begin.saturating_add(plan.steps_per_dispatch).min(horizon);
            let params = GpuParams { step_begin: begin, step_end: end, ..GpuParams::new(sc, first, count, row_stride) };
            self.queue.write_buffer(&s.params, 0, bytemuck::bytes_of(&params));
            let mut enc = encode_dispatch(&self.device, pipeline, &s.bind, (gx, gy), "swarm");
            if end == horizon {
                enc.copy_buffer_to_buffer(&s.out, 0, &s.staging, 0, bytes);
            }
            submission = Some(self.queue.submit([enc.finish()]));
            begin = end;
        }
        let submission = submission.expect("the horizon has a step");
        let mapped = map_for_reading(&s.staging, bytes);
        wait_mapped(&self.device, &self.errors, submission, &mapped)?;
        read_mapped(&s.staging, bytes, f)?
    }
}

/// The start records of rollouts `first .. first + count` (shaders/swarm.wgsl, `inits`): status
/// 0 (drawn) or 1 (no valid start), x₀, goals, in f32 as drawn.
fn starts(sc: &Scenario, first: u64, count: u32) -> Vec<u32> {
    use rayon::prelude::*;
    let (n, words) = (sc.agents, init_words(sc.agents));
    let mut out = vec![0u32; words * count as usize];
    out.par_chunks_exact_mut(words).enumerate().for_each(|(k, rec)| {
        let stream = Stream::new(sc.seed, first + k as u64);
        // On the stack, as the cpu backend draws them (no allocation a rollout).
        let mut x = [[0.0f32; 3]; crate::scenario::MAX_AGENTS];
        let mut g = [[0.0f32; 3]; crate::scenario::MAX_AGENTS];
        let (x, g) = (&mut x[..n], &mut g[..n]);
        let ok = sample_initial_into(&stream, sc.dim, init_shape(sc), sc.min_separation as f32, x, g);
        rec[0] = u32::from(!ok);
        for (a, (xa, ga)) in x.iter().zip(g.iter()).enumerate() {
            for d in 0..3 {
                rec[1 + 3 * a + d] = xa[d].to_bits();
                rec[1 + 3 * n + 3 * a + d] = ga[d].to_bits();
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every plan fits its dispatches into the limit it was made for, takes the whole horizon at
    /// once where there is none, gives the dual method its own caps whatever the steps a
    /// dispatch where they fit, and no sweeps behind it where none are asked for.
    #[test]
    fn plans_fit_the_loop_limit() {
        for agents in [4, 8, 16, 32] {
            let n = agents as u64;
            for qp in [SwarmQp::Sweeps, SwarmQp::Dual, SwarmQp::DualAlone] {
                let (dual, behind) = (qp != SwarmQp::Sweeps, qp != SwarmQp::DualAlone);
                let whole = plan(agents, 2, 50, None, QP_MAX_SWEEPS, qp).unwrap();
                // Every N: written out to nN = 32, the array form beyond.
                let runs = dual;
                let unlimited = if runs { u32::MAX } else { 0 };
                let expected = Plan {
                    steps_per_dispatch: 51,
                    sweeps: if runs && !behind { 0 } else { QP_MAX_SWEEPS },
                    dual_iterations: unlimited,
                    drop_rounds: unlimited,
                };
                assert_eq!(whole, expected);
                for (limit, cap) in [(65_535u32, QP_MAX_SWEEPS), (1 << 20, QP_MAX_SWEEPS), (65_535, 40), (300, 40)] {
                    let p = plan(agents, 2, 50, Some(limit), cap, qp).unwrap();
                    let d = if p.dual_iterations > 0 {
                        dual_loops(agents, 2, u64::from(p.dual_iterations), u64::from(p.drop_rounds))
                    } else {
                        0
                    };
                    let cost = DISPATCH_ITERATIONS
                        + u64::from(p.steps_per_dispatch) * step_iterations(n, u64::from(p.sweeps), d);
                    assert!(cost <= u64::from(limit), "N = {agents}, limit {limit}: {p:?} costs {cost}");
                    let alone = p.dual_iterations > 0 && !behind;
                    assert!(p.sweeps <= cap && p.steps_per_dispatch >= 1, "{p:?}");
                    assert!(if alone { p.sweeps == 0 } else { p.sweeps >= MIN_SWEEPS }, "{p:?}");
                    assert!(dual || p.dual_iterations == 0, "{p:?}");
                    if p.dual_iterations > 0 && p.steps_per_dispatch > 1 {
                        assert_eq!(u64::from(p.dual_iterations), planned_caps(agents, 2).0, "{p:?}");
                    }
                }
            }
        }
        // lavapipe's limit: the array form's loops fit a step at N = 17 (its aimed caps do not:
        // one step a dispatch, fewer iterations), not at N = 32, where its warm start alone
        // would overrun a dispatch and the sweeps run alone.
        let p = plan(17, 2, 50, Some(65_535), QP_MAX_SWEEPS, SwarmQp::Dual).unwrap();
        assert!(p.steps_per_dispatch == 1 && (1..ARRAY_ITERATIONS as u32).contains(&p.dual_iterations), "{p:?}");
        let p = plan(32, 2, 50, Some(65_535), QP_MAX_SWEEPS, SwarmQp::Dual).unwrap();
        assert_eq!((p.dual_iterations, p.sweeps), (0, QP_MAX_SWEEPS), "{p:?}");
        // With `auto`, the dual method alone wherever it is written out (nN ≤ 32: up to N = 16 in
        // dim 2 and N = 10 in dim 3), its array form with the sweeps behind it where its loops
        // fit (to N = 18 in dim 2), the sweeps alone beyond, as the guide says.
        for (agents, dim, runs, behind) in [(4, 2, true, false), (16, 2, true, false), (18, 2, true, true)]
            .into_iter()
            .chain([(19, 2, false, true), (32, 2, false, true)])
            .chain([(10, 3, true, false), (11, 3, true, true)])
        {
            let p = plan(agents, dim, 50, Some(65_535), QP_MAX_SWEEPS, SwarmQp::Auto).unwrap();
            assert_eq!((p.dual_iterations > 0, p.sweeps > 0), (runs, behind), "N = {agents}, dim {dim}: {p:?}");
        }
        for cap in [0, QP_MAX_SWEEPS + 1] {
            let err = plan(8, 2, 50, None, cap, SwarmQp::Dual).unwrap_err().to_string();
            assert!(err.contains("sweep cap") && err.contains(&format!("1 … {QP_MAX_SWEEPS}")), "{err}");
        }
        let err = plan(32, 2, 50, Some(200), QP_MAX_SWEEPS, SwarmQp::Dual).unwrap_err().to_string();
        assert!(err.contains("200") && err.contains("--backend cpu"), "{err}");
    }
}

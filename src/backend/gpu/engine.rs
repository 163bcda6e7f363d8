//! The rollout engine: one batch loop for both kernels (layout::Form). For each batch the host
//! draws the starts (the cpu backend's own draw), the kernel runs the horizon in dispatches of
//! `GpuOptions::steps_per_dispatch` steps, the rollouts' state kept in a buffer between them, and
//! the records come back; two sets of batch buffers, so that while the host draws, reads back and
//! reduces one batch the device computes the next. Memory is O(batch) whatever the number of
//! rollouts.

use super::device::{
    encode_dispatch, grid, map_for_reading, read_mapped, take_error, wait_mapped, watch_errors, ErrorSlot, Kernel,
    Mapped, MAP_WAIT,
};
use super::layout::{Form, GpuParams, SHAPE_OVERRIDES};
use crate::backend::{BackendError, GpuOptions};
use crate::dynamics::init_shape;
use crate::rng::{sample_initial_into, Stream};
use crate::scenario::Scenario;
use std::collections::{HashMap, VecDeque};
use std::ops::Range;

/// The most bytes of device buffers one batch slot holds (records, starts, states and the
/// read-back): the batch is cut to fit.
const BATCH_BYTES: u64 = 256 << 20;

/// The buffers of one batch in flight, made for one kernel form.
struct Slot {
    params: wgpu::Buffer,
    out: wgpu::Buffer,
    staging: wgpu::Buffer,
    inits: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

struct InFlight {
    slot: usize,
    first: u64,
    count: u32,
    submission: wgpu::SubmissionIndex,
    mapped: Mapped,
}

/// Modules, pipelines and two sets of batch buffers, on a caller's device.
pub(crate) struct GpuEngine {
    device: wgpu::Device,
    queue: wgpu::Queue,
    opts: GpuOptions,
    int64: bool,
    max_groups: u32,
    errors: ErrorSlot,
    /// One module per kernel form, built on first use.
    kernels: HashMap<Form, Kernel>,
    /// One pipeline per form and scenario shape (agents, dim, nominal, noise form: the
    /// kernels' specialisation constants), built on first use.
    pipelines: HashMap<(Form, [u32; 4]), wgpu::ComputePipeline>,
    /// The batch slots, for the form and capacity they were made for.
    slots: Vec<Slot>,
    slots_for: Option<(Form, u32)>,
}

impl GpuEngine {
    /// An engine on an existing device and queue (modules compiled per form on first use).
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, opts: GpuOptions) -> Result<Self, BackendError> {
        let limits = device.limits();
        if opts.workgroup == 0 || opts.workgroup > limits.max_compute_invocations_per_workgroup {
            return Err(BackendError::Gpu(format!(
                "workgroup size {}: must be in 1..={} on this adapter",
                opts.workgroup, limits.max_compute_invocations_per_workgroup
            )));
        }
        if opts.steps_per_dispatch == 0 {
            return Err(BackendError::Gpu("steps_per_dispatch 0: must be at least 1".into()));
        }
        Ok(Self {
            device: device.clone(),
            queue: queue.clone(),
            opts,
            int64: opts.int64 && device.features().contains(wgpu::Features::SHADER_INT64),
            max_groups: limits.max_compute_workgroups_per_dimension,
            errors: watch_errors(device),
            kernels: HashMap::new(),
            pipelines: HashMap::new(),
            slots: Vec::new(),
            slots_for: None,
        })
    }

    /// Rollouts a batch of `form` holds: the batch option, within the adapter's buffer limits
    /// and `BATCH_BYTES`.
    pub fn capacity(&self, form: Form) -> u32 {
        let limits = self.device.limits();
        let words = (2 * form.record_words() + form.init_words() + form.state_words()) as u64;
        let largest = 4 * form.state_words().max(form.record_words()).max(form.init_words()) as u64;
        // (The scene's table sits before the starts: once a batch.)
        let table = 4 * form.table_words() as u64;
        let most = (limits.max_storage_buffer_binding_size.min(limits.max_buffer_size) - table) / largest;
        let budget = (BATCH_BYTES - table) / (4 * words);
        u64::from(self.opts.batch).min(most).min(budget).clamp(1, u64::from(u32::MAX)) as u32
    }

    /// The pipeline of `form` for the shape of `sc`.
    fn pipeline(&mut self, form: Form, sc: &Scenario) -> Result<wgpu::ComputePipeline, BackendError> {
        let shape = GpuParams::new(sc, 0, 0, 0).shape();
        if !self.pipelines.contains_key(&(form, shape)) {
            if !self.kernels.contains_key(&form) {
                use wgpu::BufferBindingType as B;
                let kernel = Kernel::new(
                    &self.device,
                    &form.module(self.int64),
                    "rollout",
                    &[
                        (0, B::Uniform),
                        (1, B::Storage { read_only: false }),
                        (2, B::Storage { read_only: true }),
                        (3, B::Storage { read_only: false }),
                    ],
                )?;
                self.kernels.insert(form, kernel);
            }
            let constants: Vec<(&str, f64)> =
                SHAPE_OVERRIDES.iter().zip(shape).map(|(&n, v)| (n, f64::from(v))).collect();
            let pipeline = self.kernels[&form].pipeline(&self.device, self.opts.workgroup, &constants)?;
            self.pipelines.insert((form, shape), pipeline);
        }
        Ok(self.pipelines[&(form, shape)].clone())
    }

    /// Two batch slots of `form` (the last ones kept if they fit).
    fn ensure_slots(&mut self, form: Form) -> u32 {
        let capacity = self.capacity(form);
        if self.slots_for != Some((form, capacity)) {
            let bgl = &self.kernels[&form].bgl;
            self.slots = (0..2).map(|k| make_slot(&self.device, bgl, form, capacity, k)).collect();
            self.slots_for = Some((form, capacity));
        }
        capacity
    }

    /// Runs rollouts `range`, handing each batch (first index, its records' words,
    /// `Form::of(sc).record_words()` a rollout) to `each` in order.
    pub fn rollouts(
        &mut self,
        sc: &Scenario,
        range: Range<u64>,
        each: &mut dyn FnMut(u64, &[u32]),
    ) -> Result<(), BackendError> {
        let form = Form::of(sc);
        let pipeline = self.pipeline(form, sc)?;
        let capacity = self.ensure_slots(form);
        take_error(&self.errors)?;
        let mut next = range.start;
        let mut slot = 0;
        let mut in_flight: VecDeque<InFlight> = VecDeque::new();
        let result = (|| {
            loop {
                while next < range.end && in_flight.len() < self.slots.len() {
                    let count = (range.end - next).min(u64::from(capacity)) as u32;
                    in_flight.push_back(self.submit(&pipeline, form, slot, sc, next, count)?);
                    next += u64::from(count);
                    slot = (slot + 1) % self.slots.len();
                }
                let Some(job) = in_flight.pop_front() else { break };
                wait_mapped(&self.device, &self.errors, job.submission.clone(), &job.mapped)?;
                let bytes = 4 * form.record_words() as u64 * u64::from(job.count);
                read_mapped(&self.slots[job.slot].staging, bytes, |words| each(job.first, words))?;
            }
            Ok(())
        })();
        if result.is_err() {
            // Leave the slots reusable: wait out what is still in flight and unmap it.
            for job in in_flight.drain(..) {
                let _ =
                    self.device.poll(wgpu::PollType::Wait { submission_index: Some(job.submission), timeout: None });
                if let Ok(Ok(())) = job.mapped.recv_timeout(MAP_WAIT) {
                    self.slots[job.slot].staging.unmap();
                }
            }
        }
        result
    }

    /// Rollouts `first .. first + count` on slot `k`: the starts written, the horizon's
    /// dispatches submitted, the records copied to the read-back buffer and its map asked for.
    fn submit(
        &self,
        pipeline: &wgpu::ComputePipeline,
        form: Form,
        k: usize,
        sc: &Scenario,
        first: u64,
        count: u32,
    ) -> Result<InFlight, BackendError> {
        let s = &self.slots[k];
        self.queue.write_buffer(&s.inits, 0, bytemuck::cast_slice(&starts(sc, form, first, count)));
        let (gx, gy, row_stride) = grid(count, self.opts.workgroup, self.max_groups);
        let horizon = sc.steps as u32 + 1;
        let bytes = 4 * form.record_words() as u64 * u64::from(count);
        let mut begin = 0;
        let mut submission = None;
        while begin < horizon {
            let end = begin.saturating_add(self.opts.steps_per_dispatch).min(horizon);
            let params = GpuParams { step_begin: begin, step_end: end, ..GpuParams::new(sc, first, count, row_stride) };
            // (A write lands before the next submission: each dispatch reads its own steps.)
            self.queue.write_buffer(&s.params, 0, bytemuck::bytes_of(&params));
            let mut enc = encode_dispatch(&self.device, pipeline, &s.bind, (gx, gy), "rollouts");
            if end == horizon {
                enc.copy_buffer_to_buffer(&s.out, 0, &s.staging, 0, bytes);
            }
            submission = Some(self.queue.submit([enc.finish()]));
            begin = end;
        }
        let submission = submission.expect("the horizon has a step");
        let mapped = map_for_reading(&s.staging, bytes);
        take_error(&self.errors)?;
        Ok(InFlight { slot: k, first, count, submission, mapped })
    }
}

/// The buffers and bind group of batch slot `k` of `capacity` rollouts of `form`.
fn make_slot(device: &wgpu::Device, bgl: &wgpu::BindGroupLayout, form: Form, capacity: u32, k: usize) -> Slot {
    let buffer = |what: &str, words: usize, usage: wgpu::BufferUsages| {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(&format!("{what} {k}")),
            size: 4 * words as u64 * u64::from(capacity),
            usage,
            mapped_at_creation: false,
        })
    };
    use wgpu::BufferUsages as U;
    let params = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(&format!("params {k}")),
        size: std::mem::size_of::<GpuParams>() as u64,
        usage: U::UNIFORM | U::COPY_DST,
        mapped_at_creation: false,
    });
    let out = buffer("records", form.record_words(), U::STORAGE | U::COPY_SRC);
    let staging = buffer("read-back", form.record_words(), U::MAP_READ | U::COPY_DST);
    let inits = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(&format!("starts {k}")),
        size: 4 * (form.table_words() as u64 + form.init_words() as u64 * u64::from(capacity)),
        usage: U::STORAGE | U::COPY_DST,
        mapped_at_creation: false,
    });
    let states = buffer("states", form.state_words(), U::STORAGE);
    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(&format!("rollouts {k}")),
        layout: bgl,
        entries: &[
            wgpu::BindGroupEntry { binding: 0, resource: params.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 1, resource: out.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 2, resource: inits.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 3, resource: states.as_entire_binding() },
        ],
    });
    Slot { params, out, staging, inits, bind }
}

/// The scene's table (`layout::scene_table`), then the start records of rollouts
/// `first .. first + count` (shaders/step.wgsl, `inits`): status 0 (drawn) or 1 (no valid
/// start), x₀, goals, in f32 as drawn — the cpu backend's own draw (a scene's in f64, rounded),
/// so that both have the same starts and the same init failures.
fn starts(sc: &Scenario, form: Form, first: u64, count: u32) -> Vec<u32> {
    use rayon::prelude::*;
    let (n, slots, words) = (sc.agents, form.agent_slots(), form.init_words());
    let mut out = super::layout::scene_table(sc);
    debug_assert_eq!(out.len(), form.table_words());
    let table = out.len();
    out.resize(table + words * count as usize, 0);
    out[table..].par_chunks_exact_mut(words).enumerate().for_each(|(k, rec)| {
        let stream = Stream::new(sc.seed, first + k as u64);
        // On the stack, as the cpu backend draws them (no allocation a rollout).
        let mut x = [[0.0f32; 3]; crate::scenario::MAX_AGENTS];
        let mut g = [[0.0f32; 3]; crate::scenario::MAX_AGENTS];
        let (x, g) = (&mut x[..n], &mut g[..n]);
        let ok = if sc.has_scene() {
            draw_scene(sc, &stream, x, g)
        } else {
            sample_initial_into(&stream, sc.dim, init_shape(sc), sc.min_separation as f32, x, g)
        };
        rec[0] = u32::from(!ok);
        for (a, (xa, ga)) in x.iter().zip(g.iter()).enumerate() {
            for d in 0..3 {
                rec[1 + 3 * a + d] = xa[d].to_bits();
                rec[1 + 3 * slots + 3 * a + d] = ga[d].to_bits();
            }
        }
    });
    out
}

/// A scene's starts and goals (`dynamics::scene::draw_starts`, in f64) rounded to f32.
fn draw_scene(sc: &Scenario, stream: &Stream, x: &mut [[f32; 3]], g: &mut [[f32; 3]]) -> bool {
    use crate::qp::Vec3;
    let mut xs = [Vec3::ZERO; crate::scenario::MAX_AGENTS];
    let mut gs = [Vec3::ZERO; crate::scenario::MAX_AGENTS];
    let n = x.len();
    let ok = crate::dynamics::scene::draw_starts(sc, stream, &mut xs[..n], &mut gs[..n]);
    let narrow = |v: Vec3| [v.x as f32, v.y as f32, v.z as f32];
    for i in 0..n {
        x[i] = narrow(xs[i]);
        g[i] = narrow(gs[i]);
    }
    ok
}

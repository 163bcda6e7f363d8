//! The rollout engine: shader module and double-buffered batch buffers built once, a pipeline
//! per scenario shape built on first use, then any number of rollouts streamed through them. While the CPU reads back and reduces batch i, the device
//! computes batch i + 1, so memory is O(batch) whatever the number of rollouts.

use super::device::{
    encode_dispatch, grid, map_for_reading, read_mapped, take_error, wait_mapped, watch_errors, whole, ErrorSlot,
    GpuOptions, Kernel, Mapped, MAP_WAIT,
};
use super::layout::{record_flags, rollout_module_for, GpuParams, GpuSummary, FLAG_NEEDS_QP, SHAPE_OVERRIDES};
use super::swarm::SwarmEngine;
use crate::backend::BackendError;
use crate::qp::closed::CLOSED_FORM_AGENTS;
use crate::scenario::{Nominal, Scenario};
use std::collections::{HashMap, VecDeque};
use std::ops::Range;

/// The buffers of one batch in flight. `indices` (binding 2) is only read by an indexed
/// re-run; batch slots carry a 4-byte placeholder.
struct Slot {
    params: wgpu::Buffer,
    out: wgpu::Buffer,
    staging: wgpu::Buffer,
    indices: wgpu::Buffer,
    bind: wgpu::BindGroup,
    capacity: u32,
}

/// A batch slot, or the slot of the re-runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SlotId {
    Batch(usize),
    Rerun,
}

struct InFlight {
    slot: SlotId,
    first: u64,
    count: u32,
    submission: wgpu::SubmissionIndex,
    mapped: Mapped,
}

/// Shader, layouts, pipelines and two sets of batch buffers, on a caller's device.
pub struct GpuEngine {
    device: wgpu::Device,
    queue: wgpu::Queue,
    /// The N ≤ 3 kernel.
    kernel: Kernel,
    /// The kernels for N > 3 (swarm.rs), built on first use.
    swarm: SwarmEngine,
    /// One pipeline per scenario shape (agents, dim, nominal, init, noise form) and kernel
    /// (fast or full), built on first use: the kernel's specialisation constants.
    pipelines: HashMap<([u32; 5], bool), wgpu::ComputePipeline>,
    slots: Vec<Slot>,
    /// Buffers of the re-runs of flagged rollouts, grown on demand.
    rerun: Option<Slot>,
    capacity: u32,
    workgroup: u32,
    speculate: bool,
    /// Rollouts re-run by the full kernel after the fast one flagged them, since creation.
    reruns: u64,
    max_groups: u32,
    errors: ErrorSlot,
}

const SUMMARY: u64 = std::mem::size_of::<GpuSummary>() as u64;
/// 32-bit words of one rollout's summary in the N ≤ 3 kernel.
const WORDS: usize = std::mem::size_of::<GpuSummary>() / 4;

impl GpuEngine {
    /// An engine on an existing device and queue (shaders compiled per scenario shape on first use).
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue, opts: GpuOptions) -> Result<Self, BackendError> {
        let limits = device.limits();
        if opts.workgroup == 0 || opts.workgroup > limits.max_compute_invocations_per_workgroup {
            return Err(BackendError::Gpu(format!(
                "workgroup size {}: must be in 1..={} on this adapter",
                opts.workgroup, limits.max_compute_invocations_per_workgroup
            )));
        }
        let most = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        let capacity = u64::from(opts.batch.max(1)).min(most / SUMMARY) as u32;
        let errors = watch_errors(device);
        let int64 = opts.int64 && device.features().contains(wgpu::Features::SHADER_INT64);
        let kernel = Kernel::new(
            device,
            &rollout_module_for(CLOSED_FORM_AGENTS, 2, int64),
            "rollout",
            &[
                (0, wgpu::BufferBindingType::Uniform),
                (1, wgpu::BufferBindingType::Storage { read_only: false }),
                (2, wgpu::BufferBindingType::Storage { read_only: true }),
            ],
        )?;
        let slots = (0..2).map(|k| make_slot(device, &kernel.bgl, &format!("{k}"), capacity, false)).collect();
        take_error(&errors)?;
        Ok(Self {
            device: device.clone(),
            queue: queue.clone(),
            kernel,
            swarm: SwarmEngine::new(device, queue, int64, opts, errors.clone()),
            pipelines: HashMap::new(),
            slots,
            rerun: None,
            capacity,
            workgroup: opts.workgroup,
            speculate: opts.speculate,
            reruns: 0,
            max_groups: limits.max_compute_workgroups_per_dimension,
            errors,
        })
    }

    /// Rollouts per batch (N ≤ 3) after the adapter's limits.
    pub fn capacity(&self) -> u32 {
        self.capacity
    }

    /// Rollouts that the fast kernel flagged and the full kernel re-ran, since creation.
    pub fn reruns(&self) -> u64 {
        self.reruns
    }

    /// The pipeline for `shape`, the fast kernel where `fast`.
    fn pipeline(&mut self, shape: [u32; 5], fast: bool) -> Result<wgpu::ComputePipeline, BackendError> {
        if !self.pipelines.contains_key(&(shape, fast)) {
            let mut constants: Vec<(&str, f64)> =
                SHAPE_OVERRIDES.iter().zip(shape).map(|(&n, v)| (n, f64::from(v))).collect();
            constants.push(("SPECULATE", if fast { 1.0 } else { 0.0 }));
            let pipeline = self.kernel.pipeline(&self.device, self.workgroup, &constants)?;
            self.pipelines.insert((shape, fast), pipeline);
        }
        Ok(self.pipelines[&(shape, fast)].clone())
    }

    /// The swarm engine, for a test that fixes its dispatch plan.
    #[cfg(test)]
    pub fn swarm_engine(&mut self) -> &mut SwarmEngine {
        &mut self.swarm
    }

    /// Runs rollouts `range`, handing each batch (first index, its summaries' words, one
    /// `layout::record_words(sc.agents)` record a rollout) to `each` in order.
    pub fn run(
        &mut self,
        sc: &Scenario,
        range: Range<u64>,
        each: &mut dyn FnMut(u64, &[u32]),
    ) -> Result<(), BackendError> {
        if sc.agents > CLOSED_FORM_AGENTS {
            return self.swarm.run(sc, range, each);
        }
        let shape = GpuParams::new(sc, 0, 0, 0).shape();
        let full = self.pipeline(shape, false)?;
        // The fast kernel applies where u_nom = 0: its test, every b_ij ≤ 0, is the QP's fast path.
        let speculate = self.speculate && sc.nominal == Nominal::Zero;
        let first_kernel = if speculate { self.pipeline(shape, true)? } else { full.clone() };
        let words = WORDS;
        let mut next = range.start;
        let mut slot = 0;
        let mut in_flight: VecDeque<InFlight> = VecDeque::new();
        let mut rerun: Option<InFlight> = None;
        let result = (|| {
            loop {
                self.top_up(&first_kernel, sc, range.end, &mut next, &mut slot, &mut in_flight)?;
                let Some(job) = in_flight.pop_front() else { break };
                self.wait(&job)?;
                let flagged = self.read(&job, |summaries| {
                    whole(summaries, words)?;
                    // Only the fast kernel flags rollouts: no scan of the batch otherwise.
                    let flagged: Vec<u32> = if speculate {
                        (0..job.count)
                            .filter(|&i| record_flags(&summaries[i as usize * words..][..words]) & FLAG_NEEDS_QP != 0)
                            .collect()
                    } else {
                        Vec::new()
                    };
                    if flagged.is_empty() {
                        each(job.first, summaries);
                        return Ok(None);
                    }
                    Ok::<_, BackendError>(Some((summaries.to_vec(), flagged)))
                })??;
                let Some((mut summaries, flagged)) = flagged else { continue };
                // Re-run the flagged rollouts with the full kernel; the freed slot takes the next
                // batch meanwhile, so that the device is not left idle while they run.
                let count = flagged.len() as u32;
                self.reruns += u64::from(count);
                self.ensure_rerun(count);
                self.queue.write_buffer(&self.slot(SlotId::Rerun).indices, 0, bytemuck::cast_slice(&flagged));
                rerun = Some(self.submit(&full, SlotId::Rerun, sc, job.first, count)?);
                self.top_up(&first_kernel, sc, range.end, &mut next, &mut slot, &mut in_flight)?;
                let again = rerun.as_ref().expect("submitted above");
                self.wait(again)?;
                self.read(again, |redone| {
                    whole(redone, words)?;
                    for (&i, r) in flagged.iter().zip(redone.chunks_exact(words)) {
                        summaries[i as usize * words..][..words].copy_from_slice(r);
                    }
                    Ok::<(), BackendError>(())
                })??;
                rerun = None;
                each(job.first, &summaries);
            }
            Ok(())
        })();
        if result.is_err() {
            // Leave the slots reusable: wait out what is still in flight and unmap it.
            for job in in_flight.drain(..).chain(rerun) {
                let _ =
                    self.device.poll(wgpu::PollType::Wait { submission_index: Some(job.submission), timeout: None });
                if let Ok(Ok(())) = job.mapped.recv_timeout(MAP_WAIT) {
                    self.slot(job.slot).staging.unmap();
                }
            }
        }
        result
    }

    fn slot(&self, id: SlotId) -> &Slot {
        match id {
            SlotId::Batch(k) => &self.slots[k],
            SlotId::Rerun => self.rerun.as_ref().expect("the re-run slot is allocated before use"),
        }
    }

    /// A re-run slot that holds `count` rollouts (none is in flight when this is called).
    fn ensure_rerun(&mut self, count: u32) {
        if self.rerun.as_ref().is_none_or(|r| r.capacity < count) {
            let capacity = count.next_power_of_two().max(1024).min(self.capacity).max(count);
            self.rerun = Some(make_slot(&self.device, &self.kernel.bgl, "re-run", capacity, true));
        }
    }

    /// Submits batches until every batch slot is busy or the range is done.
    fn top_up(
        &self,
        pipeline: &wgpu::ComputePipeline,
        sc: &Scenario,
        end: u64,
        next: &mut u64,
        slot: &mut usize,
        in_flight: &mut VecDeque<InFlight>,
    ) -> Result<(), BackendError> {
        while *next < end && in_flight.len() < self.slots.len() {
            let count = (end - *next).min(u64::from(self.capacity)) as u32;
            in_flight.push_back(self.submit(pipeline, SlotId::Batch(*slot), sc, *next, count)?);
            *next += u64::from(count);
            *slot = (*slot + 1) % self.slots.len();
        }
        Ok(())
    }

    /// Rollouts `first .. first + count` on slot `id` (on the re-run slot: `first` plus the
    /// offsets already written to its index buffer), results copied to its staging buffer.
    fn submit(
        &self,
        pipeline: &wgpu::ComputePipeline,
        id: SlotId,
        sc: &Scenario,
        first: u64,
        count: u32,
    ) -> Result<InFlight, BackendError> {
        let s = self.slot(id);
        let (gx, gy, row_stride) = grid(count, self.workgroup, self.max_groups);
        let params =
            GpuParams { indexed: u32::from(id == SlotId::Rerun), ..GpuParams::new(sc, first, count, row_stride) };
        self.queue.write_buffer(&s.params, 0, bytemuck::bytes_of(&params));
        let mut enc = encode_dispatch(&self.device, pipeline, &s.bind, (gx, gy), "rollouts");
        let bytes = u64::from(count) * SUMMARY;
        enc.copy_buffer_to_buffer(&s.out, 0, &s.staging, 0, bytes);
        let submission = self.queue.submit([enc.finish()]);
        let mapped = map_for_reading(&s.staging, bytes);
        take_error(&self.errors)?;
        Ok(InFlight { slot: id, first, count, submission, mapped })
    }

    /// Waits until `job` is done and its staging buffer mapped.
    fn wait(&self, job: &InFlight) -> Result<(), BackendError> {
        wait_mapped(&self.device, &self.errors, job.submission.clone(), &job.mapped)
    }

    /// Hands the summary words of a finished `job` to `f`, then unmaps its staging buffer.
    fn read<R>(&self, job: &InFlight, f: impl FnOnce(&[u32]) -> R) -> Result<R, BackendError> {
        read_mapped(&self.slot(job.slot).staging, u64::from(job.count) * SUMMARY, f)
    }
}

/// The buffers and bind group of a slot of `capacity` rollouts; an index buffer of that size
/// where `indexed` (the re-run slot), else a placeholder.
fn make_slot(device: &wgpu::Device, bgl: &wgpu::BindGroupLayout, label: &str, capacity: u32, indexed: bool) -> Slot {
    let bytes = u64::from(capacity) * SUMMARY;
    let buffer = |what: &str, size: u64, usage: wgpu::BufferUsages| {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(&format!("{what} {label}")),
            size,
            usage,
            mapped_at_creation: false,
        })
    };
    use wgpu::BufferUsages as U;
    let params = buffer("params", std::mem::size_of::<GpuParams>() as u64, U::UNIFORM | U::COPY_DST);
    let out = buffer("summaries", bytes, U::STORAGE | U::COPY_SRC);
    let staging = buffer("readback", bytes, U::MAP_READ | U::COPY_DST);
    let index_buffer = buffer("indices", if indexed { u64::from(capacity) * 4 } else { 4 }, U::STORAGE | U::COPY_DST);
    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(&format!("bind {label}")),
        layout: bgl,
        entries: &[
            wgpu::BindGroupEntry { binding: 0, resource: params.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 1, resource: out.as_entire_binding() },
            wgpu::BindGroupEntry { binding: 2, resource: index_buffer.as_entire_binding() },
        ],
    });
    Slot { params, out, staging, indices: index_buffer, bind, capacity }
}

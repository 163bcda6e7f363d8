//! Runs the test entry points of shaders/checks.wgsl on a device: the WGSL Philox and QP on
//! host-supplied inputs, so tests (and `psicert adapters --check`) can compare them with their
//! CPU twins on the adapter itself.

use super::device::{compute_pipeline, grid, watch_errors};
use super::layout::{checks_module_for, GpuKatCase};
#[cfg(test)]
use super::layout::{GpuQpAnswer, GpuQpCase};
use crate::backend::BackendError;
use bytemuck::Pod;

const WORKGROUP: u32 = 64;

/// Runs `entry` (bindings `bind_in`, `bind_in + 1`) on `input`, returning one `O` per input;
/// with 64-bit integers where the device has them.
fn run_entry<I: Pod, O: Pod>(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    entry: &str,
    bind_in: u32,
    input: &[I],
) -> Result<Vec<O>, BackendError> {
    run_entry_with(device, queue, entry, bind_in, input, device.features().contains(wgpu::Features::SHADER_INT64))
}

fn run_entry_with<I: Pod, O: Pod>(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    entry: &str,
    bind_in: u32,
    input: &[I],
    int64: bool,
) -> Result<Vec<O>, BackendError> {
    run_entry_in(device, queue, &checks_module_for(int64), entry, bind_in, input, input.len())
}

/// Runs `entry` of module `source` on `input`, returning `outputs` values of `O` (one invocation
/// an output).
fn run_entry_in<I: Pod, O: Pod>(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    source: &str,
    entry: &str,
    bind_in: u32,
    input: &[I],
    outputs: usize,
) -> Result<Vec<O>, BackendError> {
    let errors = watch_errors(device);
    let (pipeline, bgl) = compute_pipeline(
        device,
        source,
        entry,
        &[
            (bind_in, wgpu::BufferBindingType::Storage { read_only: true }),
            (bind_in + 1, wgpu::BufferBindingType::Storage { read_only: false }),
        ],
        WORKGROUP,
    )?;
    let in_bytes = std::mem::size_of_val(input) as u64;
    let out_bytes = (outputs * std::mem::size_of::<O>()) as u64;
    let buf = |label: &str, size: u64, usage: wgpu::BufferUsages| {
        device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size, usage, mapped_at_creation: false })
    };
    let src = buf("check in", in_bytes, wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST);
    let dst = buf("check out", out_bytes, wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC);
    let read = buf("check read", out_bytes, wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
    queue.write_buffer(&src, 0, bytemuck::cast_slice(input));
    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(entry),
        layout: &bgl,
        entries: &[
            wgpu::BindGroupEntry { binding: bind_in, resource: src.as_entire_binding() },
            wgpu::BindGroupEntry { binding: bind_in + 1, resource: dst.as_entire_binding() },
        ],
    });
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(entry) });
    {
        let mut pass =
            enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(entry), timestamp_writes: None });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind, &[]);
        let (gx, _, _) = grid(outputs as u32, WORKGROUP, u32::MAX);
        pass.dispatch_workgroups(gx, 1, 1);
    }
    enc.copy_buffer_to_buffer(&dst, 0, &read, 0, out_bytes);
    queue.submit([enc.finish()]);
    let (tx, rx) = std::sync::mpsc::channel();
    read.map_async(wgpu::MapMode::Read, .., move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| BackendError::Gpu(format!("waiting for the device: {e}")))?;
    rx.recv()
        .map_err(|_| BackendError::Gpu("map callback never ran".into()))?
        .map_err(|e| BackendError::Gpu(format!("reading results back: {e}")))?;
    let out = {
        let view = read.get_mapped_range(..).map_err(|e| BackendError::Gpu(format!("reading results back: {e}")))?;
        bytemuck::cast_slice::<u8, O>(&view).to_vec()
    };
    read.unmap();
    if let Some(e) = errors.lock().ok().and_then(|mut e| e.take()) {
        return Err(BackendError::Gpu(e));
    }
    Ok(out)
}

/// Philox4x32-10 of each (counter, key) computed by the WGSL twin.
pub fn philox_kat(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    cases: &[GpuKatCase],
) -> Result<Vec<[u32; 4]>, BackendError> {
    run_entry(device, queue, "philox_kat", 0, cases)
}

/// Loop iterations the driver runs of a loop of `PROBE_ITERATIONS`: all of them, or fewer
/// where it bounds the iterations of a kernel (lavapipe: 65 535 an invocation group), which
/// bounds the horizon a gpu run reaches (the engine fails a run whose loops were cut).
pub fn loop_iterations(device: &wgpu::Device, queue: &wgpu::Queue) -> Result<u32, BackendError> {
    Ok(run_entry::<u32, u32>(device, queue, "loop_probe", 6, &[PROBE_ITERATIONS])?[0])
}

/// The loop length `loop_iterations` tries.
pub const PROBE_ITERATIONS: u32 = 1_000_000;

/// `philox_kat` without 64-bit integers (int32.wgsl), whatever the device has.
#[cfg(test)]
pub fn philox_kat_emulated(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    cases: &[GpuKatCase],
) -> Result<Vec<[u32; 4]>, BackendError> {
    run_entry_with(device, queue, "philox_kat", 0, cases, false)
}

/// The shader's noise acceptance test Σ m_d² ≤ 2⁴⁶ on each (m_0, m_1, m_2, unused): 1 = inside.
#[cfg(test)]
pub fn ball_check(device: &wgpu::Device, queue: &wgpu::Queue, cases: &[[i32; 4]]) -> Result<Vec<u32>, BackendError> {
    run_entry(device, queue, "ball_check", 4, cases)
}

/// `ball_check` without 64-bit integers (int32.wgsl), whatever the device has.
#[cfg(test)]
pub fn ball_check_emulated(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    cases: &[[i32; 4]],
) -> Result<Vec<u32>, BackendError> {
    run_entry_with(device, queue, "ball_check", 4, cases, false)
}

/// The in-shader closed-form QP on each instance.
#[cfg(test)]
pub fn qp_batch(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    cases: &[GpuQpCase],
) -> Result<Vec<GpuQpAnswer>, BackendError> {
    run_entry(device, queue, "qp_batch", 2, cases)
}

/// The general kernel's QP (shaders/qp_general.wgsl, in the general module of `form`)
/// on each case, as words (shaders/qp_general_check.wgsl lays them out): the answers' words.
#[cfg(test)]
pub fn qp_general_batch(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    form: super::layout::Form,
    cases: &[u32],
    answer_words: usize,
    count: usize,
) -> Result<Vec<u32>, BackendError> {
    let int64 = device.features().contains(wgpu::Features::SHADER_INT64);
    let source = super::layout::general_check_module(form, int64);
    run_entry_in(device, queue, &source, "qp_general_batch", 4, cases, answer_words * count)
}

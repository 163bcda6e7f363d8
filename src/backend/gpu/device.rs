//! The device plumbing the engine (engine.rs) and the test entry points (checks.rs) share:
//! errors caught instead of panicked on, shader modules and pipelines, the workgroup grid, one
//! dispatch, the read-back.

use crate::backend::BackendError;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};

/// How long to wait for a map callback once its submission is done.
pub(super) const MAP_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

/// Errors raised by the device outside any error scope (validation, out of memory, device
/// lost) are recorded here instead of panicking, and turned into a `BackendError`.
pub type ErrorSlot = Arc<Mutex<Option<String>>>;

pub fn take_error(slot: &ErrorSlot) -> Result<(), BackendError> {
    match slot.lock().ok().and_then(|mut e| e.take()) {
        Some(msg) => Err(BackendError::Gpu(msg)),
        None => Ok(()),
    }
}

/// Installs error and device-lost handlers that record into a fresh slot.
pub(crate) fn watch_errors(device: &wgpu::Device) -> ErrorSlot {
    let slot: ErrorSlot = Arc::new(Mutex::new(None));
    let s = slot.clone();
    device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
        if let Ok(mut g) = s.lock() {
            g.get_or_insert_with(|| e.to_string());
        }
    }));
    let s = slot.clone();
    device.set_device_lost_callback(move |reason, msg| {
        if let Ok(mut g) = s.lock() {
            g.get_or_insert_with(|| format!("device lost ({reason:?}): {msg}"));
        }
    });
    slot
}

/// A compute pipeline for `entry` of WGSL `source` with storage/uniform `bindings`; shader and
/// pipeline errors are caught in an error scope and returned, not panicked on.
pub fn compute_pipeline(
    device: &wgpu::Device,
    source: &str,
    entry: &str,
    bindings: &[(u32, wgpu::BufferBindingType)],
    workgroup: u32,
) -> Result<(wgpu::ComputePipeline, wgpu::BindGroupLayout), BackendError> {
    let kernel = Kernel::new(device, source, entry, bindings)?;
    let pipeline = kernel.pipeline(device, workgroup, &[])?;
    Ok((pipeline, kernel.bgl))
}

/// A compiled shader module and its layouts, from which pipelines are specialised.
pub(super) struct Kernel {
    module: wgpu::ShaderModule,
    pub(super) bgl: wgpu::BindGroupLayout,
    layout: wgpu::PipelineLayout,
    entry: String,
}

impl Kernel {
    pub(super) fn new(
        device: &wgpu::Device,
        source: &str,
        entry: &str,
        bindings: &[(u32, wgpu::BufferBindingType)],
    ) -> Result<Self, BackendError> {
        let module = Self::module(device, source, entry)?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings
            .iter()
            .map(|&(binding, ty)| wgpu::BindGroupLayoutEntry {
                binding,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: false, min_binding_size: None },
                count: None,
            })
            .collect();
        let bgl =
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(entry), entries: &entries });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(entry),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(BackendError::Gpu(format!("shader `{entry}` failed to compile: {e}")));
        }
        Ok(Self { module, bgl, layout, entry: entry.to_string() })
    }

    /// A shader module of `source`, its errors returned.
    fn module(device: &wgpu::Device, source: &str, entry: &str) -> Result<wgpu::ShaderModule, BackendError> {
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(entry),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(BackendError::Gpu(format!("shader `{entry}` failed to compile: {e}")));
        }
        Ok(module)
    }

    /// The pipeline with workgroup size `workgroup` and the pipeline-overridable `constants`.
    pub(super) fn pipeline(
        &self,
        device: &wgpu::Device,
        workgroup: u32,
        constants: &[(&str, f64)],
    ) -> Result<wgpu::ComputePipeline, BackendError> {
        let entry = self.entry.as_str();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut all = vec![("WORKGROUP_SIZE", f64::from(workgroup))];
        all.extend_from_slice(constants);
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&self.layout),
            module: &self.module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants: &all,
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(BackendError::Gpu(format!("shader `{entry}` failed to compile: {e}")));
        }
        Ok(pipeline)
    }
}

/// Workgroup grid for `count` invocations: (x, y) and the invocations per row of the grid.
pub(crate) fn grid(count: u32, workgroup: u32, max_per_dim: u32) -> (u32, u32, u32) {
    let groups = count.div_ceil(workgroup);
    if groups <= max_per_dim {
        (groups.max(1), 1, groups.max(1) * workgroup)
    } else {
        (max_per_dim, groups.div_ceil(max_per_dim), max_per_dim * workgroup)
    }
}

/// An encoder with one compute pass: `pipeline` over a (gx, gy) grid of workgroups.
pub(super) fn encode_dispatch(
    device: &wgpu::Device,
    pipeline: &wgpu::ComputePipeline,
    bind: &wgpu::BindGroup,
    (gx, gy): (u32, u32),
    label: &str,
) -> wgpu::CommandEncoder {
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
    {
        let mut pass =
            enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(label), timestamp_writes: None });
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, bind, &[]);
        pass.dispatch_workgroups(gx, gy, 1);
    }
    enc
}

/// The answer to a map request.
pub(super) type Mapped = mpsc::Receiver<Result<(), wgpu::BufferAsyncError>>;

/// Asks for the first `bytes` of `staging` to be mapped once the work submitted is done.
pub(super) fn map_for_reading(staging: &wgpu::Buffer, bytes: u64) -> Mapped {
    let (tx, rx) = mpsc::channel();
    staging.map_async(wgpu::MapMode::Read, ..bytes, move |r| {
        let _ = tx.send(r);
    });
    rx
}

/// Waits for `submission`, then for the map asked for by `map_for_reading`.
pub(super) fn wait_mapped(
    device: &wgpu::Device,
    errors: &ErrorSlot,
    submission: wgpu::SubmissionIndex,
    mapped: &Mapped,
) -> Result<(), BackendError> {
    device
        .poll(wgpu::PollType::Wait { submission_index: Some(submission), timeout: None })
        .map_err(|e| BackendError::Gpu(format!("waiting for the device: {e}")))?;
    take_error(errors)?;
    // poll has waited for the submission, so the map callback has run (or never will).
    match mapped.recv_timeout(MAP_WAIT) {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(BackendError::Gpu(format!("reading results back: {e}"))),
        Err(_) => Err(BackendError::Gpu("reading results back: the map callback never ran".into())),
    }
}

/// Hands the first `bytes` of the mapped `staging`, as words, to `f`, then unmaps it.
pub(super) fn read_mapped<R>(
    staging: &wgpu::Buffer,
    bytes: u64,
    f: impl FnOnce(&[u32]) -> R,
) -> Result<R, BackendError> {
    let r = {
        let view =
            staging.get_mapped_range(..bytes).map_err(|e| BackendError::Gpu(format!("reading results back: {e}")))?;
        f(bytemuck::cast_slice(&view))
    };
    staging.unmap();
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::grid;

    /// Every index 0..count is covered exactly once by i = gid.x + gid.y · row_stride (the
    /// kernel's mapping), including grids that spill into the second dimension.
    #[test]
    fn grid_covers_every_rollout_once() {
        for (count, wg, max) in [(1, 64, 65535), (64, 64, 65535), (1000, 64, 3), (4097, 32, 7), (100, 1, 9)] {
            let (gx, gy, stride) = grid(count, wg, max);
            assert!(gx <= max && stride == gx * wg);
            let mut seen = vec![0u8; count as usize];
            for y in 0..gy {
                for x in 0..gx * wg {
                    let i = x + y * stride;
                    if i < count {
                        seen[i as usize] += 1;
                    }
                }
            }
            assert!(seen.iter().all(|&c| c == 1), "count {count}, wg {wg}, max {max}");
        }
    }
}

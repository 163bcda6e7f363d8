//! What a few kinds of memory access cost an invocation on the adapter psicert picks, against
//! register arithmetic: the figures behind the swarm kernel's mapping (an invocation per rollout,
//! its state in registers) rather than a workgroup per rollout with its state in workgroup
//! memory and barriers between the steps of the method (docs/design.md §2.2).
//!
//! `cargo run --release --example lane_costs [WORKGROUP_SIZE ...]` prints, per kind and
//! workgroup size, the nanoseconds one body costs one invocation (the time of a dispatch of
//! L iterations of UNROLL bodies less that of the same dispatch with none, over L·UNROLL and
//! the invocations) and that cost over the register loop's.

use psicert::backend::gpu::open_device;
use std::time::Instant;

/// Invocations a dispatch: enough to fill every core of a software adapter many times.
const INVOCATIONS: u32 = 1 << 15;
/// Loop iterations of a timed dispatch (lavapipe stops a dispatch's loops at 65 535).
const ITERATIONS: u32 = 4_096;
/// Words of the workgroup and private arrays.
const WORDS: u32 = 1024;

/// The loop bodies timed: each adds one value to a running sum, so the load or store is what
/// differs.
const KINDS: [(&str, &str); 6] = [
    ("registers", "acc = acc * 0.9999 + x; x = x + 1.0;"),
    ("workgroup load", "acc = acc * 0.9999 + wg[(lid + j * W) & (WORDS - 1u)];"),
    ("workgroup store", "wg[(lid + j * W) & (WORDS - 1u)] = acc; acc = acc * 0.9999 + 1.0;"),
    ("load + barrier", "acc = acc * 0.9999 + wg[(lid + j) & (WORDS - 1u)]; workgroupBarrier();"),
    ("private load", "acc = acc * 0.9999 + pa[(lid + j * 7u) & (WORDS - 1u)];"),
    ("private store", "pa[(lid + j * 7u) & (WORDS - 1u)] = acc; acc = acc * 0.9999 + 1.0;"),
];

/// Copies of the body a loop iteration, so that the loop's own cost is spread thin.
const UNROLL: u32 = 8;

fn source(body: &str, size: u32) -> String {
    let body: String = (0..UNROLL).map(|c| format!("{{ let j = i * {UNROLL}u + {c}u; {body} }}")).collect();
    format!(
        "const W: u32 = {size}u;
const WORDS: u32 = {WORDS}u;
@group(0) @binding(0) var<storage, read_write> out: array<f32>;
@group(0) @binding(1) var<uniform> count: vec4<u32>;
var<workgroup> wg: array<f32, WORDS>;
@compute @workgroup_size({size})
fn main(@builtin(global_invocation_id) g: vec3<u32>, @builtin(local_invocation_index) lid: u32) {{
    var pa: array<f32, WORDS>;
    for (var k = lid; k < WORDS; k = k + W) {{ wg[k] = f32(k); }}
    for (var k = 0u; k < WORDS; k = k + 1u) {{ pa[k] = f32(k ^ lid); }}
    workgroupBarrier();
    var acc = f32(g.x);
    var x = 0.5;
    for (var i = 0u; i < count.x; i = i + 1u) {{ {body} }}
    out[g.x] = acc + x + pa[(lid * 5u) & (WORDS - 1u)] + wg[(lid * 3u) & (WORDS - 1u)];
}}
"
    )
}

fn main() {
    let (device, queue, info) = open_device().expect("a wgpu adapter");
    let limits = device.limits();
    let most = limits.max_compute_invocations_per_workgroup.min(limits.max_compute_workgroup_size_x).min(WORDS);
    let mut sizes = Vec::new();
    for a in std::env::args().skip(1) {
        match a.parse::<u32>() {
            Ok(s) if s.is_power_of_two() && s <= most => sizes.push(s),
            _ => {
                eprintln!("lane_costs: workgroup size `{a}`: must be a power of two in 1 ..= {most}");
                std::process::exit(2);
            }
        }
    }
    if sizes.is_empty() {
        sizes = vec![8, 32, 64];
    }
    println!("adapter: {} ({:?})", info.name, info.device_type);
    let out = device.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: u64::from(INVOCATIONS) * 4,
        usage: wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    let counts: Vec<wgpu::Buffer> = [0u32, ITERATIONS]
        .iter()
        .map(|&l| {
            let b = device.create_buffer(&wgpu::BufferDescriptor {
                label: None,
                size: 16,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            queue.write_buffer(&b, 0, bytemuck::cast_slice(&[l, 0, 0, 0]));
            b
        })
        .collect();
    println!("{:<16} {:>6} {:>12} {:>12}", "kind", "size", "ns/body", "/ registers");
    for &size in &sizes {
        let mut base = f64::NAN;
        for (name, body) in KINDS {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(source(body, size).into()),
            });
            let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            });
            let binds: Vec<wgpu::BindGroup> = counts
                .iter()
                .map(|c| {
                    device.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: None,
                        layout: &pipeline.get_bind_group_layout(0),
                        entries: &[
                            wgpu::BindGroupEntry { binding: 0, resource: out.as_entire_binding() },
                            wgpu::BindGroupEntry { binding: 1, resource: c.as_entire_binding() },
                        ],
                    })
                })
                .collect();
            let time = |bind: &wgpu::BindGroup| {
                let mut best = f64::INFINITY;
                for _ in 0..3 {
                    let mut enc = device.create_command_encoder(&Default::default());
                    {
                        let mut pass = enc.begin_compute_pass(&Default::default());
                        pass.set_pipeline(&pipeline);
                        pass.set_bind_group(0, bind, &[]);
                        pass.dispatch_workgroups(INVOCATIONS / size, 1, 1);
                    }
                    let t = Instant::now();
                    let sub = queue.submit([enc.finish()]);
                    device.poll(wgpu::PollType::Wait { submission_index: Some(sub), timeout: None }).expect("wait");
                    best = best.min(t.elapsed().as_secs_f64());
                }
                best
            };
            let empty = time(&binds[0]);
            let full = time(&binds[1]);
            let ns = (full - empty) * 1e9 / f64::from(ITERATIONS * UNROLL) / f64::from(INVOCATIONS);
            if name == "registers" {
                base = ns;
            }
            println!("{name:<16} {size:>6} {ns:>12.3} {:>12.1}", ns / base);
        }
    }
}

//! Every WGSL file parsed and validated by naga — no adapter needed — and the WGSL struct
//! layouts checked against their `#[repr(C)]` Rust mirrors.

use crate::backend::gpu::layout::*;
use wgpu::naga;

fn validate(name: &str, source: &str) -> naga::Module {
    validate_with(name, source, naga::valid::Capabilities::default())
}

fn validate_with(name: &str, source: &str, caps: naga::valid::Capabilities) -> naga::Module {
    let module =
        naga::front::wgsl::parse_str(source).unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(source)));
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(source)));
    module
}

fn struct_size(module: &naga::Module, name: &str) -> u32 {
    module
        .types
        .iter()
        .find_map(|(_, ty)| match &ty.inner {
            naga::TypeInner::Struct { span, .. } if ty.name.as_deref() == Some(name) => Some(*span),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no struct {name}"))
}

#[test]
fn rollout_module_validates_and_layouts_match() {
    let m = validate("rollout module", &rollout_module());
    assert_eq!(struct_size(&m, "Params") as usize, std::mem::size_of::<GpuParams>());
    assert_eq!(struct_size(&m, "Summary") as usize, std::mem::size_of::<GpuSummary>());
    assert!(m.entry_points.iter().any(|e| e.name == "rollout"));
}

#[test]
fn checks_module_validates_and_layouts_match() {
    let m = validate("checks module", &checks_module());
    assert_eq!(struct_size(&m, "KatCase") as usize, std::mem::size_of::<GpuKatCase>());
    assert_eq!(struct_size(&m, "QpCase") as usize, std::mem::size_of::<GpuQpCase>());
    assert_eq!(struct_size(&m, "QpAnswer") as usize, std::mem::size_of::<GpuQpAnswer>());
    for entry in ["philox_kat", "qp_batch", "ball_check"] {
        assert!(m.entry_points.iter().any(|e| e.name == entry), "{entry}");
    }
}

/// The variants with 64-bit integers (int64.wgsl, devices with SHADER_INT64) validate too.
#[test]
fn int64_variants_validate() {
    let caps = naga::valid::Capabilities::SHADER_INT64;
    let r = validate_with("rollout module (int64)", &crate::backend::gpu::layout::rollout_module_for(true), caps);
    assert!(r.entry_points.iter().any(|e| e.name == "rollout"));
    let c = validate_with("checks module (int64)", &crate::backend::gpu::layout::checks_module_for(true), caps);
    assert!(c.entry_points.iter().any(|e| e.name == "philox_kat"));
}

#[test]
fn header_carries_the_rust_constants() {
    let h = header();
    assert!(h.contains(&format!("const MAX_AGENTS: u32 = {}u;", crate::qp::closed::CLOSED_FORM_AGENTS)));
    assert!(h.contains(&format!("const MAX_NOISE_ATTEMPTS: u32 = {}u;", crate::rng::MAX_NOISE_ATTEMPTS)));
    assert!(h.contains("override WORKGROUP_SIZE: u32;"));
    // No shader file defines what the header generates.
    for src in [INT32_WGSL, INT64_WGSL, RNG_WGSL, QP_WGSL, DYNAMICS_WGSL, CHECKS_WGSL] {
        for name in ["MAX_AGENTS:", "MAX_PAIRS:", "WORKGROUP_SIZE:", "QP_SINGULAR:", "FLAG_VIOLATED:"] {
            assert!(!src.contains(&format!("const {name}")) && !src.contains(&format!("override {name}")));
        }
    }
}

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

/// The (name, offset) of every member of WGSL struct `name`.
fn members(module: &naga::Module, name: &str) -> Vec<(String, u32)> {
    module
        .types
        .iter()
        .find_map(|(_, ty)| match &ty.inner {
            naga::TypeInner::Struct { members, .. } if ty.name.as_deref() == Some(name) => {
                Some(members.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset)).collect())
            }
            _ => None,
        })
        .unwrap_or_else(|| panic!("no struct {name}"))
}

/// Every WGSL member of `wgsl` lies where the Rust mirror's field of the same name does
/// (padding members, named `_pad…`, may be split differently but must end where the next starts).
fn offsets_match(module: &naga::Module, wgsl: &str, rust: &[(&str, usize)]) {
    let m = members(module, wgsl);
    for (name, offset) in m.iter().filter(|(n, _)| !n.starts_with("_pad")) {
        let r = rust.iter().find(|(n, _)| n == name).unwrap_or_else(|| panic!("{wgsl}.{name} has no Rust twin"));
        assert_eq!(*offset as usize, r.1, "{wgsl}.{name}");
    }
    let named = rust.iter().filter(|(n, _)| !n.starts_with("_pad")).count();
    assert_eq!(named, m.iter().filter(|(n, _)| !n.starts_with("_pad")).count(), "{wgsl}: fields differ");
}

/// (field, offset) of a Rust mirror.
macro_rules! offsets {
    ($t:ty: $($f:ident),*) => { [$((stringify!($f), std::mem::offset_of!($t, $f))),*] };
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

fn caps(int64: bool) -> naga::valid::Capabilities {
    if int64 {
        naga::valid::Capabilities::SHADER_INT64
    } else {
        naga::valid::Capabilities::default()
    }
}

/// The closed-form module: valid, its `Params` and `Summary` where the Rust mirrors put them.
#[test]
fn closed_module_validates_and_layouts_match() {
    for int64 in [false, true] {
        let m = validate_with("closed module", &Form::Closed.module(int64), caps(int64));
        assert_eq!(struct_size(&m, "Params") as usize, std::mem::size_of::<GpuParams>());
        assert_eq!(struct_size(&m, "Summary") as usize, std::mem::size_of::<GpuSummary>());
        offsets_match(
            &m,
            "Params",
            &offsets!(GpuParams: agents, dim, steps, count, base_lo, base_hi, seed_lo, seed_hi, nominal, noise_form, row_stride, step_begin, step_end, dt, d_safe2, w_bar, psi, alpha, eps2, rho, kp, v_max, wall_alpha),
        );
        offsets_match(
            &m,
            "Summary",
            &offsets!(GpuSummary: hmin, hmax, min_r2, h0_min, max_r2, max_step_change, min_h, min_clearance, solver_failures, flags),
        );
        assert!(m.entry_points.iter().any(|e| e.name == "rollout"));
        // The loads and stores of a rollout's state and record are written out: no loop of
        // them for a driver to cut after the step loop's marked exit.
        let source = Form::Closed.module(int64);
        let at = |f: &str| source.find(f).unwrap_or_else(|| panic!("{f}"));
        let begin = &source[at("fn summary_load")..at("fn loops_whole")];
        let end = &source[at("fn rollout_end")..at("@compute")];
        assert!(
            !begin.contains("for (var") && !end.contains("for (var"),
            "a loop is left in the state's loads and stores"
        );
    }
}

/// The general module at the smallest and largest N in both dimensions, with and without a
/// scene (obstacles, walls, cubic class-K), and with its test entry point: valid, `Summary` of
/// `record_words` words (the engine's stride), the same `Params`, every loop over barriers or
/// agents written out.
#[test]
fn general_modules_validate_and_layouts_match() {
    use super::layout::SceneShape;
    let scene = SceneShape { on: true, obstacles: 2, walled_axes: 2, cubic: true };
    let forms = [(4, 2, None), (5, 3, None), (32, 2, None), (2, 2, Some(scene)), (32, 3, Some(scene))].map(
        |(agents, dim, scene): (usize, usize, Option<SceneShape>)| match scene {
            Some(scene) => Form::General { agents, dim, scene },
            None => Form::general(agents, dim),
        },
    );
    for form in forms {
        let n = form.agent_slots();
        for int64 in [false, true] {
            let source = form.module(int64);
            assert!(
                !source.contains("< MAX_BARRIERS;")
                    && !source.contains("< MAX_PAIRS;")
                    && !source.contains("< MAX_AGENTS;"),
                "N = {n}"
            );
            let m = validate_with(&format!("general module N = {n}"), &source, caps(int64));
            assert_eq!(struct_size(&m, "Summary") as usize, 4 * form.record_words(), "N = {n}");
            assert_eq!(struct_size(&m, "Params") as usize, std::mem::size_of::<GpuParams>());
            assert!(m.entry_points.iter().any(|e| e.name == "rollout"));
        }
    }
    let m = validate("general check module", &general_check_module(Form::general(5, 3), false));
    assert!(m.entry_points.iter().any(|e| e.name == "qp_general_batch"));
}

#[test]
fn checks_module_validates_and_layouts_match() {
    let m = validate("checks module", &checks_module());
    assert_eq!(struct_size(&m, "KatCase") as usize, std::mem::size_of::<GpuKatCase>());
    assert_eq!(struct_size(&m, "QpCase") as usize, std::mem::size_of::<GpuQpCase>());
    assert_eq!(struct_size(&m, "QpAnswer") as usize, std::mem::size_of::<GpuQpAnswer>());
    offsets_match(&m, "KatCase", &offsets!(GpuKatCase: ctr, key));
    offsets_match(&m, "QpCase", &offsets!(GpuQpCase: n, m, unom, c, b));
    offsets_match(&m, "QpAnswer", &offsets!(GpuQpAnswer: u, ok));
    for entry in ["philox_kat", "qp_batch", "ball_check"] {
        assert!(m.entry_points.iter().any(|e| e.name == entry), "{entry}");
    }
}

/// The checks module with 64-bit integers (int64.wgsl, devices with SHADER_INT64) validates too.
#[test]
fn int64_checks_validate() {
    let c = validate_with("checks module (int64)", &checks_module_for(true), caps(true));
    assert!(c.entry_points.iter().any(|e| e.name == "philox_kat"));
}

#[test]
fn header_carries_the_rust_constants() {
    let h = header();
    assert!(h.contains(&format!("const MAX_AGENTS: u32 = {}u;", crate::qp::closed::CLOSED_FORM_AGENTS)));
    assert!(h.contains(&format!("const MAX_NOISE_ATTEMPTS: u32 = {}u;", crate::rng::MAX_NOISE_ATTEMPTS)));
    assert!(h.contains("override WORKGROUP_SIZE: u32;"));
    assert!(h.contains(&format!("const PHILOX_M0: u32 = {:#x}u;", crate::rng::M0)));
    assert!(h.contains(&format!("const TAG_NOISE: u32 = {:#x}u;", crate::rng::TAG_NOISE)));
    // The pair functions follow the one pair table.
    let pairs = crate::dynamics::pair_table::<3>(3);
    let field = |line: &str| line.split('(').nth(2).unwrap().split('u').next().unwrap().parse::<usize>().unwrap();
    let pi = field(h.lines().find(|l| l.starts_with("fn pair_i")).unwrap());
    let pj = field(h.lines().find(|l| l.starts_with("fn pair_j")).unwrap());
    for (p, &(i, j)) in pairs.iter().enumerate() {
        assert_eq!(((pi >> (2 * p)) & 3, (pj >> (2 * p)) & 3), (i, j));
    }
    // No shader file defines what the header generates.
    let generated: Vec<String> = h
        .lines()
        .filter_map(|l| l.strip_prefix("const ").or(l.strip_prefix("override ")).or(l.strip_prefix("fn ")))
        .map(|l| l.split([':', '(']).next().unwrap().trim().to_string())
        .collect();
    assert!(generated.len() >= 20, "{generated:?}");
    for src in [
        INT32_WGSL,
        INT64_WGSL,
        RNG_WGSL,
        NOISE_WGSL,
        NOISE_GENERAL_WGSL,
        QP_CLOSED_WGSL,
        QP_GENERAL_WGSL,
        QP_GENERAL_CHECK_WGSL,
        STEP_WGSL,
        CLOSED_WGSL,
        GENERAL_WGSL,
        CHECKS_WGSL,
    ] {
        for name in &generated {
            for kind in ["const", "override", "fn"] {
                assert!(
                    !src.contains(&format!("{kind} {name}:")) && !src.contains(&format!("{kind} {name}(")),
                    "{name}"
                );
            }
        }
    }
}

/// The loops `unroll_loops` writes out: bounds MAX_PAIRS, MAX_AGENTS and literals, nested ones
/// too, each copy with its index; other loops and comments' braces left alone.
#[test]
fn loops_are_written_out() {
    let src = "fn f() {\n    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) { // a brace { in a comment\n        \
               for (var r = 0u; r < 2u; r = r + 1u) { g(p, r); }\n    }\n    \
               for (var s = 0u; s < n; s = s + 1u) { h(s); }\n}\n";
    let out = unroll_loops(src, Form::general(3, 2));
    let calls: Vec<&str> = out.matches("g(p, r)").collect();
    assert_eq!(calls.len(), 6, "{out}");
    for p in 0..3 {
        assert_eq!(out.matches(&format!("let p = {p}u;")).count(), 1, "{out}");
    }
    assert_eq!(out.matches("let r = 1u;").count(), 3, "{out}");
    assert!(out.contains("for (var s = 0u; s < n; s = s + 1u) { h(s); }"), "{out}");
    assert!(!out.contains("comment"), "{out}");
}

/// A `break` in a loop to be written out would end the loop around it instead: refused.
#[test]
#[should_panic(expected = "break or continue")]
fn a_break_in_a_written_out_loop_is_refused() {
    unroll_loops("for (var a = 0u; a < MAX_AGENTS; a = a + 1u) { if (x) { break; } }", Form::general(4, 2));
}

/// In the general module no loop over the pairs, the agents or the Philox rounds is left (a
/// driver keeps an array indexed at run time in memory): only loops whose bounds are known at
/// run time — the step loop, the noise draws, the dual method's passes and its loops over the
/// active set, the warm start's, and the truncation check's.
#[test]
fn general_module_keeps_only_its_runtime_loops() {
    for int64 in [false, true] {
        let m = Form::general(8, 2).module(int64);
        assert!(!m.contains("< MAX_PAIRS;") && !m.contains("< MAX_AGENTS;"), "int64 {int64}");
        let conditions: Vec<&str> = m
            .lines()
            .filter(|l| l.contains("for (var"))
            .map(|l| l.split(';').nth(1).expect("a for loop has a condition").trim())
            .collect();
        let runtime = [
            "t < n",
            "t < qp_warm_len",
            "k < n",
            "l < k",
            "kk < n",
            "m < n",
            "k < gi_q",
            "x < col + 2u",
            "x < col",
            "x <= col",
            "col + 1u < n",
            "k + 1u < n",
        ];
        for c in &conditions {
            assert!(runtime.contains(c), "a loop over `{c}` is left in the general module (int64 {int64})");
        }
        let loops = m.matches("loop {").count();
        assert_eq!(loops, 4, "the step loop, the noise draws, the drops of the warm start and the method's passes");
    }
}

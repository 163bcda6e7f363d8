//! The gpu backend against its CPU twins, on whatever adapter wgpu finds (lavapipe in CI).
//! Without an adapter these tests say so and pass, unless PSICERT_REQUIRE_GPU=1 (CI sets it),
//! where they fail.

use crate::backend::gpu::layout::Form;
use crate::backend::gpu::layout::{GpuKatCase, GpuQpCase};
use crate::backend::gpu::{checks, describe, open_device, GpuBackend, GpuOptions};
use crate::backend::{Backend, CpuBackend};
use crate::dynamics::{pair_constraints, step_terms};
use crate::qp::{ClosedForm, Qp, Vec3};
use crate::rng::philox4x32_10;
use crate::scenario::Scenario;
use crate::RolloutSummary;
use rand::prelude::*;
use rand::rngs::StdRng;
use std::sync::OnceLock;

type Gpu = (wgpu::Device, wgpu::Queue, wgpu::AdapterInfo);

/// The shared device, or None (loudly) when there is no adapter and none is required.
fn gpu() -> Option<&'static Gpu> {
    static DEVICE: OnceLock<Option<Gpu>> = OnceLock::new();
    let d = DEVICE.get_or_init(|| match open_device() {
        Ok(d) => {
            eprintln!("gpu tests on adapter: {}", describe(&d.2));
            Some(d)
        }
        Err(e) => {
            if std::env::var("PSICERT_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("PSICERT_REQUIRE_GPU=1 but no adapter: {e}");
            }
            None
        }
    });
    if d.is_none() {
        eprintln!("SKIPPED: no wgpu adapter on this machine (set PSICERT_REQUIRE_GPU=1 to make this a failure)");
    }
    d.as_ref()
}

/// One backend of the default options on the shared device, for every test that needs no other
/// options and reads no counter: its pipelines are built once (a module takes lavapipe seconds,
/// and CI runs with a cold driver cache).
fn backend() -> Option<&'static GpuBackend> {
    static BACKEND: OnceLock<Option<GpuBackend>> = OnceLock::new();
    let (device, queue, info) = gpu()?;
    BACKEND.get_or_init(|| Some(GpuBackend::with_device(device, queue, info, GpuOptions::default()).unwrap())).as_ref()
}

#[test]
fn philox_known_answers_on_the_adapter() {
    let Some((device, queue, _)) = gpu() else { return };
    let mut cases: Vec<GpuKatCase> = Vec::new();
    for line in include_str!("../../../tests/fixtures/philox4x32_10_kat.txt").lines().filter(|l| !l.starts_with('#')) {
        let f: Vec<u32> = line.split_whitespace().skip(2).map(|h| u32::from_str_radix(h, 16).unwrap()).collect();
        cases.push(GpuKatCase { ctr: [f[0], f[1], f[2], f[3]], key: [f[4], f[5]], _pad: [0; 2] });
    }
    let expected_kat: Vec<[u32; 4]> = include_str!("../../../tests/fixtures/philox4x32_10_kat.txt")
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let f: Vec<u32> = l.split_whitespace().skip(8).map(|h| u32::from_str_radix(h, 16).unwrap()).collect();
            [f[0], f[1], f[2], f[3]]
        })
        .collect();
    let mut rng = StdRng::seed_from_u64(1);
    for _ in 0..4093 {
        cases.push(GpuKatCase { ctr: rng.random(), key: rng.random(), _pad: [0; 2] });
    }
    let got = checks::philox_kat(device, queue, &cases).unwrap();
    assert_eq!(&got[..3], &expected_kat[..]);
    for (c, g) in cases.iter().zip(&got) {
        assert_eq!(*g, philox4x32_10(c.ctr, c.key), "{c:?}");
    }
    // Philox without 64-bit integers (int32.wgsl, devices without SHADER_INT64) on this device too.
    assert_eq!(checks::philox_kat_emulated(device, queue, &cases).unwrap(), got);
}

/// The shader decides ‖v‖² ≤ 1 exactly: in 64-bit integers (int64.wgsl), or with an f32
/// pre-test and an exact test in 32-bit words near the boundary (int32.wgsl). Both must agree
/// with the CPU's exact test, on and around the sphere too.
#[test]
fn noise_acceptance_matches_the_cpu_exactly() {
    let Some((device, queue, _)) = gpu() else { return };
    let r = 1i64 << 23;
    let mut cases: Vec<[i32; 4]> = Vec::new();
    // Points with Σ m² = 2⁴⁶ + δ for small δ: (m0, m1) on the circle of radius 2²³ and next to it.
    for m0 in [0i64, 1, 3, 4_000_000, 5_000_000, 8_388_607, 8_388_608] {
        let m1 = ((r * r - m0 * m0) as f64).sqrt() as i64;
        for d1 in -2..=2 {
            for m2 in [0, 1, 2] {
                let m = [m0, m1 + d1, m2].map(|v| v.clamp(-r, r - 1) as i32);
                cases.push([m[0], m[1], m[2], 0]);
                cases.push([-m[0], -m[1], m[2], 0]);
            }
        }
    }
    let mut rng = StdRng::seed_from_u64(5);
    for _ in 0..20_000 {
        let mut m = [0i32; 4];
        for v in m.iter_mut().take(3) {
            *v = rng.random_range(-(1 << 23)..(1 << 23));
        }
        cases.push(m);
    }
    let got = checks::ball_check(device, queue, &cases).unwrap();
    let emulated = checks::ball_check_emulated(device, queue, &cases).unwrap();
    let mut boundary = 0;
    for ((m, g), e) in cases.iter().zip(&got).zip(&emulated) {
        let want = crate::rng::inside_unit_ball(&[m[0], m[1], m[2]]);
        assert_eq!(*g == 1, want, "m = {m:?}");
        assert_eq!(*e == 1, want, "m = {m:?} (int32.wgsl)");
        let s: i64 = m[..3].iter().map(|&v| i64::from(v) * i64::from(v)).sum();
        boundary += usize::from((s - (1 << 46)).abs() <= 4 * r);
    }
    assert!(boundary > 50, "only {boundary} cases next to the sphere");
}

/// f32 (GPU) vs f64 (CPU): |h_gpu − h_cpu| ≤ PARITY_TOL · (1 + |h_cpu|) for hmin and hmax of
/// every pair (measured worst on lavapipe: 1.2e-5). Stated in the README.
const PARITY_TOL: f64 = crate::backend::gpu::F32_TOLERANCE;

fn within(x: f64, y: f64) -> bool {
    (x - y).abs() <= PARITY_TOL * (1.0 + y.abs())
}

/// Compares summaries; returns the number of rollouts inside the tolerance band of a threshold
/// (where a flag may legitimately differ), failing on any disagreement outside it.
fn compare(name: &str, sc: &Scenario, g: &[RolloutSummary], c: &[RolloutSummary]) -> usize {
    let mut band = 0;
    let mut worst = 0.0f64;
    for (a, b) in g.iter().zip(c) {
        let ctx = format!("{name} N={}: rollout {}", sc.agents, b.index);
        assert_eq!((a.index, a.init_failed, a.nonfinite), (b.index, b.init_failed, b.nonfinite), "{ctx}");
        assert_eq!(a.solver_failures, 0, "{ctx}: gpu solver failures");
        for (p, q) in a.pairs.iter().zip(&b.pairs) {
            assert!(within(p.hmin, q.hmin), "{ctx}: hmin {} vs {}", p.hmin, q.hmin);
            assert!(within(p.hmax, q.hmax), "{ctx}: hmax {} vs {}", p.hmax, q.hmax);
            for (x, y) in [(p.hmin, q.hmin), (p.hmax, q.hmax)] {
                worst = worst.max((x - y).abs() / (1.0 + y.abs()));
            }
        }
        let d2 = sc.d_safe * sc.d_safe;
        let in_band = within(b.hmin(), 0.0) || within(b.min_distance * b.min_distance - d2, 0.0);
        band += usize::from(in_band);
        if !in_band {
            assert_eq!(a.violated, b.violated, "{ctx}: violated");
            assert_eq!(a.collided, b.collided, "{ctx}: collided");
        }
    }
    eprintln!("{name} N={}: worst |h_gpu − h_cpu| / (1 + |h_cpu|) = {worst:.2e}", sc.agents);
    band
}

#[test]
fn rollouts_match_the_cpu_backend() {
    let Some(gpu) = backend() else { return };
    for name in ["paper", "crossing"] {
        for agents in [2, 3] {
            let sc = Scenario { agents, ..Scenario::preset(name).unwrap() }.valid().unwrap();
            let g = gpu.run(&sc, 0..10_000).unwrap();
            let c = CpuBackend.run(&sc, 0..10_000).unwrap();
            let band = compare(name, &sc, &g, &c);
            eprintln!("{name} N={agents}: {band} of 10000 rollouts inside the tolerance band");
            assert!(band < 10, "{name} N={agents}: {band} rollouts in the band (must be < 0.1%)");
        }
    }
}

/// The loop probe of `psicert adapters --check` runs its loop to the end or reports a cut; on
/// a software adapter it is the limit the truncation test below meets.
#[test]
fn loop_probe_reports_the_drivers_limit() {
    let Some((device, queue, info)) = gpu() else { return };
    let n = checks::loop_iterations(device, queue).unwrap();
    eprintln!("{}: {n} of {} probe iterations", describe(info), checks::PROBE_ITERATIONS);
    assert!((65_535..=checks::PROBE_ITERATIONS).contains(&n), "{n}");
}

/// A horizon in one dispatch long enough to pass lavapipe's limit of 65 535 loop iterations an
/// invocation group: the rollouts it cuts come back re-run in f64 on the cpu, counted, every one
/// the cpu backend's own bit for bit, and the others within the f32 tolerance; in dispatches of
/// 1 024 steps nothing is cut. Never the cut-short numbers.
#[test]
fn dispatches_cut_by_the_driver_are_rerun_in_f64() {
    let Some((device, queue, info)) = gpu() else { return };
    let crossing = Scenario::preset("crossing").unwrap();
    let sc = Scenario { agents: 2, steps: 40_000, dt: 0.001, ..crossing }.valid().unwrap();
    let c = CpuBackend.run(&sc, 0..16).unwrap();
    for steps_per_dispatch in [40_001, 1_024] {
        let opts = GpuOptions { batch: 64, steps_per_dispatch, ..GpuOptions::default() };
        let gpu = GpuBackend::with_device(device, queue, info, opts).unwrap();
        let g = gpu.run(&sc, 0..16).unwrap();
        let reran = g.iter().filter(|r| r.rerun_f64).count() as u64;
        assert_eq!(gpu.cpu_fallbacks(), reran);
        for (a, b) in g.iter().zip(&c).filter(|(a, _)| a.rerun_f64) {
            assert_eq!(format!("{a:?}"), format!("{:?}", RolloutSummary { rerun_f64: true, ..b.clone() }));
        }
        let (clean, cpu): (Vec<_>, Vec<_>) =
            g.iter().zip(&c).filter(|(a, _)| !a.rerun_f64).map(|(a, b)| (a.clone(), b.clone())).unzip();
        compare("crossing, long horizon", &sc, &clean, &cpu);
        eprintln!(
            "K = 40 000, {steps_per_dispatch} steps a dispatch on {}: {reran} of 16 re-run in f64",
            describe(info)
        );
        if steps_per_dispatch < 40_001 {
            assert_eq!(reran, 0, "{steps_per_dispatch} steps a dispatch were cut");
        }
    }
}

/// The kernel is specialised per scenario shape (agents, dim, nominal, init, noise form); the
/// shapes the presets do not use get their own pipelines and must match too.
#[test]
fn every_kernel_specialisation_matches_the_cpu_backend() {
    let Some(backend_gpu) = backend() else { return };
    use crate::scenario::{Init, NoiseForm, Nominal};
    for (agents, dim, nominal, init, noise_form) in [
        (3, 3, Nominal::Goal, Init::Circle, NoiseForm::Displacement),
        (2, 3, Nominal::Zero, Init::Box, NoiseForm::Velocity),
        (3, 2, Nominal::Goal, Init::Box, NoiseForm::Displacement),
    ] {
        let sc =
            Scenario { agents, dim, nominal, init, noise_form, w_bar: 0.01, ..Scenario::default() }.valid().unwrap();
        sc.validate().unwrap();
        let g = backend_gpu.run(&sc, 0..2_000).unwrap();
        let c = CpuBackend.run(&sc, 0..2_000).unwrap();
        let band = compare("specialised", &sc, &g, &c);
        assert!(band < 10, "N={agents} n={dim}: {band} rollouts in the band");
        // The kernel with the 32-bit product emulation gives the same f32 results.
        let (device, queue, info) = gpu().unwrap();
        let emulated = GpuOptions { batch: 4096, int64: false, ..GpuOptions::default() };
        let e = GpuBackend::with_device(device, queue, info, emulated).unwrap().run(&sc, 0..2_000).unwrap();
        assert_eq!(e, g, "N={agents} n={dim}: emulated products changed the results");
        assert!(g.iter().zip(&c).all(|(a, b)| (a.min_distance - b.min_distance).abs() < 1e-3 * (1.0 + b.min_distance)));
    }
}

#[test]
fn table1_statistics_match_the_cpu_backend() {
    let Some(gpu) = backend() else { return };
    for (name, agents) in [("paper", 2), ("crossing", 3)] {
        let sc = Scenario {
            agents,
            groups: 20,
            calibration_rollouts: 2000,
            reference_rollouts: 10_000,
            ..Scenario::preset(name).unwrap()
        }
        .valid()
        .unwrap();
        let g = crate::run_fixed(gpu, &sc).unwrap();
        let c = crate::run_fixed(&CpuBackend, &sc).unwrap();
        let (a, b) = (&g.summary, &c.summary);
        let ctx = format!("{name} N={agents}");
        // A group's p̂ moves by 1/P per flipped rollout; allow one flip per group and a few in p_ref.
        for (what, x, y, slack) in [
            ("p̂", a.p_hat, b.p_hat, 1.0 / 50.0),
            ("ε_B", a.eps_b, b.eps_b, 0.01),
            ("CP", a.cp, b.cp, 0.02),
            ("p_ref", a.p_ref, b.p_ref, 5e-4),
            ("B_sat", a.b_sat, b.b_sat, 0.05),
            ("CP_sat", a.cp_sat, b.cp_sat, 0.05),
        ] {
            assert!((x - y).abs() <= slack, "{ctx}: {what} gpu {x} vs cpu {y}");
        }
        assert_eq!(a.eps_h, b.eps_h);
        for (x, y) in g.normalizer_values.iter().zip(&c.normalizer_values) {
            assert!(within(*x, *y), "{ctx}: normaliser {x} vs {y}");
        }
        assert_eq!(g.backend, "gpu");
    }
}

/// Neither the batch nor the steps a dispatch change a bit of the results (N ≤ 3 and, at a
/// short horizon, the general kernel), nor a window far into the index space.
#[test]
fn batch_and_dispatch_size_do_not_change_results() {
    let Some((device, queue, info)) = gpu() else { return };
    let make = |batch, steps_per_dispatch| {
        let opts = GpuOptions { batch, steps_per_dispatch, ..GpuOptions::default() };
        GpuBackend::with_device(device, queue, info, opts).unwrap()
    };
    let (small, whole) = (make(777, 1), make(1 << 16, 1_000));
    let Some(large) = backend() else { return };
    for name in ["paper", "crossing"] {
        let sc = Scenario { agents: 3, ..Scenario::preset(name).unwrap() }.valid().unwrap();
        let a = small.run(&sc, 0..5000).unwrap();
        let b = large.run(&sc, 0..5000).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "{name}");
        assert_eq!(format!("{:?}", whole.run(&sc, 0..5000).unwrap()), format!("{b:?}"), "{name}");
        // And a window far into the index space (the reference batch starts at 2^63).
        let hi = 1u64 << 63;
        let w = small.run(&sc, hi + 100..hi + 900).unwrap();
        let v = large.run(&sc, hi..hi + 900).unwrap();
        assert_eq!(format!("{w:?}"), format!("{:?}", &v[100..]));
    }
    let sc = Scenario { steps: 12, ..swarm_of(4, 2) }.valid().unwrap();
    let (a, b) = (small.run(&sc, 0..100).unwrap(), whole.run(&sc, 0..100).unwrap());
    assert_eq!(format!("{a:?}"), format!("{b:?}"), "general kernel");
}

/// Random QP instances from rollout-like states, solved by the WGSL closed form and by the f64
/// closed form (itself checked against Clarabel in qp_vs_clarabel.rs).
#[test]
fn in_shader_qp_matches_the_closed_form() {
    let Some((device, queue, _)) = gpu() else { return };
    let mut rng = StdRng::seed_from_u64(3);
    let mut cases: Vec<GpuQpCase> = vec![];
    let mut qps: Vec<(Vec<Vec3>, Vec<crate::qp::PairConstraint>)> = vec![];
    for k in 0..8192 {
        let (agents, dim) = (2 + k % 2, 2 + (k / 2) % 2);
        let sc = Scenario { agents, dim, psi: rng.random_range(0.0..10.0), ..Scenario::default() };
        let mut x = vec![Vec3::ZERO; agents];
        let mut u_nom = vec![Vec3::ZERO; agents];
        for i in 0..agents {
            for d in 0..dim {
                x[i][d] = rng.random_range(-2.0f32..2.0) as f64;
                u_nom[i][d] = rng.random_range(-1.0f32..1.0) as f64;
            }
        }
        let mut cons = pair_constraints(agents);
        let (mut a, mut h) = (vec![Vec3::ZERO; cons.len()], vec![0.0; cons.len()]);
        step_terms(&sc, &x, &mut cons, &mut a, &mut h);
        let mut case = GpuQpCase { n: agents as u32, m: cons.len() as u32, ..Default::default() };
        for i in 0..agents {
            case.unom[i] = [u_nom[i][0] as f32, u_nom[i][1] as f32, u_nom[i][2] as f32, 0.0];
        }
        for (p, c) in cons.iter_mut().enumerate() {
            // Round the instance to f32 so both solvers see the same problem.
            c.c = Vec3::from_array(c.c.to_array().map(|v| v as f32 as f64));
            c.b = c.b as f32 as f64;
            case.c[p] = [c.c[0] as f32, c.c[1] as f32, c.c[2] as f32, 0.0];
            case.b[p] = c.b as f32;
        }
        cases.push(case);
        qps.push((u_nom, cons));
    }
    let answers = checks::qp_batch(device, queue, &cases).unwrap();
    let mut active = 0;
    for (k, ((u_nom, cons), ans)) in qps.iter().zip(&answers).enumerate() {
        let qp = Qp { dim: 3, u_nom, constraints: cons };
        let mut u = vec![Vec3::ZERO; u_nom.len()];
        assert!(ClosedForm.solve_into(&qp, &mut u));
        active += usize::from(qp.min_slack(u_nom) < 0.0);
        assert_eq!(ans.ok, 1, "instance {k}: shader QP failed");
        let norm: f64 = u.iter().map(|v| v.length_squared()).sum::<f64>().sqrt();
        let diff: f64 = u
            .iter()
            .zip(&ans.u)
            .flat_map(|(a, b)| (0..3).map(move |d| a[d] - f64::from(b[d])))
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt();
        assert!(diff <= 1e-4 * (1.0 + norm), "instance {k}: ‖Δu‖ = {diff:e}, ‖u‖ = {norm}");
    }
    assert!(active > 1000, "only {active} instances had an active constraint");
}

/// Agents on top of each other give c = 0: a violated constraint (b > 0) then has no solvable
/// active set, and both solvers must say so and return u_nom; a met one (b ≤ 0) is the fast
/// path. N = 2 takes the shader's one-pair closed form, N = 3 its active-set search.
#[test]
fn degenerate_qps_fail_as_the_closed_form_does() {
    let Some((device, queue, _)) = gpu() else { return };
    let mut cases: Vec<GpuQpCase> = vec![];
    let mut want: Vec<bool> = vec![];
    for agents in [2usize, 3] {
        for b in [1.0f32, -1.0] {
            let m = agents * (agents - 1) / 2;
            let mut case = GpuQpCase { n: agents as u32, m: m as u32, ..Default::default() };
            for i in 0..agents {
                case.unom[i] = [0.1 * i as f32, -0.2, 0.0, 0.0];
            }
            let mut cons = pair_constraints(agents);
            for (p, c) in cons.iter_mut().enumerate() {
                c.c = Vec3::ZERO;
                c.b = f64::from(b);
                case.b[p] = b;
            }
            let u_nom: Vec<Vec3> = (0..agents).map(|i| Vec3::new(0.1 * i as f32 as f64, -0.2f32 as f64, 0.0)).collect();
            let mut u = vec![Vec3::ZERO; agents];
            let ok = ClosedForm.solve_into(&Qp { dim: 3, u_nom: &u_nom, constraints: &cons }, &mut u);
            assert_eq!(u, u_nom, "N = {agents}, b = {b}: the closed form left u_nom");
            cases.push(case);
            want.push(ok);
        }
    }
    assert_eq!(want, [false, true, false, true], "the closed form's verdicts");
    let answers = checks::qp_batch(device, queue, &cases).unwrap();
    for ((case, ans), ok) in cases.iter().zip(&answers).zip(&want) {
        assert_eq!(ans.ok == 1, *ok, "N = {}, b = {}", case.n, case.b[0]);
        assert_eq!(ans.u, case.unom, "N = {}, b = {}: shader left u_nom", case.n, case.b[0]);
    }
}

/// The kernels run every N a scenario may have: N = 33 is refused as a scenario, before any
/// backend, and N = 32 passes the gpu backend's own check.
#[test]
fn more_than_thirty_two_agents_is_a_clear_error() {
    let Some(gpu) = backend() else { return };
    let err = Scenario { agents: 33, ..Scenario::default() }.valid().unwrap_err().to_string();
    assert!(err.contains("agents") && err.contains("33") && err.contains("32"), "{err}");
    assert!(gpu.check(&Scenario { agents: 32, ..Scenario::preset("swarm").unwrap() }.swarm().valid().unwrap()).is_ok());
}

#[test]
fn a_shader_that_fails_to_compile_is_an_error() {
    let Some((device, _, _)) = gpu() else { return };
    let broken = Form::Closed.module(false).replace("fn rollout(", "fn rollout((");
    let err = crate::backend::gpu::compute_pipeline(device, &broken, "rollout", &[], 64).unwrap_err().to_string();
    assert!(err.contains("failed to compile"), "{err}");
}

#[test]
fn a_lost_device_is_an_error_not_a_panic() {
    if gpu().is_none() {
        return;
    }
    // A device of its own, destroyed under the engine.
    let (device, queue, info) = open_device().unwrap();
    let gpu = GpuBackend::with_device(&device, &queue, &info, GpuOptions::default()).unwrap();
    device.destroy();
    let err = gpu.run(&Scenario::default().valid().unwrap(), 0..100).unwrap_err().to_string();
    assert!(err.starts_with("gpu: "), "{err}");
}

/// Near-threshold f32 rollouts are re-simulated in f64 before labelling, and the replay check
/// finds the f32 labels agreeing with f64 (Clarabel) on a seeded sample.
#[test]
fn band_refinement_and_replay_check() {
    let Some(gpu) = backend() else { return };
    let sc = Scenario {
        agents: 3,
        groups: 20,
        calibration_rollouts: 1000,
        reference_rollouts: 5000,
        ..Scenario::preset("crossing").unwrap()
    }
    .valid()
    .unwrap();
    let cert = crate::run_fixed(gpu, &sc).unwrap();
    let scorer = crate::score::Scorer::with_values(&sc, &cert.normalizer_values, gpu);
    let mut batch = gpu.run(&sc, 0..1000).unwrap();
    let cpu = CpuBackend.run(&sc, 0..1000).unwrap();
    let flagged: Vec<usize> = (0..batch.len()).filter(|&k| scorer.in_band(&batch[k])).collect();
    assert_eq!(scorer.prepare(&mut batch), flagged.len() as u64);
    for k in flagged {
        assert_eq!(format!("{:?}", batch[k]), format!("{:?}", cpu[k]), "rollout {k} not re-simulated in f64");
    }
    let plan = crate::replay::ReplayPlan { sample: 64, strict: true };
    let check = crate::replay::replay_check(gpu, &cert, plan).unwrap();
    assert_eq!(check.sample, 64);
    assert_eq!(check.disagreements, 0);
    assert!(check.max_margin_difference <= crate::backend::gpu::F32_TOLERANCE, "{}", check.max_margin_difference);
    assert_eq!(check.band, crate::backend::gpu::F32_TOLERANCE);
    assert!(!check.exceeds_band());
    let mut strict = cert.clone();
    crate::certificate::apply_strict(&mut strict, check.disagreement_upper);
    assert!((strict.summary.eps_h - cert.summary.eps_h - check.disagreement_upper).abs() < 1e-12);
    assert!(strict.summary.cp >= cert.summary.cp);
}

/// The swarm preset at N agents in `dim`.
fn swarm_of(agents: usize, dim: usize) -> Scenario {
    Scenario::preset_edited("swarm", &mut |sc| {
        sc.agents = agents;
        sc.dim = dim;
        Ok(())
    })
    .unwrap()
}

/// The general kernel's raw summaries (before the cpu re-runs what it could not finish) of
/// rollouts `0..count`, decoded, and the truncation flags.
fn general_raw(gpu: &GpuBackend, sc: &Scenario, count: u64) -> Vec<(RolloutSummary, bool)> {
    let mut engine = gpu.engine.lock().unwrap();
    let form = Form::of(sc);
    let (slots, words) = (form.barrier_slots(), form.record_words());
    let mut out = Vec::new();
    engine
        .rollouts(sc, 0..count, &mut |first, batch| {
            for (k, r) in batch.chunks_exact(words).enumerate() {
                let cut = super::layout::record_flags(r) & super::layout::FLAG_TRUNCATED != 0;
                out.push((super::layout::decode(r, slots, sc.barriers(), first + k as u64), cut));
            }
        })
        .unwrap();
    out
}

/// The general kernel (f32, the dual method with its KKT check, the horizon in dispatches)
/// against the cpu backend (f64, the same method) rollout by rollout, at N = 4 in dim 2 and N = 5
/// in dim 3: equal init failures; wherever the kernel finished cleanly (all but 1 in 16), the
/// smallest squared distance within the f32 tolerance and hmin and hmax of every pair within
/// the stated h̃ tolerance; and through the backend every rollout it did not finish cleanly is
/// the cpu backend's own, bit for bit, counted.
#[test]
fn general_kernel_matches_the_cpu_backend() {
    let Some(gpu) = backend() else { return };
    for (agents, dim, count) in [(4usize, 2usize, 128u64), (5, 3, 64)] {
        let sc = Scenario { steps: 30, ..swarm_of(agents, dim) }.valid().unwrap();
        let raw = general_raw(gpu, &sc, count);
        let cpu = CpuBackend.run(&sc, 0..count).unwrap();
        let (mut worst, mut distance, mut clean) = (0.0f64, 0.0f64, 0);
        for ((g, cut), c) in raw.iter().zip(&cpu) {
            assert_eq!((g.index, g.init_failed), (c.index, c.init_failed), "rollout {}: init", g.index);
            if g.solver_failures > 0 || *cut || g.init_failed {
                continue;
            }
            clean += 1;
            let (g2, c2) = (g.min_distance * g.min_distance, c.min_distance * c.min_distance);
            distance = distance.max((g2 - c2).abs() / (1.0 + c2));
            for (x, y) in g.pairs.iter().zip(c.pairs.iter()) {
                for (a, b) in [(x.hmin, y.hmin), (x.hmax, y.hmax)] {
                    worst = worst.max((a - b).abs() / (1.0 + b.abs()));
                }
            }
        }
        eprintln!(
            "general kernel N = {agents}, dim {dim}: {clean} of {count} finished cleanly; worst h̃ {worst:.2e}, r² {distance:.2e}"
        );
        assert!(clean as u64 >= count - count / 16, "N = {agents}: only {clean} of {count} finished cleanly");
        assert!(worst <= super::SWARM_H_TOLERANCE, "N = {agents}: h̃ off by {worst:.2e}");
        assert!(distance <= super::F32_TOLERANCE, "N = {agents}: r² off by {distance:.2e}");
        let before = gpu.cpu_fallbacks();
        let through = gpu.run(&sc, 0..count).unwrap();
        let unclean = raw.iter().filter(|(g, cut)| g.solver_failures > 0 || *cut).count() as u64;
        assert_eq!(gpu.cpu_fallbacks() - before, unclean);
        for ((t, (g, _)), c) in through.iter().zip(&raw).zip(&cpu) {
            if t.rerun_f64 {
                assert_eq!(format!("{t:?}"), format!("{:?}", RolloutSummary { rerun_f64: true, ..c.clone() }));
            } else {
                assert_eq!(format!("{t:?}"), format!("{g:?}"));
            }
        }
    }
}

/// Scenes on the general kernel (obstacles, walls and pairs in one QP, listed radii, linear and
/// cubic class-K) against the cpu backend (f64, the same method) rollout by rollout, at N = 2, 3
/// and 8 in dims 2 and 3: equal init failures; wherever the kernel finished cleanly, hmin and
/// hmax of every barrier within the stated h̃ tolerance, the least squared distance and the
/// clearance within the f32 tolerance, and the collision and violation labels equal outside
/// their bands; the obstacle and the walls bind; through the backend, each rollout it did not
/// finish cleanly is the cpu backend's own.
#[test]
fn scenes_match_the_cpu_backend() {
    use crate::scenario::{AgentSpec, ClassK};
    let Some((device, queue, info)) = gpu() else { return };
    // Eight steps a dispatch: a scene's extremes and clearance carried across dispatches, and at
    // N = 8 in dim 3 lavapipe's loop limit (design.md §9) kept away.
    let gpu = &GpuBackend::with_device(device, queue, info, GpuOptions { steps_per_dispatch: 8, ..Default::default() })
        .unwrap();
    for (agents, dim, count, cubic) in [(2usize, 2usize, 64u64, false), (3, 3, 48, true), (8, 2, 24, true)] {
        let mut sc = crate::backend::tests::obstacle_scene(agents, dim);
        sc.steps = 30;
        if agents == 8 {
            // One walled axis: lavapipe's build of the module grows steeply with its barriers.
            sc.arena.y = None;
        }
        if cubic {
            sc.class_k = ClassK::Cubic;
            sc.alpha = 2.0;
            sc.wall_gain = Some(0.8);
        }
        if agents == 3 {
            // Listed agents on the circle with uneven radii: pairs collide at different distances.
            sc.init = crate::scenario::Init::Listed;
            sc.jitter = 0.3;
            sc.agent = (0..agents)
                .map(|i| {
                    let t = std::f64::consts::TAU * i as f64 / agents as f64;
                    let mut start = vec![0.0; dim];
                    (start[0], start[1]) = (2.6 * t.cos(), 2.6 * t.sin());
                    let goal = start.iter().map(|v| -v).collect();
                    AgentSpec { start, goal, radius: Some(0.25 + 0.15 * i as f64) }
                })
                .collect();
        }
        let sc = sc.valid().unwrap();
        let ctx = format!("scene N = {agents}, dim {dim}, cubic {cubic}");
        let t0 = std::time::Instant::now();
        let raw = general_raw(gpu, &sc, count);
        eprintln!("{ctx}: kernel {:?}", t0.elapsed());
        let cpu = CpuBackend.run(&sc, 0..count).unwrap();
        let near = |x: f64, y: f64, tol: f64| (x - y).abs() <= tol * (1.0 + y.abs());
        let (lo2, hi2) = sc.pair_reach2();
        let (mut worst, mut clean, mut binding) = (0.0f64, 0, 0);
        for ((g, cut), c) in raw.iter().zip(&cpu) {
            let at = format!("{ctx}, rollout {}", c.index);
            assert_eq!((g.index, g.init_failed, g.pairs.len()), (c.index, c.init_failed, sc.barriers()), "{at}");
            if g.solver_failures > 0 || *cut || g.init_failed {
                continue;
            }
            clean += 1;
            for (x, y) in g.pairs.iter().zip(c.pairs.iter()) {
                for (a, b) in [(x.hmin, y.hmin), (x.hmax, y.hmax)] {
                    worst = worst.max((a - b).abs() / (1.0 + b.abs()));
                    assert!(near(a, b, super::SWARM_H_TOLERANCE), "{at}: h̃ {a} vs {b}");
                }
            }
            let (g2, c2) = (g.min_distance.powi(2), c.min_distance.powi(2));
            assert!(near(g2, c2, super::F32_TOLERANCE), "{at}: r² {g2} vs {c2}");
            assert!(
                near(g.min_clearance, c.min_clearance, super::F32_TOLERANCE),
                "{at}: clearance {} vs {}",
                g.min_clearance,
                c.min_clearance
            );
            let collision_band = near(c2, lo2, super::F32_TOLERANCE)
                || near(c2, hi2, super::F32_TOLERANCE)
                || (lo2 < c2 && c2 < hi2)
                || near(c.min_clearance, 0.0, super::F32_TOLERANCE);
            if !collision_band {
                assert_eq!(g.collided, c.collided, "{at}: collided");
            }
            if !near(c.hmin(), 0.0, super::SWARM_H_TOLERANCE) {
                assert_eq!(g.violated, c.violated, "{at}: violated");
            }
            let p = sc.pairs();
            binding += usize::from(c.pairs[p..].iter().any(|e| e.hmin < 0.5));
        }
        eprintln!(
            "{ctx}: {clean} of {count} finished cleanly; worst h̃ {worst:.2e}; {binding} near an obstacle or a wall; {:?}",
            t0.elapsed()
        );
        assert!(clean as u64 >= count - count / 8, "{ctx}: only {clean} of {count} finished cleanly");
        assert!(binding > 0, "{ctx}: no obstacle or wall binds");
        let through = gpu.run(&sc, 0..count).unwrap();
        for ((t, (g, _)), c) in through.iter().zip(&raw).zip(&cpu) {
            let expect = if t.rerun_f64 { RolloutSummary { rerun_f64: true, ..c.clone() } } else { g.clone() };
            assert_eq!(format!("{t:?}"), format!("{expect:?}"), "{ctx}");
        }
    }
}

/// The QPs of real swarm rollouts (N = 4 in dim 2, N = 5 in dim 3) and of a scene's (N = 3 in
/// dim 2: pairs, an obstacle and walls, so one-agent constraints in the active sets), each with
/// the warm start the f64 solver had, solved by the shader (shaders/qp_general.wgsl, through its
/// test entry point) and by its twin `DualSolver<f32>` from the same warm start: the same
/// verdict, the same active set, and u within 1e-3·(1 + ‖u‖), on all but a few near-degenerate
/// instances.
#[test]
fn general_qp_matches_its_f32_twin() {
    use crate::qp::{dual::DualSolver, DualQp, QpSolver};
    let Some((device, queue, _)) = gpu() else { return };
    /// Records each QP with the warm start the solver had, then solves it.
    struct Recorder {
        solver: DualQp,
        log: Vec<(Vec<Vec3>, Vec<crate::qp::PairConstraint>, Vec<usize>)>,
    }
    impl QpSolver for Recorder {
        fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
            self.log.push((qp.u_nom.to_vec(), qp.constraints.to_vec(), self.solver.warm().to_vec()));
            self.solver.solve(qp, u)
        }
        fn new_rollout(&mut self) {
            self.solver.new_rollout();
        }
    }
    let scene = crate::backend::tests::obstacle_scene(3, 2);
    for sc in [swarm_of(4, 2), swarm_of(5, 3), scene] {
        let (agents, dim) = (sc.agents, sc.dim);
        let mut rec = Recorder { solver: DualQp::default(), log: Vec::new() };
        for index in 0..24 {
            crate::dynamics::simulate(&sc, index, &mut rec, None);
        }
        // The solves that leave the fast path, where the method runs.
        let log: Vec<_> = rec
            .log
            .into_iter()
            .filter(|(un, cons, _)| {
                let partner = |c: &crate::qp::PairConstraint| if c.j == c.i { Vec3::ZERO } else { un[c.j] };
                cons.iter().any(|c| c.b - c.c.dot(un[c.i] - partner(c)) > 0.0)
            })
            .take(2000)
            .collect();
        let (m, nv) = (sc.barriers(), agents * dim);
        let (in_words, out_words) = (4 * agents + 5 * m + 1 + nv, 4 * agents + 2 + nv);
        let mut words = Vec::with_capacity(log.len() * in_words);
        for (un, cons, warm) in &log {
            let f = |x: f64| (x as f32).to_bits();
            for u in un {
                words.extend([f(u.x), f(u.y), f(u.z), 0]);
            }
            for c in cons {
                words.extend([f(c.c.x), f(c.c.y), f(c.c.z), 0]);
            }
            words.extend(cons.iter().map(|c| f(c.b)));
            words.push(warm.len() as u32);
            words.extend((0..nv).map(|t| warm.get(t).map_or(0, |&w| w as u32)));
        }
        let answers = checks::qp_general_batch(device, queue, Form::of(&sc), &words, out_words, log.len()).unwrap();
        let (mut verdicts, mut sets, mut far, mut one_agent) = (0, 0, 0, 0);
        for ((un, cons, warm), ans) in log.iter().zip(answers.chunks_exact(out_words)) {
            // The twin takes the instance rounded to f32, as the shader does.
            let r = |v: Vec3| Vec3::new(f64::from(v.x as f32), f64::from(v.y as f32), f64::from(v.z as f32));
            let un32: Vec<Vec3> = un.iter().map(|&v| r(v)).collect();
            let cons32: Vec<_> =
                cons.iter().map(|c| crate::qp::PairConstraint { c: r(c.c), b: f64::from(c.b as f32), ..*c }).collect();
            let qp = Qp { dim, u_nom: &un32, constraints: &cons32 };
            let mut twin = DualSolver::<f32>::default();
            twin.set_warm(warm);
            let mut u = vec![Vec3::ZERO; agents];
            let ok = twin.solve(&qp, &mut u);
            let shader_ok = ans[4 * agents] == 1;
            verdicts += usize::from(ok != shader_ok);
            let q = ans[4 * agents + 1] as usize;
            let active: Vec<usize> = ans[4 * agents + 2..4 * agents + 2 + q].iter().map(|&a| a as usize).collect();
            one_agent += usize::from(active.iter().any(|&a| cons[a].j == cons[a].i));
            if ok && shader_ok {
                sets += usize::from(active != twin.active());
                for (a, ua) in u.iter().enumerate() {
                    let g = Vec3::new(
                        f64::from(f32::from_bits(ans[4 * a])),
                        f64::from(f32::from_bits(ans[4 * a + 1])),
                        f64::from(f32::from_bits(ans[4 * a + 2])),
                    );
                    far += usize::from((g - *ua).length() > 1e-3 * (1.0 + ua.length()));
                }
            }
        }
        eprintln!(
            "general QP N = {agents}, dim {dim}, scene {}: {} instances ({} with a one-agent constraint active); verdicts differ {verdicts}, active sets {sets}, u beyond 1e-3 {far}",
            sc.has_scene(),
            log.len(),
            one_agent
        );
        assert!(log.len() >= 200, "N = {agents}: only {} active solves recorded", log.len());
        assert!(!sc.has_scene() || one_agent >= log.len() / 4, "the scene's QPs hold one-agent constraints");
        let few = log.len() / 100;
        assert!(
            verdicts <= few && sets <= few && far <= few,
            "N = {agents}: {verdicts}, {sets}, {far} of {}",
            log.len()
        );
    }
}

/// The f32 kernel refuses, before any work and with no adapter needed, a scenario it cannot
/// represent: a dynamics key beyond the f32 range (ψ = 1e160), and starts whose barrier terms
/// would overflow f32 with this box, alpha and psi; the same scenario within range passes.
#[test]
fn scenarios_beyond_f32_are_refused() {
    let within = Scenario { box_hi: 1e16, ..Scenario::default() };
    assert!(super::check_f32_range(&within).is_ok());
    let cases = [
        (Scenario { psi: 1e160, ..Scenario::default() }, "psi = 1e160"),
        (Scenario { dt: 1e-20, alpha: 1.0, ..Scenario::default() }, "dt = 1e-20"),
        (Scenario { box_hi: 1e17, psi: 100.0, ..Scenario::default() }, "box_hi = 1e17"),
        (
            Scenario { init: crate::scenario::Init::Circle, radius: 1e17, psi: 100.0, ..Scenario::default() },
            "radius = 1e17",
        ),
    ];
    for (sc, needle) in cases {
        let e = super::check_f32_range(&sc).unwrap_err().to_string();
        assert!(e.contains(needle) && e.contains("f32") && e.contains("cpu backend"), "{e}");
    }
    // A scene: its extent is its entries' (the arena here), and a cubic class-K cubes h.
    let robotarium = Scenario::preset("robotarium").unwrap();
    assert!(super::check_f32_range(&robotarium).is_ok());
    let far = |cubic: bool, x: f64| {
        let mut sc = robotarium.clone();
        sc.arena.x = Some([-x, x]);
        if !cubic {
            sc.class_k = crate::scenario::ClassK::Linear;
            sc.alpha = 1.0;
        }
        super::check_f32_range(&sc)
    };
    assert!(far(false, 1e7).is_ok(), "linear: h ~ 1e15 fits");
    let e = far(true, 1e7).unwrap_err().to_string();
    assert!(e.contains("arena.x = 1e7") && e.contains("cubic class_k") && e.contains("f32"), "{e}");
    let e = far(false, 1e18).unwrap_err().to_string();
    assert!(e.contains("arena.x"), "{e}");
    // More barriers than a module writes out: refused by the obstacles' count.
    let mut crowded = robotarium.clone();
    crowded.obstacle = (0..100)
        .map(|k| crate::scenario::Obstacle { center: vec![-1.5 + 0.03 * k as f64, 0.9], radius: 0.01 })
        .collect();
    let crowded = crowded.valid().unwrap();
    let Some(gpu) = backend() else { return };
    let e = gpu.check(&crowded).unwrap_err().to_string();
    assert!(e.contains("obstacle = 100 entries (1085 barriers") && e.contains("at most 1024"), "{e}");
}

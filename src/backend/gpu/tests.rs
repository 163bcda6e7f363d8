//! The gpu backend against its CPU twins, on whatever adapter wgpu finds (lavapipe in CI).
//! Without an adapter these tests say so and pass, unless PSICERT_REQUIRE_GPU=1 (CI sets it),
//! where they fail.

use crate::backend::gpu::layout::{GpuKatCase, GpuQpCase};
use crate::backend::gpu::{checks, describe, open_device, GpuBackend, GpuOptions, SwarmQp, QP_MAX_SWEEPS};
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

fn backend(batch: u32) -> Option<GpuBackend> {
    let (device, queue, info) = gpu()?;
    Some(GpuBackend::with_device(device, queue, info, GpuOptions { batch, ..GpuOptions::default() }).unwrap())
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
    let Some(gpu) = backend(4096) else { return };
    for name in ["paper", "crossing"] {
        for agents in [2, 3] {
            let sc = Scenario { agents, ..Scenario::preset(name).unwrap() };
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

/// A horizon long enough to pass lavapipe's limit of 65535 loop iterations an invocation group:
/// the run either matches the cpu backend (an adapter without the limit) or fails with the
/// truncation error; it never returns the cut-short rollouts. A horizon well inside the limit
/// runs and matches on every adapter.
#[test]
fn loops_cut_short_by_the_driver_are_an_error() {
    let Some(gpu) = backend(64) else { return };
    let crossing = Scenario::preset("crossing").unwrap();
    for steps in [5_000, 40_000] {
        let sc = Scenario { agents: 2, steps, dt: 0.001, ..crossing.clone() };
        match gpu.run(&sc, 0..16) {
            Ok(g) => {
                let c = CpuBackend.run(&sc, 0..16).unwrap();
                compare("crossing, long horizon", &sc, &g, &c);
                eprintln!("K = {steps}: the adapter ran every loop to its end");
            }
            Err(e) => {
                assert!(e.to_string().contains("cut the rollout kernel's loops short"), "K = {steps}: {e}");
                assert!(steps > 5_000, "K = {steps} is inside every known limit: {e}");
                eprintln!("K = {steps}: {e}");
            }
        }
    }
}

/// The kernel is specialised per scenario shape (agents, dim, nominal, init, noise form); the
/// shapes the presets do not use get their own pipelines and must match too.
#[test]
fn every_kernel_specialisation_matches_the_cpu_backend() {
    let Some(backend_gpu) = backend(4096) else { return };
    use crate::scenario::{Init, NoiseForm, Nominal};
    for (agents, dim, nominal, init, noise_form) in [
        (3, 3, Nominal::Goal, Init::Circle, NoiseForm::Displacement),
        (2, 3, Nominal::Zero, Init::Box, NoiseForm::Velocity),
        (3, 2, Nominal::Goal, Init::Box, NoiseForm::Displacement),
    ] {
        let sc = Scenario { agents, dim, nominal, init, noise_form, w_bar: 0.01, ..Scenario::default() };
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
    let Some(gpu) = backend(1 << 14) else { return };
    for (name, agents) in [("paper", 2), ("crossing", 3)] {
        let sc = Scenario {
            agents,
            groups: 20,
            calibration_rollouts: 2000,
            reference_rollouts: 10_000,
            ..Scenario::preset(name).unwrap()
        };
        let g = crate::certify(&gpu, &sc).unwrap();
        let c = crate::certify(&CpuBackend, &sc).unwrap();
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

#[test]
fn batch_size_does_not_change_results() {
    let (Some(small), Some(large)) = (backend(777), backend(1 << 16)) else { return };
    for name in ["paper", "crossing"] {
        let sc = Scenario { agents: 3, ..Scenario::preset(name).unwrap() };
        let a = small.run(&sc, 0..5000).unwrap();
        let b = large.run(&sc, 0..5000).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "{name}");
        // And a window far into the index space (the reference batch starts at 2^63).
        let hi = 1u64 << 63;
        let w = small.run(&sc, hi + 100..hi + 900).unwrap();
        let v = large.run(&sc, hi..hi + 900).unwrap();
        assert_eq!(format!("{w:?}"), format!("{:?}", &v[100..]));
    }
}

/// The zero-nominal fast kernel (no A_ij, no QP while every b_ij ≤ 0) and its re-runs of the
/// rollouts it flags give the full kernel's summaries bit for bit: on the paper preset (a few
/// rollouts start close enough to need the QP), and on a crowded box where most do, with
/// batches small enough that re-runs overlap the next batch and far into the index space.
#[test]
fn zero_nominal_fast_kernel_is_the_full_kernel() {
    use crate::scenario::NoiseForm;
    let Some((device, queue, info)) = gpu() else { return };
    let make = |speculate| {
        let opts = GpuOptions { batch: 1500, speculate, ..GpuOptions::default() };
        GpuBackend::with_device(device, queue, info, opts).unwrap()
    };
    let (fast, full) = (make(true), make(false));
    let paper = Scenario::preset("paper").unwrap();
    // b_ij > 0 where r² − d² < 4 w̄ r: within r < 2.4 of another agent here, at any step.
    let crowded = Scenario { box_hi: 4.0, w_bar: 0.5, ..paper.clone() };
    let cases = [
        ("paper N=2", Scenario { agents: 2, ..paper.clone() }),
        ("paper N=3", Scenario { agents: 3, ..paper.clone() }),
        (
            "paper N=3 n=3 displacement",
            Scenario { agents: 3, dim: 3, noise_form: NoiseForm::Displacement, ..paper.clone() },
        ),
        ("crowded N=2", Scenario { agents: 2, ..crowded.clone() }),
        ("crowded N=3", Scenario { agents: 3, ..crowded.clone() }),
    ];
    let hi = 1u64 << 63;
    for (name, sc) in &cases {
        sc.validate().unwrap();
        for range in [0..6000, hi - 2000..hi + 2000] {
            let before = fast.reruns();
            let a = fast.run(sc, range.clone()).unwrap();
            let reran = fast.reruns() - before;
            let b = full.run(sc, range.clone()).unwrap();
            assert_eq!(full.reruns(), 0);
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "{name} {range:?}: {reran} re-run");
            assert!(reran > 0, "{name}: no rollout exercised the re-run");
            if name.starts_with("crowded") {
                assert!(reran > 1000, "{name}: only {reran} of {} re-run", a.len());
            } else {
                assert!(reran < 200, "{name}: {reran} of {} re-run", a.len());
            }
        }
    }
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

#[test]
fn more_than_thirty_two_agents_is_a_clear_error() {
    let Some(gpu) = backend(1024) else { return };
    let sc = Scenario { agents: 33, ..Scenario::default() };
    let err = gpu.run(&sc, 0..10).unwrap_err().to_string();
    assert!(err.contains("agents") && err.contains("33") && err.contains("32"), "{err}");
}

#[test]
fn a_shader_that_fails_to_compile_is_an_error() {
    let Some((device, _, _)) = gpu() else { return };
    let broken = crate::backend::gpu::layout::rollout_module().replace("fn run_rollout(", "fn run_rollout((");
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
    let err = gpu.run(&Scenario::default(), 0..100).unwrap_err().to_string();
    assert!(err.starts_with("gpu: "), "{err}");
}

/// Near-threshold f32 rollouts are re-simulated in f64 before labelling, and the replay check
/// finds the f32 labels agreeing with f64 (Clarabel) on a seeded sample.
#[test]
fn band_refinement_and_replay_check() {
    let Some(gpu) = backend(1 << 14) else { return };
    let sc = Scenario {
        agents: 3,
        groups: 20,
        calibration_rollouts: 1000,
        reference_rollouts: 5000,
        ..Scenario::preset("crossing").unwrap()
    };
    let cert = crate::certify(&gpu, &sc).unwrap();
    let scorer = crate::score::Scorer::with_values(&sc, &cert.normalizer_values, &gpu);
    let mut batch = gpu.run(&sc, 0..1000).unwrap();
    let cpu = CpuBackend.run(&sc, 0..1000).unwrap();
    let flagged: Vec<usize> = (0..batch.len()).filter(|&k| scorer.in_band(&batch[k])).collect();
    assert_eq!(scorer.prepare(&mut batch).unwrap(), flagged.len() as u64);
    for k in flagged {
        assert_eq!(format!("{:?}", batch[k]), format!("{:?}", cpu[k]), "rollout {k} not re-simulated in f64");
    }
    let plan = crate::replay::ReplayPlan { sample: 64, strict: true };
    let check = crate::replay::replay_check(&gpu, &cert, plan).unwrap();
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

/// The swarm preset at N = 8.
fn swarm_of_8() -> Scenario {
    Scenario::preset_edited("swarm", &mut |sc| {
        sc.agents = 8;
        Ok(())
    })
    .unwrap()
}

/// The swarm kernel's raw summaries (before the cpu re-runs its failed solves) of rollouts
/// `0..count`, decoded.
fn swarm_raw(sc: &Scenario, count: u64, swarm_qp: SwarmQp) -> Vec<RolloutSummary> {
    swarm_raw_under(sc, count, None, swarm_qp)
}

/// `swarm_raw` with the driver's loop limit taken as `limit` where given (and so another plan).
fn swarm_raw_under(sc: &Scenario, count: u64, limit: Option<Option<u32>>, swarm_qp: SwarmQp) -> Vec<RolloutSummary> {
    swarm_raw_with(sc, count, swarm_qp, |engine| {
        if let Some(limit) = limit {
            engine.assume_loop_limit(limit);
        }
    })
}

/// `swarm_raw` on a swarm engine that `setup` has prepared (a limit or a plan to take).
fn swarm_raw_with(
    sc: &Scenario,
    count: u64,
    swarm_qp: SwarmQp,
    setup: impl FnOnce(&mut super::swarm::SwarmEngine),
) -> Vec<RolloutSummary> {
    let (device, queue, _) = gpu().expect("checked by the caller");
    let opts = GpuOptions { swarm_qp, ..GpuOptions::default() };
    let mut engine = super::engine::GpuEngine::new(device, queue, opts).unwrap();
    setup(engine.swarm_engine());
    let (slots, words) = (super::layout::pair_slots(sc.agents), super::layout::record_words(sc.agents));
    let mut out = Vec::new();
    engine
        .run(sc, 0..count, &mut |first, batch| {
            for (k, r) in batch.chunks_exact(words).enumerate() {
                out.push(super::layout::decode(r, slots, sc.pairs(), first + k as u64));
            }
        })
        .unwrap();
    out
}

/// The largest |h_gpu − h_cpu| / (1 + |h_cpu|) over the hmin and hmax of every pair of the
/// rollouts both have, the same of the smallest squared distance, and how many of the gpu's
/// passed every QP check.
fn swarm_difference(gpu: &[RolloutSummary], cpu: &[RolloutSummary]) -> (f64, f64, usize) {
    let (mut worst, mut distance, mut clean) = (0.0f64, 0.0f64, 0);
    for (g, c) in gpu.iter().zip(cpu) {
        assert_eq!(g.index, c.index);
        assert_eq!(g.init_failed, c.init_failed, "rollout {}: init", g.index);
        if g.solver_failures > 0 || g.init_failed {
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
    (worst, distance, clean)
}

/// The swarm kernel (f32, either QP method with its KKT check, the horizon cut into dispatches)
/// against the cpu backend (f64, exact dual QP) rollout by rollout: the sweeps at N = 4, 8 and
/// 16 (K = 25 at N = 16, for the time lavapipe takes), the dual method at N = 4, 8, 12 and 16
/// (K = 25 from N = 12; lavapipe builds its N = 16 module in about 80 s), at N = 6 in dim 3 and,
/// in its array form with the driver's plan, at N = 11 in dim 3: equal init failures,
/// and wherever the kernel's solves all passed (at least half of the rollouts with the sweeps;
/// all but 1 in 32 with the dual method) the smallest squared distance within the f32 tolerance
/// and hmin and hmax of every pair within the swarm kernel's stated h̃ tolerance.
#[test]
fn swarm_kernel_matches_the_cpu_backend() {
    let Some(_) = gpu() else { return };
    let cases = [
        (4usize, 2usize, 50usize, 64u64, SwarmQp::Sweeps),
        (8, 2, 50, 256, SwarmQp::Sweeps),
        (16, 2, 25, 32, SwarmQp::Sweeps),
    ];
    let dual = [
        (4, 2, 50, 64, SwarmQp::Dual),
        (8, 2, 50, 256, SwarmQp::Dual),
        (12, 2, 25, 32, SwarmQp::Dual),
        (16, 2, 25, 32, SwarmQp::Dual),
        (6, 3, 50, 64, SwarmQp::Dual),
        // The array form (nN = 33), its iterations capped by lavapipe's plan, the sweeps behind.
        (11, 3, 25, 32, SwarmQp::Dual),
    ];
    for (n, dim, steps, count, qp) in cases.into_iter().chain(dual) {
        let sc = Scenario::preset_edited("swarm", &mut |sc| {
            sc.agents = n;
            sc.dim = dim;
            sc.steps = steps;
            Ok(())
        })
        .unwrap();
        let cpu = CpuBackend.run(&sc, 0..count).unwrap();
        let raw = swarm_raw(&sc, count, qp);
        let (worst, distance, clean) = swarm_difference(&raw, &cpu);
        eprintln!(
            "swarm N = {n}, dim {dim}, K = {steps}, {qp:?}: {clean} of {count} rollouts with every solve passed; largest \
             difference {worst:.2e} in h̃, {distance:.2e} in the smallest squared distance"
        );
        let least = if qp == SwarmQp::Dual { count - count / 32 } else { count / 2 };
        assert!(clean as u64 >= least, "N = {n}, {qp:?}: only {clean} of {count} rollouts without a failed solve");
        assert!(worst <= super::SWARM_H_TOLERANCE, "N = {n}, {qp:?}: h̃ difference {worst:e}");
        assert!(distance <= super::F32_TOLERANCE, "N = {n}, {qp:?}: distance difference {distance:e}");
    }
}

/// The dispatch plan changes no number: the state between dispatches (x, the previous h̃, both
/// steps' multipliers of the warm start) is stored exactly, and the dual method's caps are the
/// plan's whatever its steps a dispatch. N = 8, either QP method, one step a dispatch against the
/// adapter's own plan (several steps on lavapipe, the whole horizon where there is no limit).
#[test]
fn swarm_plan_changes_no_number() {
    let Some(_) = gpu() else { return };
    let sc = swarm_of_8();
    for qp in [SwarmQp::Sweeps, SwarmQp::Dual, SwarmQp::DualAlone] {
        let dual = qp.dual(sc.agents, true);
        let own = super::swarm::plan(8, sc.dim, sc.steps, Some(65_535), QP_MAX_SWEEPS, qp).unwrap();
        let d = if dual {
            let (iterations, drops) = (u64::from(own.dual_iterations), u64::from(own.drop_rounds));
            super::swarm::dual_loops(8, sc.dim, iterations, drops)
        } else {
            0
        };
        let per_step = super::swarm::step_iterations(8, u64::from(own.sweeps), d);
        let one_step = (super::swarm::DISPATCH_ITERATIONS + per_step) as u32;
        let plan = super::swarm::plan(8, sc.dim, sc.steps, Some(one_step), QP_MAX_SWEEPS, qp).unwrap();
        assert_eq!((plan.steps_per_dispatch, plan.sweeps), (1, own.sweeps));
        assert_eq!((plan.dual_iterations, plan.drop_rounds), (own.dual_iterations, own.drop_rounds), "{qp:?}");
        assert!(own.steps_per_dispatch > 1, "{own:?}");
        let mine = swarm_raw_under(&sc, 24, Some(Some(65_535)), qp);
        let stepped = swarm_raw_under(&sc, 24, Some(Some(one_step)), qp);
        assert!(mine.iter().any(|s| s.solver_failures == 0 && !s.init_failed));
        assert_eq!(mine, stepped, "{qp:?}");
    }
}

/// A dispatch the driver cuts short (a plan made for another limit) costs time, not exactness:
/// its rollouts come back as failed solves and are re-run on the cpu. Forced here by planning the
/// whole horizon of N = 8, K = 20 000 with the dual method into one dispatch on a driver that
/// limits its loops (lavapipe: 65 535; the horizon runs several times that: a step takes one
/// iteration of the step loop, one a noise draw and one a pass of the dual method).
/// The gpu records with their `rerun_f64` flags cleared, and how many carried it.
fn without_rerun_flags(gpu: &[RolloutSummary]) -> (Vec<RolloutSummary>, u64) {
    let flagged = gpu.iter().filter(|s| s.rerun_f64).count() as u64;
    (gpu.iter().map(|s| RolloutSummary { rerun_f64: false, ..s.clone() }).collect(), flagged)
}

#[test]
fn a_dispatch_cut_by_the_driver_is_rerun_on_the_cpu() {
    let Some((device, queue, info)) = gpu() else { return };
    let sc = Scenario::preset_edited("swarm", &mut |sc| {
        sc.agents = 8;
        sc.steps = 20_000;
        Ok(())
    })
    .unwrap();
    let opts = GpuOptions { swarm_qp: SwarmQp::Dual, ..GpuOptions::default() };
    let backend = GpuBackend::with_device(device, queue, info, opts).unwrap();
    {
        let mut engine = backend.engine.lock().unwrap();
        if engine.swarm_engine().loop_limit().unwrap().is_none() {
            eprintln!("NOTE: this adapter has no loop limit: no dispatch is cut, nothing to test here");
            return;
        }
        engine.swarm_engine().assume_loop_limit(None);
    }
    let gpu = backend.run(&sc, 0..16).unwrap();
    let cpu = CpuBackend.run(&sc, 0..16).unwrap();
    let drawn = cpu.iter().filter(|s| !s.init_failed).count() as u64;
    eprintln!("swarm N = 8, K = 20 000 in one dispatch: {} of 16 rollouts re-run in f64", backend.cpu_fallbacks());
    let (gpu, flagged) = without_rerun_flags(&gpu);
    assert_eq!(gpu, cpu, "every rollout cut short is the cpu backend's own");
    assert_eq!(backend.cpu_fallbacks(), drawn);
    assert_eq!(flagged, drawn, "each re-run rollout says so (rerun_f64)");
}

/// Through the backend, a swarm rollout with a failed f32 solve is the cpu backend's own, bit
/// for bit, and counted; the others are the kernel's (never bit-equal to f64). With a cap of 40
/// sweeps at N = 8 (where a third of the rollouts have a solve of more) both kinds occur.
#[test]
fn swarm_rollouts_with_failed_solves_are_rerun_in_f64() {
    let Some((device, queue, info)) = gpu() else { return };
    let sc = swarm_of_8();
    let opts = GpuOptions { sweeps: 40, swarm_qp: SwarmQp::Sweeps, ..GpuOptions::default() };
    let backend = GpuBackend::with_device(device, queue, info, opts).unwrap();
    let (gpu, flagged) = without_rerun_flags(&backend.run(&sc, 0..16).unwrap());
    let cpu = CpuBackend.run(&sc, 0..16).unwrap();
    let exact = gpu.iter().zip(&cpu).filter(|(g, c)| g == c).count() as u64;
    // What `psicert bench` and `run` report.
    eprintln!("swarm N = 8: {} of 16 rollouts re-run in f64", backend.cpu_fallbacks());
    assert_eq!(exact, backend.cpu_fallbacks());
    assert_eq!(flagged, exact, "each re-run rollout says so (rerun_f64), and only those");
    assert!(gpu.iter().all(|s| s.solver_failures == 0 || cpu[s.index as usize].solver_failures > 0));
    assert!((1..16).contains(&exact), "expected some but not all rollouts re-run at 40 sweeps: {exact}");
}

/// With the dual method alone, a solve it leaves is a failed solve: its rollout is the cpu
/// backend's own, bit for bit, and counted (forced at N = 8 by a loop limit that leaves the
/// method one iteration a solve: every rollout's first solve needs more). Under the adapter's
/// own plan, where the method leaves no solve, its rollouts are those of the method with the
/// sweeps behind it.
#[test]
fn dual_alone_hands_what_it_leaves_to_the_cpu() {
    let Some((device, queue, info)) = gpu() else { return };
    let sc = swarm_of_8();
    let opts = GpuOptions { swarm_qp: SwarmQp::DualAlone, ..GpuOptions::default() };
    let backend = GpuBackend::with_device(device, queue, info, opts).unwrap();
    let (_, drops) = super::dual::dual_caps(8, sc.dim);
    let one = super::swarm::DISPATCH_ITERATIONS
        + super::swarm::step_iterations(8, 0, super::swarm::dual_loops(8, sc.dim, 1, drops));
    let plan = {
        let mut engine = backend.engine.lock().unwrap();
        engine.swarm_engine().assume_loop_limit(Some(one as u32));
        engine.swarm_engine().plan(&sc).unwrap()
    };
    assert_eq!((plan.steps_per_dispatch, plan.sweeps, plan.dual_iterations), (1, 0, 1), "{plan:?}");
    let gpu = backend.run(&sc, 0..16).unwrap();
    let cpu = CpuBackend.run(&sc, 0..16).unwrap();
    let drawn = cpu.iter().filter(|s| !s.init_failed).count() as u64;
    eprintln!(
        "swarm N = 8, the dual method alone, one iteration a solve: {} of 16 rollouts re-run in f64",
        backend.cpu_fallbacks()
    );
    let (gpu, flagged) = without_rerun_flags(&gpu);
    assert_eq!(gpu, cpu, "every rollout with a solve the method left is the cpu backend's own");
    assert_eq!(backend.cpu_fallbacks(), drawn);
    assert_eq!(flagged, drawn);
    let alone = swarm_raw(&sc, 64, SwarmQp::DualAlone);
    let behind = swarm_raw(&sc, 64, SwarmQp::Dual);
    assert!(alone.iter().all(|s| s.solver_failures == 0), "a solve the method left under its own plan");
    assert_eq!(alone, behind);
}

/// The dual method's array form (nN > 32; N = 11 in dim 3, nN = 33) alone, under its own caps,
/// against the cpu backend rollout by rollout. One step a dispatch, which keeps the method's
/// loops within lavapipe's limit (a plan made for that limit gives the form too few iterations
/// for a first step's solve from no warm start, and the sweeps take those solves over): the
/// first step's solve of many additions and warm-started steps after it. Every solve passes its
/// check (a dispatch the driver cut would come back as a failed solve) and the summaries agree
/// within the f32 tolerances.
#[test]
fn dual_array_form_matches_the_cpu_backend() {
    let Some(_) = gpu() else { return };
    let sc = Scenario::preset_edited("swarm", &mut |sc| {
        sc.agents = 11;
        sc.dim = 3;
        sc.steps = 25;
        Ok(())
    })
    .unwrap();
    assert!(!super::dual::written_out(sc.agents, sc.dim));
    let count = 32;
    let cpu = CpuBackend.run(&sc, 0..count).unwrap();
    let own = super::swarm::Plan { steps_per_dispatch: 1, sweeps: 0, dual_iterations: u32::MAX, drop_rounds: u32::MAX };
    let raw = swarm_raw_with(&sc, count, SwarmQp::DualAlone, |engine| engine.force_plan(own));
    let (worst, distance, clean) = swarm_difference(&raw, &cpu);
    let drawn = cpu.iter().filter(|s| !s.init_failed).count();
    eprintln!(
        "swarm N = {}, dim {}, K = {}, the dual method's array form alone: {clean} of {drawn} rollouts with every \
         solve passed; largest difference {worst:.2e} in h̃, {distance:.2e} in the smallest squared distance",
        sc.agents, sc.dim, sc.steps
    );
    assert_eq!(clean, drawn, "a solve the array form left without an answer under its own caps");
    assert!(worst <= super::SWARM_H_TOLERANCE, "h̃ difference {worst:e}");
    assert!(distance <= super::F32_TOLERANCE, "distance difference {distance:e}");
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
        assert!(e.contains(needle) && e.contains("f32") && e.contains("--backend cpu"), "{e}");
    }
}

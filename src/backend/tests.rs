//! The backends against each other and against the paper's claims: cpu (closed form, and the
//! dual QP beyond N = 3) vs reference (Clarabel), Theorem 1 forward invariance, the
//! classical-barrier special case, and failure counting.

use crate::backend::{Backend, CpuBackend, ReferenceBackend};
use crate::dynamics::lanes::Simd;
use crate::dynamics::{pair_constraints, simulate, step_terms, RolloutSummary};
use crate::qp::{Qp, QpSolver, Vec3};
use crate::scenario::Scenario;

fn preset(name: &str, agents: usize) -> Scenario {
    Scenario { agents, ..Scenario::preset(name).unwrap() }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * (1.0 + a.abs().max(b.abs()))
}

fn assert_same_outcome(a: &RolloutSummary, b: &RolloutSummary, what: &str) {
    assert_eq!(a.index, b.index);
    let ctx = format!("{what}, rollout {}", a.index);
    assert_eq!(a.violated, b.violated, "{ctx}: violated");
    assert_eq!(a.collided, b.collided, "{ctx}: collided");
    assert_eq!(a.nonfinite, b.nonfinite, "{ctx}: nonfinite");
    assert_eq!(a.init_failed, b.init_failed, "{ctx}: init_failed");
    assert_eq!(a.solver_failures, 0, "{ctx}: cpu solver failures");
    assert_eq!(b.solver_failures, 0, "{ctx}: reference solver failures");
    for (p, q) in a.pairs.iter().zip(&b.pairs) {
        assert!(close(p.hmin, q.hmin), "{ctx}: hmin {} vs {}", p.hmin, q.hmin);
        assert!(close(p.hmax, q.hmax), "{ctx}: hmax {} vs {}", p.hmax, q.hmax);
    }
    assert!(close(a.min_distance, b.min_distance), "{ctx}: min distance");
}

#[test]
fn cpu_matches_reference() {
    for name in ["paper", "crossing"] {
        for agents in [2, 3] {
            let sc = preset(name, agents).valid().unwrap();
            let cpu = CpuBackend.run(&sc, 0..200).unwrap();
            let reference = ReferenceBackend::default().run(&sc, 0..200).unwrap();
            assert_eq!(cpu.len(), 200);
            for (a, b) in cpu.iter().zip(&reference) {
                assert_same_outcome(a, b, &format!("{name} N={agents}"));
            }
        }
    }
}

/// Theorem 1: with w̄ = 0 and every pair starting safe, h̃ never goes negative.
#[test]
fn forward_invariance_without_noise() {
    for name in ["paper", "crossing"] {
        for agents in [2, 3] {
            let sc = Scenario { w_bar: 0.0, ..preset(name, agents) }.valid().unwrap();
            let out = CpuBackend.run(&sc, 0..10_000).unwrap();
            let worst = out.iter().map(|s| s.hmin()).fold(f64::INFINITY, f64::min);
            let violated = out.iter().filter(|s| s.violated).count();
            assert_eq!(violated, 0, "{name} N={agents}: {violated} rollouts with h̃ < 0 (worst {worst:e})");
            assert!(out.iter().all(|s| s.solver_failures == 0 && !s.init_failed));
        }
    }
    // And on the reference backend beyond the closed form's reach.
    let sc = Scenario { w_bar: 0.0, agents: 5, ..preset("crossing", 2) }.valid().unwrap();
    let out = ReferenceBackend::default().run(&sc, 0..20).unwrap();
    assert!(out.iter().all(|s| !s.violated && s.solver_failures == 0));
}

/// The crossing preset really exercises the filter: without it agents would collide.
#[test]
fn crossing_activates_the_filter() {
    let sc = preset("crossing", 2).valid().unwrap();
    let out = CpuBackend.run(&sc, 0..200).unwrap();
    let close_calls = out.iter().filter(|s| s.min_distance < 1.5).count();
    assert!(close_calls > 100, "only {close_calls} of 200 rollouts came near d_s");
    assert!(out.iter().all(|s| !s.collided || s.violated));
}

/// With ψ = 0 and ρ = 0 the constraint is the classical barrier 2 dᵀ(u_i − u_j) ≥ −a h.
#[test]
fn classical_barrier_special_case() {
    let sc = Scenario { agents: 3, psi: 0.0, robust_margin: false, alpha: 0.7, ..Scenario::default() };
    let x: Vec<Vec3> = vec![Vec3::new(0.3, -1.0, 0.0), Vec3::new(1.1, 0.4, 0.0), Vec3::new(-0.8, 2.0, 0.0)];
    let mut cons = pair_constraints(3);
    let (mut a, mut h) = (vec![Vec3::ZERO; 3], vec![0.0; 3]);
    step_terms(&sc, &x, &mut cons, &mut a, &mut h);
    for (p, c) in cons.iter().enumerate() {
        let d: Vec<f64> = (0..3).map(|k| x[c.i][k] - x[c.j][k]).collect();
        let r2: f64 = d.iter().map(|v| v * v).sum();
        assert_eq!(h[p], r2 - 1.0);
        for k in 0..3 {
            assert_eq!(c.c[k], 2.0 * d[k]);
        }
        assert_eq!(c.b, -0.7 * h[p]);
    }
    // And h̃ = h along a rollout: hmin is the smallest h.
    let sc = Scenario { psi: 0.0, robust_margin: false, ..preset("crossing", 2) };
    let s = simulate(&sc, 3, &mut crate::qp::ClosedForm, None);
    let mut min_h = f64::INFINITY;
    let mut steps = 0;
    simulate(
        &sc,
        3,
        &mut crate::qp::ClosedForm,
        Some(&mut |v| {
            if v.u.is_some() {
                let d: f64 = (0..3).map(|k| (v.x[0][k] - v.x[1][k]).powi(2)).sum();
                min_h = min_h.min(d - 1.0);
                steps += 1;
            }
        }),
    );
    assert_eq!(steps, sc.steps);
    assert_eq!(s.pairs[0].hmin, min_h);
}

struct Failing(f64);
impl QpSolver for Failing {
    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        u.iter_mut().zip(qp.u_nom).for_each(|(a, b)| *a = b.map(|v| v + self.0));
        false
    }
}

#[test]
fn failures_are_counted() {
    let sc = preset("crossing", 2);
    let s = simulate(&sc, 0, &mut Failing(0.0), None);
    assert_eq!(s.solver_failures as usize, sc.steps);
    assert!(!s.nonfinite);
    let s = simulate(&sc, 0, &mut Failing(f64::NAN), None);
    assert!(s.nonfinite && s.violated);
    assert_eq!(s.solver_failures, 1, "the rollout stops at the first non-finite state");
}

/// The swarm preset at N agents (dim 2 unless said).
fn swarm(agents: usize) -> Scenario {
    Scenario { agents, ..Scenario::default() }.swarm()
}

/// Beyond the closed form: cpu (the dual active-set QP) against reference (Clarabel) rollout by
/// rollout. The two solvers agree per step to Clarabel's accuracy (~1e-8 in u at its 1e-10
/// tolerance), and along 50 steps of a crowded swarm that difference grows (to 3e-8 here), so
/// hmin, hmax and the distance are compared to 1e-6 relative, the event flags exactly unless
/// the margin is within 1e-4 of its threshold.
#[test]
fn cpu_matches_reference_beyond_three_agents() {
    let near = close;
    let mut worst = 0.0f64;
    for (agents, dim, rollouts) in [(4, 2, 40), (8, 2, 24), (8, 3, 16)] {
        let sc = Scenario { dim, ..swarm(agents) }.valid().unwrap();
        let cpu = CpuBackend.run(&sc, 0..rollouts).unwrap();
        let reference = ReferenceBackend::default().run(&sc, 0..rollouts).unwrap();
        for (a, b) in cpu.iter().zip(&reference) {
            let ctx = format!("swarm N={agents} dim={dim} rollout {}", a.index);
            assert_eq!((a.solver_failures, b.solver_failures), (0, 0), "{ctx}: solver failures");
            assert_eq!(a.init_failed, b.init_failed, "{ctx}");
            for (p, q) in a.pairs.iter().zip(&b.pairs) {
                assert!(near(p.hmin, q.hmin), "{ctx}: hmin {} vs {}", p.hmin, q.hmin);
                assert!(near(p.hmax, q.hmax), "{ctx}: hmax {} vs {}", p.hmax, q.hmax);
                worst = worst.max((p.hmin - q.hmin).abs() / (1.0 + p.hmin.abs()));
            }
            assert!(near(a.min_distance, b.min_distance), "{ctx}: min distance");
            if a.hmin().abs() > 1e-4 {
                assert_eq!(a.violated, b.violated, "{ctx}: violated");
            }
            if (a.min_distance - sc.d_safe).abs() > 1e-4 {
                assert_eq!(a.collided, b.collided, "{ctx}: collided");
            }
        }
    }
    eprintln!("cpu vs reference beyond N = 3: largest relative hmin difference {worst:.2e}");
}

/// Theorem 1 for a swarm: with w̄ = 0, N = 8, h̃ never goes negative, and every QP is solved.
/// The filter is really at work: most steps have an active constraint and agents come close.
#[test]
fn forward_invariance_swarm() {
    for dim in [2, 3] {
        let sc = Scenario { w_bar: 0.0, dim, ..swarm(8) }.valid().unwrap();
        let out = CpuBackend.run(&sc, 0..1000).unwrap();
        let worst = out.iter().map(|s| s.hmin()).fold(f64::INFINITY, f64::min);
        assert!(out.iter().all(|s| !s.violated), "dim {dim}: h̃ < 0 (worst {worst:e})");
        assert!(out.iter().all(|s| s.solver_failures == 0 && !s.init_failed && !s.nonfinite));
        let close_calls = out.iter().filter(|s| s.min_distance < 1.2).count();
        assert!(close_calls > 900, "dim {dim}: only {close_calls} of 1000 rollouts came near d_s");
        let mut dual = crate::qp::DualQp::default();
        (0..20).for_each(|p| drop(simulate(&sc, p, &mut dual, None)));
        assert!(dual.stats.active_solves > 20 * 40, "dim {dim}: the filter acted in {:?}", dual.stats);
    }
}

/// The swarm's rollouts are a function of (config, index) alone: any split of the range, any
/// thread count, and the scalar loop with a fresh solver give the same bits (the warm start
/// is forgotten between rollouts).
#[test]
fn swarm_rollouts_ignore_batch_and_threads() {
    let sc = swarm(8).valid().unwrap();
    let whole = CpuBackend.run(&sc, 100..160).unwrap();
    let mut parts = CpuBackend.run(&sc, 100..113).unwrap();
    parts.extend(CpuBackend.run(&sc, 113..160).unwrap());
    assert_eq!(whole, parts);
    let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    assert_eq!(one_thread.install(|| CpuBackend.run(&sc, 100..160).unwrap()), whole);
    // A solver that ran other rollouts first, in another order.
    let mut dual = crate::qp::DualQp::default();
    for p in (100..160).rev() {
        let s = simulate(&sc, p, &mut dual, None);
        assert_eq!(s, whole[(p - 100) as usize], "rollout {p}");
        assert_eq!(s.min_distance.to_bits(), whole[(p - 100) as usize].min_distance.to_bits());
    }
}

/// Beyond 32 agents every backend says which key and range.
#[test]
fn agents_beyond_32_are_rejected() {
    // No backend can be handed one: a scenario reaches a backend only validated.
    let err = swarm(33).valid().unwrap_err();
    assert!(err.to_string().contains("agents = 33") && err.to_string().contains("2..=32"), "{err}");
    let sc = swarm(32).valid().unwrap();
    assert!(CpuBackend.check(&sc).is_ok() && ReferenceBackend::default().check(&sc).is_ok());
}

/// The `paper` preset's box is sized so that the 2-agent mean minimum distance is near the
/// paper's Table II value of about 7 (README, "Presets").
#[test]
fn paper_preset_matches_table2_distance() {
    let out = CpuBackend.run(&preset("paper", 2).valid().unwrap(), 0..5000).unwrap();
    let mean = out.iter().map(|s| s.min_distance).sum::<f64>() / out.len() as f64;
    assert!((6.5..7.5).contains(&mean), "mean min distance {mean}");
}

/// The cpu backend's lane-batched loop gives exactly the summaries of the scalar loop with the
/// closed form: every field, bit for bit, for ranges that do not fill the last lane batch, and
/// for rollouts that go non-finite or whose initial configuration fails.
#[test]
fn lane_batched_loop_is_the_scalar_loop() {
    let mut cases = Vec::new();
    for name in ["paper", "crossing"] {
        for agents in [2, 3] {
            for dim in [2, 3] {
                cases.push(Scenario { dim, ..preset(name, agents) });
            }
            cases.push(Scenario { noise_form: crate::scenario::NoiseForm::Displacement, ..preset(name, agents) });
            cases.push(Scenario { w_bar: 0.3, robust_margin: false, ..preset(name, agents) });
        }
    }
    // Unstable nominal control (|1 − kp·dt| = 1e8 per step): some rollouts overflow to ∞ at
    // different steps, others collapse onto one point (QP failures, still finite).
    let unstable = Scenario { nominal: crate::scenario::Nominal::Goal, kp: 1e9, v_max: 1e300, ..preset("paper", 3) };
    // A box too small for the separation: some configurations fail to draw.
    let cramped = Scenario { box_lo: 0.0, box_hi: 1.5, min_separation: 1.0, ..preset("paper", 3) };
    cases.push(unstable.clone());
    cases.push(cramped.clone());
    // Zero nominal control with the QP active in some lane batches and idle in others (the
    // lane loop skips A_ij and the QP when every b_ij ≤ 0 on every lane).
    cases.push(Scenario { box_hi: 4.0, w_bar: 0.5, ..preset("paper", 2) });
    cases.push(Scenario { box_hi: 6.0, w_bar: 0.2, ..preset("paper", 3) });
    for sc in &cases {
        sc.validate().unwrap();
        let range = 1_000..1_000 + 203;
        let want: Vec<RolloutSummary> =
            range.clone().map(|p| simulate(sc, p, &mut crate::qp::ClosedForm, None)).collect();
        // Every instruction-set level this CPU has (AVX-512, AVX2, baseline).
        for simd in Simd::available() {
            let mut lanes = Vec::new();
            crate::dynamics::lanes::run_with(simd, sc, range.clone(), &mut lanes);
            assert_eq!(lanes.len(), 203);
            for (got, want) in lanes.iter().zip(&want) {
                assert_eq!(got, want, "{simd:?} N={} n={} rollout {}", sc.agents, sc.dim, want.index);
                assert_eq!(got.min_distance.to_bits(), want.min_distance.to_bits());
            }
        }
    }
    let mut out = Vec::new();
    crate::dynamics::lanes::simulate_range(&unstable, 0..64, &mut out);
    let nonfinite = out.iter().filter(|s| s.nonfinite).count();
    assert!(nonfinite > 0 && nonfinite < 64, "the unstable case must overflow in some rollouts: {nonfinite}");
    out.clear();
    crate::dynamics::lanes::simulate_range(&cramped, 0..64, &mut out);
    let failed = out.iter().filter(|s| s.init_failed).count();
    assert!(failed > 0 && failed < 64, "the cramped case must fail some draws, not all: {failed}");
}

/// A crossing scene with an obstacle at the centre, walls around the circle and uneven radii:
/// every kind of barrier active on the way to the antipodes.
pub(super) fn obstacle_scene(agents: usize, dim: usize) -> Scenario {
    use crate::scenario::{Arena, Obstacle};
    let mut sc = preset("crossing", agents);
    sc.dim = dim;
    sc.radius = 3.0;
    sc.min_separation = 1.2;
    sc.v_max = 1.5;
    sc.steps = 40;
    let mut center = vec![0.0; dim];
    center[0] = 0.1;
    sc.obstacle = vec![Obstacle { center, radius: 0.6 }];
    sc.arena = Arena { x: Some([-3.6, 3.6]), y: Some([-3.6, 3.6]), z: None };
    sc
}

/// Scenes (obstacles, walls, radii, cubic class-K) on the cpu backend — the exact dual method
/// with one-agent constraints — and on the reference backend (Clarabel on the same
/// constraints), rollout by rollout: every barrier's extremes and every event agree, and the
/// barriers are reported in order (pairs, agent–obstacle, walls).
#[test]
fn scenes_match_the_reference_backend() {
    use crate::scenario::ClassK;
    for (agents, dim, rollouts) in [(2, 2, 60), (3, 2, 40), (3, 3, 30), (8, 2, 10), (8, 3, 8)] {
        for cubic in [false, true] {
            let mut sc = obstacle_scene(agents, dim);
            if cubic {
                sc.class_k = ClassK::Cubic;
                sc.alpha = 2.0;
                sc.wall_gain = Some(0.8);
            }
            let sc = sc.valid().unwrap();
            let walls = 2 * 2; // x and y walled, two walls each
            assert_eq!(sc.barriers(), sc.pairs() + agents + walls * agents);
            let cpu = CpuBackend.run(&sc, 0..rollouts).unwrap();
            let reference = ReferenceBackend::default().run(&sc, 0..rollouts).unwrap();
            let (mut near_obstacle, mut near_wall) = (0, 0);
            // Clarabel answers to its tolerance (1e-10): a contact of an obstacle, a wall and a
            // pair at once carries its error along the steps, to a few 1e-6 of h.
            let near = |x: f64, y: f64| (x - y).abs() <= 1e-5 * (1.0 + x.abs().max(y.abs()));
            for (a, b) in cpu.iter().zip(&reference) {
                let ctx = format!("scene N = {agents}, dim {dim}, cubic {cubic}, rollout {}", a.index);
                assert_eq!(a.pairs.len(), sc.barriers());
                assert_eq!((a.violated, a.collided, a.init_failed), (b.violated, b.collided, b.init_failed), "{ctx}");
                assert_eq!((a.solver_failures, b.solver_failures), (0, 0), "{ctx}");
                for (p, q) in a.pairs.iter().zip(&b.pairs) {
                    assert!(near(p.hmin, q.hmin) && near(p.hmax, q.hmax), "{ctx}: {p:?} vs {q:?}");
                }
                assert!(near(a.min_distance, b.min_distance) && near(a.min_clearance, b.min_clearance), "{ctx}");
                let p = sc.pairs();
                near_obstacle += usize::from(a.pairs[p..p + agents].iter().any(|e| e.hmin < 1.0));
                near_wall += usize::from(a.pairs[p + agents..].iter().any(|e| e.hmin < 0.5));
            }
            // The obstacle and the walls bind, or the test would compare nothing new.
            assert!(
                near_obstacle > 0 && near_wall > 0,
                "N = {agents}: {near_obstacle} near the obstacle, {near_wall} near a wall"
            );
        }
    }
}

/// The robotarium preset's filter with ψ = 0 and no disturbance margin is the testbed's
/// barrier certificate: the cpu backend's QP answers equal Clarabel's on the same constraints
/// (rollout by rollout), and at w̄ = 0 no rollout leaves the safe set (forward invariance).
#[test]
fn robotarium_is_the_certificate_and_forward_invariant() {
    let base = Scenario::preset("robotarium").unwrap();
    assert!(base.psi == 0.0 && !base.robust_margin && base.has_scene());
    let sc = Scenario { steps: 120, ..base.clone() }.valid().unwrap();
    let cpu = CpuBackend.run(&sc, 0..12).unwrap();
    let reference = ReferenceBackend::default().run(&sc, 0..12).unwrap();
    for (a, b) in cpu.iter().zip(&reference) {
        assert_same_outcome(a, b, "robotarium");
    }
    for agents in [10, 16] {
        let calm = Scenario { agents, w_bar: 0.0, steps: 200, min_separation: 0.17, ..base.clone() }.valid().unwrap();
        let out = CpuBackend.run(&calm, 0..40).unwrap();
        for s in &out {
            assert!(!s.init_failed && s.solver_failures == 0, "N = {agents}, rollout {}", s.index);
            assert!(!s.collided && !s.violated, "N = {agents}, rollout {} left the safe set: {:?}", s.index, s.hmin());
            assert!(s.min_clearance >= 0.0);
        }
    }
}

/// A scenario without a scene runs the paper model's loop: the same records whether or not the
/// scene's (empty) fields were touched.
#[test]
fn no_scene_is_the_paper_model() {
    let sc = preset("crossing", 3);
    assert!(!sc.has_scene() && sc.closed_form() && sc.barriers() == sc.pairs());
    let scene = obstacle_scene(3, 2);
    assert!(scene.has_scene() && !scene.closed_form());
}

//! The closed-form QP against Clarabel (docs/design.md §2): random instances per (N, n), including
//! near-collinear and near-coincident agents, and instances taken from real rollout states.

use crate::dynamics::{pair_constraints, simulate, step_terms};
use crate::qp::closed::{solve_lanes, LaneQp};
use crate::qp::{ClarabelQp, ClosedForm, PairConstraint, Qp, Vec3};
use crate::scenario::Scenario;
use rand::prelude::*;
use rand::rngs::StdRng;

/// Instances per (N, n).
const INSTANCES: usize = 10_000;

fn norm(u: &[Vec3]) -> f64 {
    u.iter().map(|v| v.length_squared()).sum::<f64>().sqrt()
}

/// Checks one instance; returns a description of the first failed property.
fn check(qp: &Qp) -> Result<(), String> {
    let n = qp.u_nom.len();
    let mut cf = vec![Vec3::ZERO; n];
    let mut cl = vec![Vec3::ZERO; n];
    if !ClosedForm.solve_into(qp, &mut cf) {
        return Err("closed form reported failure".into());
    }
    let status = ClarabelQp::default().solve_status(qp, &mut cl);
    if status != crate::qp::reference::SolverStatus::Solved {
        return Err(format!("Clarabel status {status:?}"));
    }
    // Every constraint holds to 1e-9, relative to the constraint's own scale.
    for c in qp.constraints {
        let scale = 1.0 + c.b.abs() + c.c.length() * norm(&cf);
        if c.slack(&cf) < -1e-9 * scale {
            return Err(format!("constraint {}-{} violated by {:e}", c.i, c.j, c.slack(&cf)));
        }
    }
    let diff: Vec<Vec3> = cf.iter().zip(&cl).map(|(a, b)| *a - *b).collect();
    if norm(&diff) > 1e-6 * (1.0 + norm(&cf)) {
        return Err(format!("‖u_cf − u_clarabel‖ = {:e}, ‖u‖ = {:e}", norm(&diff), norm(&cf)));
    }
    let (f_cf, f_cl) = (qp.objective(&cf), qp.objective(&cl));
    if f_cf > f_cl + 1e-9 * (1.0 + f_cl) {
        return Err(format!("objective {f_cf:e} above Clarabel's {f_cl:e}"));
    }
    Ok(())
}

/// Random positions: uniform, near-collinear, exactly collinear, or with a near-coincident pair.
fn positions(rng: &mut StdRng, n_agents: usize, dim: usize) -> Vec<Vec3> {
    let mut x = vec![Vec3::ZERO; n_agents];
    let uniform = |rng: &mut StdRng| -> Vec3 {
        let mut v = [0.0; 3];
        for e in v.iter_mut().take(dim) {
            *e = rng.random_range(-3.0..3.0);
        }
        Vec3::from_array(v)
    };
    match rng.random_range(0..4) {
        0 => x.iter_mut().for_each(|v| *v = uniform(rng)),
        1 | 2 => {
            // On a line through a random point, plus a perturbation of 0 (exactly collinear) or
            // of size 10^-9 … 10^-3.
            let (a, dir) = (uniform(rng), uniform(rng));
            let size = if rng.random_range(0..4) == 0 { 0.0 } else { 10f64.powf(rng.random_range(-9.0..-3.0)) };
            for v in x.iter_mut() {
                let t: f64 = rng.random_range(-1.0..1.0);
                for d in 0..dim {
                    v[d] = a[d] + t * dir[d] + size * rng.random_range(-1.0..1.0);
                }
            }
        }
        _ => {
            x.iter_mut().for_each(|v| *v = uniform(rng));
            let gap = 10f64.powf(rng.random_range(-4.0..-1.0));
            let off = uniform(rng);
            for d in 0..dim {
                x[1][d] = x[0][d] + gap * off[d] / 3.0;
            }
        }
    }
    x
}

/// One random instance: a scenario's ψ, a and w̄ drawn, positions from `positions`, u_nom
/// uniform in [−2, 2]^n. Returns (x, the constraints at x, u_nom).
fn random_qp(rng: &mut StdRng, n_agents: usize, dim: usize) -> (Vec<Vec3>, Vec<PairConstraint>, Vec<Vec3>) {
    let sc = Scenario {
        agents: n_agents,
        dim,
        psi: rng.random_range(0.0..10.0),
        alpha: rng.random_range(0.05..10.0),
        w_bar: rng.random_range(0.0..0.1),
        ..Scenario::default()
    };
    let x = positions(rng, n_agents, dim);
    let mut cons = pair_constraints(n_agents);
    let (mut a, mut h) = (vec![Vec3::ZERO; cons.len()], vec![0.0; cons.len()]);
    step_terms(&sc, &x, &mut cons, &mut a, &mut h);
    let mut u_nom = vec![Vec3::ZERO; n_agents];
    for v in u_nom.iter_mut() {
        for e in 0..dim {
            v[e] = rng.random_range(-2.0..2.0);
        }
    }
    (x, cons, u_nom)
}

fn random_instances(n_agents: usize, dim: usize, seed: u64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut failures = Vec::new();
    let mut active = 0;
    let mut instances = Vec::new();
    for k in 0..INSTANCES {
        let (x, cons, u_nom) = random_qp(&mut rng, n_agents, dim);
        let qp = Qp { dim, u_nom: &u_nom, constraints: &cons };
        active += usize::from(qp.min_slack(&u_nom) < 0.0);
        if let Err(e) = check(&qp) {
            failures.push(format!("instance {k}: {e}; x = {x:?}, u_nom = {u_nom:?}"));
        }
        instances.push((u_nom, cons));
    }
    match (n_agents, dim) {
        (2, 2) => lanes_agree::<2, 1, 2>(&instances),
        (2, _) => lanes_agree::<2, 1, 3>(&instances),
        (_, 2) => lanes_agree::<3, 3, 2>(&instances),
        _ => lanes_agree::<3, 3, 3>(&instances),
    }
    // The instances must exercise the active-set search, not only the fast path.
    assert!(active > INSTANCES / 10, "only {active} instances had an active constraint");
    assert!(failures.is_empty(), "{} of {INSTANCES} failed; first: {}", failures.len(), failures[0]);
}

/// `solve_lanes` on eight instances at once (the cpu backend's batch) gives, bit for bit, what
/// `ClosedForm` gives each alone, including the lanes that are not solved at all (`todo`).
fn lanes_agree<const A: usize, const P: usize, const D: usize>(instances: &[(Vec<Vec3>, Vec<PairConstraint>)]) {
    const L: usize = 8;
    for (b, chunk) in instances.chunks(L).enumerate() {
        let mut u_nom = [[[0.0; L]; D]; A];
        let mut c = [[[0.0; L]; D]; P];
        let mut bb = [[0.0; L]; P];
        for (l, (un, cons)) in chunk.iter().enumerate() {
            for i in 0..A {
                for e in 0..D {
                    u_nom[i][e][l] = un[i][e];
                }
            }
            for p in 0..P {
                for e in 0..D {
                    c[p][e][l] = cons[p].c[e];
                }
                bb[p][l] = cons[p].b;
            }
        }
        let pairs: [(usize, usize); P] = std::array::from_fn(|p| (chunk[0].1[p].i, chunk[0].1[p].j));
        let todo = 0b1011_1111u32; // lane 6 is left at u_nom
        let mut u = [[[f64::NAN; L]; D]; A];
        let qp = LaneQp { pairs, u_nom: &u_nom, c: &c, b: &bb };
        let solved = solve_lanes::<A, P, D, L>(&qp, todo, &mut u);
        for (l, (un, cons)) in chunk.iter().enumerate() {
            let mut want = vec![Vec3::ZERO; A];
            let ok = if todo >> l & 1 == 0 {
                want.copy_from_slice(un);
                true
            } else {
                ClosedForm.solve_into(&Qp { dim: D, u_nom: un, constraints: cons }, &mut want)
            };
            assert_eq!(solved >> l & 1 != 0, ok, "batch {b} lane {l}: solved");
            for i in 0..A {
                for e in 0..D {
                    assert_eq!(u[i][e][l].to_bits(), want[i][e].to_bits(), "batch {b} lane {l}: u[{i}][{e}]");
                }
            }
        }
    }
}

#[test]
fn random_n2_dim2() {
    random_instances(2, 2, 1);
}
#[test]
fn random_n2_dim3() {
    random_instances(2, 3, 2);
}
#[test]
fn random_n3_dim2() {
    random_instances(3, 2, 3);
}
#[test]
fn random_n3_dim3() {
    random_instances(3, 3, 4);
}

/// Rank deficiency: three exactly collinear agents squeezed together make the Gram matrix of
/// the full active set singular; the closed form must still find the optimum.
#[test]
fn collinear_squeeze() {
    let sc = Scenario { agents: 3, psi: 0.0, alpha: 1.0, w_bar: 0.0, ..Scenario::default() };
    let x = [Vec3::ZERO, Vec3::X, 2.0 * Vec3::X];
    let mut cons = pair_constraints(3);
    let (mut a, mut h) = ([Vec3::ZERO; 3], [0.0; 3]);
    step_terms(&sc, &x, &mut cons, &mut a, &mut h);
    let u_nom = [5.0 * Vec3::X, Vec3::ZERO, -5.0 * Vec3::X];
    let qp = Qp { dim: 2, u_nom: &u_nom, constraints: &cons };
    check(&qp).unwrap();
}

/// States visited by real rollouts of both presets, N = 2 and 3.
#[test]
fn instances_from_rollouts() {
    let mut checked = 0;
    let mut active = 0;
    for preset in ["paper", "crossing"] {
        for n_agents in [2, 3] {
            let sc = Scenario { agents: n_agents, ..Scenario::preset(preset).unwrap() };
            for p in 0..20 {
                let mut states: Vec<(Vec<Vec3>, Vec<Vec3>)> = Vec::new();
                simulate(
                    &sc,
                    p,
                    &mut ClosedForm,
                    Some(&mut |v| {
                        if let Some(u_nom) = v.u_nom {
                            states.push((v.x.to_vec(), u_nom.to_vec()));
                        }
                    }),
                );
                for (x, u_nom) in &states {
                    let mut cons: Vec<PairConstraint> = pair_constraints(n_agents);
                    let (mut a, mut h) = (vec![Vec3::ZERO; cons.len()], vec![0.0; cons.len()]);
                    step_terms(&sc, x, &mut cons, &mut a, &mut h);
                    let qp = Qp { dim: sc.dim, u_nom, constraints: &cons };
                    active += usize::from(qp.min_slack(u_nom) < 0.0);
                    check(&qp).unwrap_or_else(|e| panic!("{preset} N={n_agents} rollout {p}: {e}"));
                    checked += 1;
                }
            }
        }
    }
    assert_eq!(checked, 2 * 2 * 20 * 50);
    assert!(active > 100, "only {active} rollout states had an active constraint");
}

/// The dual solver against Clarabel on one instance: u within 1e-6·(1 + ‖u‖), the KKT check
/// passed, and the same active set wherever neither solver is near a tie (a multiplier and a
/// slack both small). Returns ‖u_dual − u_clarabel‖ / (1 + ‖u‖) and counts, in `tally`, the
/// referee's tolerance (1e-13 … 1e-10) and whether the multipliers were compared.
fn dual_check(qp: &Qp, dual: &mut crate::qp::DualQp, tally: &mut [usize; 5]) -> Result<f64, String> {
    use crate::qp::QpSolver;
    let n = qp.u_nom.len();
    let (mut ud, mut uc, mut z) = (vec![Vec3::ZERO; n], vec![Vec3::ZERO; n], Vec::new());
    if !dual.solve(qp, &mut ud) {
        return Err("dual solver reported failure".into());
    }
    if !dual.kkt_holds(qp, &ud) {
        return Err("KKT check fails on the accepted answer".into());
    }
    // The referee: Clarabel at the tightest tolerance it reaches (its u is about √tol from the
    // optimum, so 1e-10 alone cannot referee at 1e-6 over many constraints).
    let tight = [1e-13, 1e-12, 1e-11, 1e-10].into_iter().position(|tol| {
        ClarabelQp::with_tolerance(tol).solve_with_duals(qp, &mut uc, &mut z)
            == crate::qp::reference::SolverStatus::Solved
    });
    let Some(level) = tight else {
        return Err("Clarabel solves at no tolerance".into());
    };
    tally[level] += 1;
    let diff: Vec<Vec3> = ud.iter().zip(&uc).map(|(a, b)| *a - *b).collect();
    let err = norm(&diff) / (1.0 + norm(&ud));
    if err > 1e-6 {
        return Err(format!(
            "‖u_dual − u_clarabel‖ = {:e}, ‖u‖ = {:e}; objective {:e} vs {:e}, min slack {:e} vs {:e}, {} active, independence {:e}",
            norm(&diff),
            norm(&ud),
            qp.objective(&ud),
            qp.objective(&uc),
            qp.min_slack(&ud),
            qp.min_slack(&uc),
            dual.active().len(),
            dual.active_independence()
        ));
    }
    // The active set: where the active normals are independent the multipliers are unique, and
    // the two solvers' must agree (so a constraint active in one is active in the other unless
    // its multiplier is itself near 0: a tie).
    let lambda: Vec<f64> = dual.multipliers().collect();
    let big = 1.0 + z.iter().fold(0.0f64, |a, &b| a.max(b));
    if dual.active_independence() > 1e-4 {
        tally[4] += 1;
        for (m, c) in qp.constraints.iter().enumerate() {
            if (lambda[m] - z[m]).abs() > 1e-5 * big {
                return Err(format!("constraint {}-{}: λ = {:e} here, {:e} in Clarabel", c.i, c.j, lambda[m], z[m]));
            }
        }
    }
    // A constraint clearly slack has no multiplier in either.
    for (m, c) in qp.constraints.iter().enumerate() {
        let scale = 1.0 + c.b.abs() + c.c.length() * norm(&ud);
        if c.slack(&ud) > 1e-5 * scale && (lambda[m] != 0.0 || z[m] > 1e-6 * big) {
            return Err(format!("constraint {}-{} slack but λ = {:e}, {:e}", c.i, c.j, lambda[m], z[m]));
        }
    }
    Ok(err)
}

/// Random and degenerate instances (collinear, near-coincident) at N agents: the dual solver
/// matches Clarabel. Returns the largest relative error seen.
fn dual_instances(n_agents: usize, dim: usize, count: usize, seed: u64) -> f64 {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut dual = crate::qp::DualQp::default();
    let (mut worst, mut active, mut tally) = (0.0f64, 0, [0; 5]);
    for k in 0..count {
        let (x, cons, u_nom) = random_qp(&mut rng, n_agents, dim);
        let qp = Qp { dim, u_nom: &u_nom, constraints: &cons };
        active += usize::from(qp.min_slack(&u_nom) < 0.0);
        let err = dual_check(&qp, &mut dual, &mut tally)
            .unwrap_or_else(|e| panic!("N={n_agents} dim={dim} instance {k}: {e}; x = {x:?}, u_nom = {u_nom:?}"));
        worst = worst.max(err);
    }
    assert!(active > count / 2, "only {active} of {count} instances had an active constraint");
    assert_eq!(dual.stats.failures, 0);
    // The multipliers must be compared on most instances, not only where it is easy.
    assert!(tally[4] > count / 2, "multipliers compared on only {} of {count}", tally[4]);
    eprintln!(
        "dual QP, N = {n_agents}, dim = {dim}: {count} instances, largest error {worst:.2e}, {:?}; refereed at 1e-13/12/11/10: {:?}, multipliers compared: {}",
        dual.stats,
        &tally[..4],
        tally[4]
    );
    worst
}

#[test]
fn dual_matches_clarabel_n4_n8() {
    for dim in [2, 3] {
        dual_instances(4, dim, 2000, 10 + dim as u64);
        dual_instances(8, dim, 1000, 20 + dim as u64);
    }
}

#[test]
fn dual_matches_clarabel_n16_n32() {
    for dim in [2, 3] {
        dual_instances(16, dim, 300, 30 + dim as u64);
        dual_instances(32, dim, 100, 40 + dim as u64);
    }
}

/// At N ≤ 3 the dual solver agrees with the closed form (to round-off: they are different
/// algorithms), so the fast backends' two solvers describe one QP.
#[test]
fn dual_matches_closed_form_small_n() {
    use crate::qp::QpSolver;
    let mut rng = StdRng::seed_from_u64(50);
    let mut dual = crate::qp::DualQp::default();
    for n_agents in [2, 3] {
        for _ in 0..2000 {
            let sc = Scenario { agents: n_agents, psi: rng.random_range(0.0..10.0), ..Scenario::default() };
            let x = positions(&mut rng, n_agents, 2);
            let mut cons = pair_constraints(n_agents);
            let (mut a, mut h) = (vec![Vec3::ZERO; cons.len()], vec![0.0; cons.len()]);
            step_terms(&sc, &x, &mut cons, &mut a, &mut h);
            let u_nom: Vec<Vec3> = (0..n_agents)
                .map(|_| Vec3::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), 0.0))
                .collect();
            let qp = Qp { dim: 2, u_nom: &u_nom, constraints: &cons };
            let (mut ud, mut uc) = (vec![Vec3::ZERO; n_agents], vec![Vec3::ZERO; n_agents]);
            assert!(dual.solve(&qp, &mut ud));
            assert!(ClosedForm.solve_into(&qp, &mut uc));
            let diff: Vec<Vec3> = ud.iter().zip(&uc).map(|(a, b)| *a - *b).collect();
            assert!(norm(&diff) <= 1e-9 * (1.0 + norm(&uc)), "x = {x:?}, u_nom = {u_nom:?}: {ud:?} vs {uc:?}");
        }
    }
}

/// A step whose KKT check cannot pass (a constraint with c = 0 and b > 0: infeasible) is a
/// counted failure that reports false, never a silent u_nom.
#[test]
fn dual_infeasible_is_a_failure() {
    use crate::qp::QpSolver;
    let u_nom = [Vec3::ZERO; 4];
    let mut cons = pair_constraints(4);
    cons[0].b = 1.0;
    cons[1].c = Vec3::X;
    let qp = Qp { dim: 2, u_nom: &u_nom, constraints: &cons };
    let mut dual = crate::qp::DualQp::default();
    let mut u = [Vec3::ZERO; 4];
    assert!(!dual.solve(&qp, &mut u));
    assert_eq!(dual.stats.failures, 1);
    assert!(u.iter().all(|v| v.is_finite()));
}

/// States visited by real swarm rollouts (N = 8, 16 and 24, the filter active at nearly every
/// step, the warm start in use): the dual solver against Clarabel.
#[test]
fn dual_on_swarm_rollouts() {
    // N = 24: warm starts of ~43 constraints, past LONG_WARM, factored row by row.
    for (n_agents, rollouts) in [(8, 6), (16, 2), (24, 1)] {
        let sc = Scenario { agents: n_agents, ..Scenario::default() }.swarm();
        let mut states: Vec<(Vec<Vec3>, Vec<Vec3>)> = Vec::new();
        for p in 0..rollouts {
            simulate(
                &sc,
                p,
                &mut crate::qp::DualQp::default(),
                Some(&mut |v| {
                    if let Some(u_nom) = v.u_nom {
                        states.push((v.x.to_vec(), u_nom.to_vec()));
                    }
                }),
            );
        }
        let (mut dual, mut tally, mut active) = (crate::qp::DualQp::default(), [0; 5], 0);
        for (k, (x, u_nom)) in states.iter().enumerate() {
            let mut cons = pair_constraints(n_agents);
            let (mut a, mut h) = (vec![Vec3::ZERO; cons.len()], vec![0.0; cons.len()]);
            step_terms(&sc, x, &mut cons, &mut a, &mut h);
            let qp = Qp { dim: sc.dim, u_nom, constraints: &cons };
            active += usize::from(qp.min_slack(u_nom) < 0.0);
            dual_check(&qp, &mut dual, &mut tally).unwrap_or_else(|e| panic!("N={n_agents} state {k}: {e}"));
        }
        assert_eq!(states.len(), rollouts as usize * sc.steps);
        assert!(active > states.len() * 3 / 4, "N={n_agents}: only {active} of {} states active", states.len());
        if n_agents == 24 {
            let mean_warm = dual.stats.warm as f64 / dual.stats.active_solves as f64;
            assert!(mean_warm > super::dual::LONG_WARM as f64, "N = 24: warm starts of {mean_warm} on average");
        }
    }
}

/// The KKT check holds each constraint to the exactness contract's τ(1 + |b|) (docs/design.md
/// §2.1), a scale that does not grow with ‖u‖: a solution moved off an active constraint by
/// 1e-8 — far beyond τ(1 + |b|) = 2e-9, far within τ(1 + |b| + ‖c‖(‖u_i‖ + ‖u_j‖)) ≈ 2 for a
/// normal of length 10⁶ and inputs of 10³ — fails it, while the solution itself passes.
#[test]
fn kkt_check_holds_feasibility_to_tau_one_plus_b() {
    use crate::qp::{DualQp, QpSolver};
    let big = Vec3::new(1e6, 0.0, 0.0);
    let far = |i, j| PairConstraint { i, j, c: Vec3::new(0.0, 1.0, 0.0), b: -1e3 };
    let constraints =
        [PairConstraint { i: 0, j: 1, c: big, b: 1.0 }, far(0, 2), far(0, 3), far(1, 2), far(1, 3), far(2, 3)];
    let u_nom = [Vec3::new(0.0, 1e3, 0.0); 4];
    let qp = Qp { dim: 2, u_nom: &u_nom, constraints: &constraints };
    let mut solver = DualQp::default();
    let mut u = [Vec3::ZERO; 4];
    assert!(solver.solve(&qp, &mut u), "the QP is solved");
    assert!(solver.kkt_holds(&qp, &u));
    assert!(constraints[0].slack(&u).abs() <= 1e-9 * 2.0, "active: {}", constraints[0].slack(&u));
    // Off the active constraint by 1e-8: its slack is now −1e-8.
    u[0] -= big * (1e-8 / big.length_squared());
    let slack = constraints[0].slack(&u);
    assert!(slack < -5e-9 && slack > -2e-8, "{slack}");
    assert!(!solver.kkt_holds(&qp, &u), "a violation of 1e-8 against τ(1 + |b|) = 2e-9 passed");
}

/// One-agent constraints (an obstacle's cᵀu_i ≥ b, a wall's ±u_{i,k} ≥ b, encoded with j = i)
/// beside the pairs: the dual solver matches Clarabel on the mixed QP, and where Clarabel finds
/// it infeasible the dual solver reports a failure (never an answer).
#[test]
fn dual_matches_clarabel_with_one_agent_constraints() {
    use crate::qp::QpSolver;
    for (n_agents, dim, count, seed) in [(2, 2, 600, 71), (3, 3, 600, 72), (8, 2, 300, 73), (8, 3, 300, 74)] {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut dual = crate::qp::DualQp::default();
        let (mut tally, mut solved, mut one_active) = ([0; 5], 0, 0);
        for k in 0..count {
            let (_, mut cons, u_nom) = random_qp(&mut rng, n_agents, dim);
            for i in 0..n_agents {
                // An obstacle: a random normal and offset.
                let mut c = Vec3::ZERO;
                for e in 0..dim {
                    c[e] = rng.random_range(-2.0..2.0);
                }
                cons.push(PairConstraint { i, j: i, c, b: rng.random_range(-3.0..0.5) });
                // The two walls of one axis: u ≥ −s₁ and −u ≥ −s₂ on it.
                let axis = rng.random_range(0..dim);
                let mut e = Vec3::ZERO;
                e[axis] = 1.0;
                cons.push(PairConstraint { i, j: i, c: e, b: -rng.random_range(0.0..1.5) });
                cons.push(PairConstraint { i, j: i, c: -e, b: -rng.random_range(0.0..1.5) });
            }
            let qp = Qp { dim, u_nom: &u_nom, constraints: &cons };
            let mut uc = vec![Vec3::ZERO; n_agents];
            let status = ClarabelQp::with_tolerance(1e-10).solve_status(&qp, &mut uc);
            if status != crate::qp::reference::SolverStatus::Solved {
                let mut ud = vec![Vec3::ZERO; n_agents];
                let ok = dual.solve(&qp, &mut ud);
                assert!(
                    !ok || qp.min_slack(&ud) >= -1e-6,
                    "N={n_agents} instance {k}: Clarabel {status:?}, dual answered"
                );
                continue;
            }
            solved += 1;
            one_active += usize::from(cons.iter().filter(|c| c.j == c.i).any(|c| c.slack(&uc) < 1e-6));
            dual_check(&qp, &mut dual, &mut tally)
                .unwrap_or_else(|e| panic!("N={n_agents} dim={dim} instance {k}: {e}"));
        }
        assert!(solved > count * 3 / 4, "N={n_agents}: only {solved} of {count} solvable");
        assert!(
            one_active > solved / 2,
            "N={n_agents}: a one-agent constraint active in only {one_active} of {solved}"
        );
    }
}

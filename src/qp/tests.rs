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

fn random_instances(n_agents: usize, dim: usize, seed: u64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut failures = Vec::new();
    let mut active = 0;
    let mut instances = Vec::new();
    for k in 0..INSTANCES {
        let sc = Scenario {
            agents: n_agents,
            dim,
            psi: rng.random_range(0.0..10.0),
            alpha: rng.random_range(0.05..10.0),
            w_bar: rng.random_range(0.0..0.1),
            ..Scenario::default()
        };
        let x = positions(&mut rng, n_agents, dim);
        let mut cons = pair_constraints(n_agents);
        let (mut a, mut h) = (vec![Vec3::ZERO; cons.len()], vec![0.0; cons.len()]);
        step_terms(&sc, &x, &mut cons, &mut a, &mut h);
        let mut u_nom = vec![Vec3::ZERO; n_agents];
        for v in u_nom.iter_mut() {
            for e in 0..dim {
                v[e] = rng.random_range(-2.0..2.0);
            }
        }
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

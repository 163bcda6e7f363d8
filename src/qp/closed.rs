//! Exact solution of the pair-constrained QP for N ≤ 3 (at most three constraints) by
//! enumerating active sets (SPEC §2). CPU twin of `shaders/qp.wgsl`.
//!
//! For an active set S the candidate is the projection of u_nom onto {C_S u = b_S}:
//! u = u_nom + C_Sᵀ λ_S with (C_S C_Sᵀ) λ_S = b_S − C_S u_nom. A candidate with λ_S ≥ 0 that
//! meets every constraint satisfies the KKT conditions and is the unique optimum.
//!
//! Rank deficiency (collinear agents make the three rows of C dependent): a KKT multiplier can
//! always be chosen with linearly independent support, so active sets whose Gram matrix is
//! singular (relative determinant below `SINGULAR`) are skipped, not divided by. Near-singular
//! sets are solved with one step of iterative refinement. If round-off leaves no candidate
//! passing the KKT test, the feasible candidate of smallest objective is taken: every feasible
//! candidate's objective bounds the optimum from above and the optimum is among them.

use super::{dot, PairConstraint, Qp, QpSolver, Vec3};

/// Most agents the closed form handles (three pairs).
pub const MAX_AGENTS: usize = 3;
/// Most constraints: N(N−1)/2 at N = 3.
pub const MAX_PAIRS: usize = 3;
/// Gram determinants below this fraction of the product of the diagonal count as singular.
const SINGULAR: f64 = 1e-12;
/// Relative round-off allowed on a constraint or a multiplier sign.
const FEAS_TOL: f64 = 1e-12;

/// Non-empty active sets of up to three constraints, smallest first.
const ACTIVE_SETS: [u32; 7] = [0b001, 0b010, 0b100, 0b011, 0b101, 0b110, 0b111];

/// The closed-form solver; stateless, so one value serves every thread.
#[derive(Clone, Copy, Debug, Default)]
pub struct ClosedForm;

/// Sign pattern of C_p · C_q: rows are +c on agent i, −c on agent j.
#[inline]
fn incidence(p: &PairConstraint, q: &PairConstraint) -> f64 {
    let s = |a: usize, b: usize| if a == b { 1.0 } else { 0.0 };
    s(p.i, q.i) - s(p.i, q.j) - s(p.j, q.i) + s(p.j, q.j)
}

/// Solves the k×k system G x = r for k ≤ 3; None when G is (relatively) singular.
fn solve_small(k: usize, g: &[[f64; 3]; 3], r: &[f64; 3]) -> Option<[f64; 3]> {
    match k {
        1 => (g[0][0] > 0.0).then(|| [r[0] / g[0][0], 0.0, 0.0]),
        2 => {
            let det = g[0][0] * g[1][1] - g[0][1] * g[1][0];
            if det <= SINGULAR * g[0][0] * g[1][1] {
                return None;
            }
            Some([(r[0] * g[1][1] - g[0][1] * r[1]) / det, (g[0][0] * r[1] - g[1][0] * r[0]) / det, 0.0])
        }
        3 => {
            let c00 = g[1][1] * g[2][2] - g[1][2] * g[2][1];
            let c01 = g[1][2] * g[2][0] - g[1][0] * g[2][2];
            let c02 = g[1][0] * g[2][1] - g[1][1] * g[2][0];
            let det = g[0][0] * c00 + g[0][1] * c01 + g[0][2] * c02;
            if det <= SINGULAR * g[0][0] * g[1][1] * g[2][2] {
                return None;
            }
            let c10 = g[0][2] * g[2][1] - g[0][1] * g[2][2];
            let c11 = g[0][0] * g[2][2] - g[0][2] * g[2][0];
            let c12 = g[0][1] * g[2][0] - g[0][0] * g[2][1];
            let c20 = g[0][1] * g[1][2] - g[0][2] * g[1][1];
            let c21 = g[0][2] * g[1][0] - g[0][0] * g[1][2];
            let c22 = g[0][0] * g[1][1] - g[0][1] * g[1][0];
            // Inverse = adjugate / det; the adjugate is the transposed cofactor matrix.
            Some([
                (c00 * r[0] + c10 * r[1] + c20 * r[2]) / det,
                (c01 * r[0] + c11 * r[1] + c21 * r[2]) / det,
                (c02 * r[0] + c12 * r[1] + c22 * r[2]) / det,
            ])
        }
        _ => None,
    }
}

/// λ for active set `idx` (length k) with one refinement step; None when singular.
fn multipliers(k: usize, idx: &[usize; 3], gram: &[[f64; 3]; 3], rhs: &[f64; 3]) -> Option<[f64; 3]> {
    let mut g = [[0.0; 3]; 3];
    let mut r = [0.0; 3];
    for a in 0..k {
        r[a] = rhs[idx[a]];
        for b in 0..k {
            g[a][b] = gram[idx[a]][idx[b]];
        }
    }
    let mut lam = solve_small(k, &g, &r)?;
    let mut res = [0.0; 3];
    for a in 0..k {
        res[a] = r[a] - (0..k).map(|b| g[a][b] * lam[b]).sum::<f64>();
    }
    let fix = solve_small(k, &g, &res)?;
    for a in 0..k {
        lam[a] += fix[a];
    }
    Some(lam)
}

impl ClosedForm {
    /// Solves `qp` (N ≤ 3) into `u`. Returns false only when round-off left no candidate that
    /// meets every constraint; `u` then holds the least-violating candidate.
    pub fn solve_into(&self, qp: &Qp, u: &mut [Vec3]) -> bool {
        let n_agents = qp.u_nom.len();
        let m = qp.constraints.len();
        debug_assert!(n_agents <= MAX_AGENTS && m <= MAX_PAIRS && u.len() == n_agents);
        u.copy_from_slice(qp.u_nom);

        // Fast path: u_nom already meets every constraint, so it is the optimum.
        let mut rhs = [0.0; 3];
        let mut all_met = true;
        for (p, c) in qp.constraints.iter().enumerate() {
            let s = c.slack(qp.u_nom);
            rhs[p] = -s;
            all_met &= s >= 0.0;
        }
        if all_met {
            return true;
        }

        let mut gram = [[0.0; 3]; 3];
        for p in 0..m {
            for q in 0..m {
                let (cp, cq) = (&qp.constraints[p], &qp.constraints[q]);
                gram[p][q] = incidence(cp, cq) * dot(&cp.c, &cq.c);
            }
        }
        // Scale of each constraint, for relative tolerances.
        let mut scale = [0.0; 3];
        for (p, c) in qp.constraints.iter().enumerate() {
            let norm_c = dot(&c.c, &c.c).sqrt();
            let un = dot(&qp.u_nom[c.i], &qp.u_nom[c.i]).sqrt() + dot(&qp.u_nom[c.j], &qp.u_nom[c.j]).sqrt();
            scale[p] = 1.0 + c.b.abs() + norm_c * un;
        }

        let mut cand = [[0.0f64; 3]; MAX_AGENTS];
        let mut best: Option<(f64, [Vec3; MAX_AGENTS])> = None;
        let mut least_bad: Option<(f64, [Vec3; MAX_AGENTS])> = None;
        // Active sets by increasing size: bit p of `mask` marks constraint p active.
        for &mask in ACTIVE_SETS.iter().filter(|&&s| s < (1u32 << m)) {
            let mut idx = [0usize; 3];
            let mut k = 0;
            for p in 0..m {
                if mask & (1 << p) != 0 {
                    idx[k] = p;
                    k += 1;
                }
            }
            let Some(lam) = multipliers(k, &idx, &gram, &rhs) else { continue };
            cand[..n_agents].copy_from_slice(qp.u_nom);
            for a in 0..k {
                let c = &qp.constraints[idx[a]];
                for d in 0..3 {
                    cand[c.i][d] += lam[a] * c.c[d];
                    cand[c.j][d] -= lam[a] * c.c[d];
                }
            }
            let worst =
                (0..m).map(|p| qp.constraints[p].slack(&cand[..n_agents]) / scale[p]).fold(f64::INFINITY, f64::min);
            let feasible = worst >= -FEAS_TOL;
            let dual_ok = (0..k).all(|a| lam[a] * gram[idx[a]][idx[a]] >= -FEAS_TOL * scale[idx[a]]);
            if feasible && dual_ok {
                u.copy_from_slice(&cand[..n_agents]);
                return true;
            }
            if feasible {
                let f = qp.objective(&cand[..n_agents]);
                if best.as_ref().is_none_or(|(bf, _)| f < *bf) {
                    best = Some((f, cand));
                }
            } else if least_bad.as_ref().is_none_or(|(w, _)| worst > *w) {
                least_bad = Some((worst, cand));
            }
        }
        if let Some((_, c)) = best {
            u.copy_from_slice(&c[..n_agents]);
            return true;
        }
        if let Some((_, c)) = least_bad {
            u.copy_from_slice(&c[..n_agents]);
        }
        false
    }
}

impl QpSolver for ClosedForm {
    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        self.solve_into(qp, u)
    }
}

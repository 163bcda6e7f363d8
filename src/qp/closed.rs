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
//! sets (relative determinant below 1e-4) are solved with one step of iterative refinement. If round-off leaves no candidate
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

/// Solves the k×k system G x = r for k ≤ 3; None when G is (relatively) singular. Also returns
/// the determinant relative to the product of the diagonal (1 for k = 1), a conditioning gauge.
#[inline]
fn solve_small(k: usize, g: &[[f64; 3]; 3], r: &[f64; 3]) -> Option<([f64; 3], f64)> {
    match k {
        1 => (g[0][0] > 0.0).then(|| ([r[0] / g[0][0], 0.0, 0.0], 1.0)),
        2 => {
            let diag = g[0][0] * g[1][1];
            let det = diag - g[0][1] * g[1][0];
            if det <= SINGULAR * diag {
                return None;
            }
            Some(([(r[0] * g[1][1] - g[0][1] * r[1]) / det, (g[0][0] * r[1] - g[1][0] * r[0]) / det, 0.0], det / diag))
        }
        3 => {
            let c00 = g[1][1] * g[2][2] - g[1][2] * g[2][1];
            let c01 = g[1][2] * g[2][0] - g[1][0] * g[2][2];
            let c02 = g[1][0] * g[2][1] - g[1][1] * g[2][0];
            let det = g[0][0] * c00 + g[0][1] * c01 + g[0][2] * c02;
            let diag = g[0][0] * g[1][1] * g[2][2];
            if det <= SINGULAR * diag {
                return None;
            }
            let c10 = g[0][2] * g[2][1] - g[0][1] * g[2][2];
            let c11 = g[0][0] * g[2][2] - g[0][2] * g[2][0];
            let c12 = g[0][1] * g[2][0] - g[0][0] * g[2][1];
            let c20 = g[0][1] * g[1][2] - g[0][2] * g[1][1];
            let c21 = g[0][2] * g[1][0] - g[0][0] * g[1][2];
            let c22 = g[0][0] * g[1][1] - g[0][1] * g[1][0];
            // Inverse = adjugate / det; the adjugate is the transposed cofactor matrix.
            Some((
                [
                    (c00 * r[0] + c10 * r[1] + c20 * r[2]) / det,
                    (c01 * r[0] + c11 * r[1] + c21 * r[2]) / det,
                    (c02 * r[0] + c12 * r[1] + c22 * r[2]) / det,
                ],
                det / diag,
            ))
        }
        _ => None,
    }
}

/// Below this relative determinant a solve gets one step of iterative refinement.
const REFINE_BELOW: f64 = 1e-4;

/// λ for active set `idx` (length k); None when singular.
#[inline]
fn multipliers(k: usize, idx: &[usize; 3], gram: &[[f64; 3]; 3], rhs: &[f64; 3]) -> Option<[f64; 3]> {
    let mut g = [[0.0; 3]; 3];
    let mut r = [0.0; 3];
    for a in 0..k {
        r[a] = rhs[idx[a]];
        for b in 0..k {
            g[a][b] = gram[idx[a]][idx[b]];
        }
    }
    let (mut lam, rel_det) = solve_small(k, &g, &r)?;
    if rel_det < REFINE_BELOW {
        let mut res = [0.0; 3];
        for a in 0..k {
            res[a] = r[a] - (0..k).map(|b| g[a][b] * lam[b]).sum::<f64>();
        }
        let (fix, _) = solve_small(k, &g, &res)?;
        for a in 0..k {
            lam[a] += fix[a];
        }
    }
    Some(lam)
}

/// An evaluated active set: its multipliers (indexed by constraint) and worst scaled slack.
#[derive(Clone, Copy)]
struct Candidate {
    lam: [f64; 3],
    worst: f64,
    objective: f64,
}

impl ClosedForm {
    /// Solves `qp` (N ≤ 3) into `u`. Returns false only when round-off left no candidate that
    /// meets every constraint; `u` then holds the least-violating candidate.
    ///
    /// Candidates are evaluated in multiplier space: with slacks s at u_nom and Gram matrix G,
    /// the slacks at u_nom + C_Sᵀλ_S are s + G[:, S] λ_S and the objective is λ_Sᵀ G_S λ_S, so u
    /// is built once, for the winner. The set of constraints violated at u_nom is tried first:
    /// it is usually the optimal one.
    pub fn solve_into(&self, qp: &Qp, u: &mut [Vec3]) -> bool {
        let n_agents = qp.u_nom.len();
        let m = qp.constraints.len();
        debug_assert!(n_agents <= MAX_AGENTS && m <= MAX_PAIRS && u.len() == n_agents);
        u.copy_from_slice(qp.u_nom);

        // Fast path: u_nom already meets every constraint, so it is the optimum.
        let mut slack = [0.0; 3];
        let mut violated = 0u32;
        for (p, c) in qp.constraints.iter().enumerate() {
            slack[p] = c.slack(qp.u_nom);
            if slack[p] < 0.0 {
                violated |= 1 << p;
            }
        }
        if violated == 0 {
            return true;
        }
        let rhs = slack.map(|v| -v);

        let mut gram = [[0.0; 3]; 3];
        for p in 0..m {
            for q in p..m {
                let (cp, cq) = (&qp.constraints[p], &qp.constraints[q]);
                gram[p][q] = incidence(cp, cq) * dot(&cp.c, &cq.c);
                gram[q][p] = gram[p][q];
            }
        }
        // Scale of each constraint, for relative tolerances; needs square roots, so it is
        // computed only when a candidate lands within round-off of a bound.
        let mut scale: Option<[f64; 3]> = None;
        let mut scale_of = |p: usize| -> f64 {
            scale.get_or_insert_with(|| {
                let mut sc = [1.0; 3];
                for (q, c) in qp.constraints.iter().enumerate() {
                    let norm_c = dot(&c.c, &c.c).sqrt();
                    let un = dot(&qp.u_nom[c.i], &qp.u_nom[c.i]).sqrt() + dot(&qp.u_nom[c.j], &qp.u_nom[c.j]).sqrt();
                    sc[q] = 1.0 + c.b.abs() + norm_c * un;
                }
                sc
            })[p]
        };

        let mut best: Option<Candidate> = None;
        let mut least_bad: Option<Candidate> = None;
        let mut winner: Option<[f64; 3]> = None;
        let order = std::iter::once(violated).chain(ACTIVE_SETS.iter().copied().filter(|&s| s != violated));
        for mask in order.filter(|&s| s < (1u32 << m)) {
            let mut idx = [0usize; 3];
            let mut k = 0;
            for p in 0..m {
                if mask & (1 << p) != 0 {
                    idx[k] = p;
                    k += 1;
                }
            }
            let Some(lam_s) = multipliers(k, &idx, &gram, &rhs) else { continue };
            let mut lam = [0.0; 3];
            for a in 0..k {
                lam[idx[a]] = lam_s[a];
            }
            let mut worst = f64::INFINITY;
            let mut objective = 0.0;
            for q in 0..m {
                let s_q = slack[q] + (0..m).map(|p| gram[q][p] * lam[p]).sum::<f64>();
                objective += lam[q] * (s_q - slack[q]);
                let scaled = if s_q >= 0.0 { 0.0 } else { s_q / scale_of(q) };
                worst = worst.min(scaled);
            }
            let feasible = worst >= -FEAS_TOL;
            let dual_ok =
                (0..k).all(|a| lam_s[a] >= 0.0 || lam_s[a] * gram[idx[a]][idx[a]] >= -FEAS_TOL * scale_of(idx[a]));
            if feasible && dual_ok {
                winner = Some(lam);
                break;
            }
            let cand = Candidate { lam, worst, objective };
            if feasible {
                if best.is_none_or(|b| objective < b.objective) {
                    best = Some(cand);
                }
            } else if least_bad.is_none_or(|b| worst > b.worst) {
                least_bad = Some(cand);
            }
        }
        let (lam, ok) = match (winner, best, least_bad) {
            (Some(l), _, _) => (l, true),
            (None, Some(b), _) => (b.lam, true),
            (None, None, Some(b)) => (b.lam, false),
            (None, None, None) => return false,
        };
        for (p, c) in qp.constraints.iter().enumerate() {
            for d in 0..3 {
                u[c.i][d] += lam[p] * c.c[d];
                u[c.j][d] -= lam[p] * c.c[d];
            }
        }
        ok
    }
}

impl QpSolver for ClosedForm {
    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        self.solve_into(qp, u)
    }
}

//! Exact solution of the pair-constrained QP for N ≤ 3 (at most three constraints) by
//! enumerating active sets (docs/design.md §2). CPU twin of `shaders/qp.wgsl`.
//!
//! Written once, over lanes (`solve_lanes`: one QP per lane of a rollout batch, every candidate
//! active set evaluated on every lane without branches, then the winner picked per lane), and
//! used at L = 1 by `ClosedForm`, so the scalar and lane-batched cpu loops agree bit for bit.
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
//!
//! Candidates are evaluated in multiplier space: with slacks s at u_nom and Gram matrix G, the
//! slacks at u_nom + C_Sᵀλ_S are s + G[:, S] λ_S and the objective is λ_Sᵀ G_S λ_S, so u is built
//! once, for the winner. The winner is the first passing set in the order: the set violated at
//! u_nom (usually the optimal one), then the others smallest first.

use super::{Qp, QpSolver, Vec3};
use crate::simd::{dot, lanes, mask, sub};

/// Most agents the closed form handles (three pairs).
pub const CLOSED_FORM_AGENTS: usize = 3;
/// Most constraints: N(N−1)/2 at N = 3.
pub const CLOSED_FORM_PAIRS: usize = 3;
/// Gram determinants below this fraction of the product of the diagonal count as singular.
const SINGULAR: f64 = 1e-12;
/// Relative round-off allowed on a constraint or a multiplier sign.
const FEAS_TOL: f64 = 1e-12;
/// Below this relative determinant a solve gets one step of iterative refinement.
const REFINE_BELOW: f64 = 1e-4;

/// Non-empty active sets of up to three constraints, smallest first.
const ACTIVE_SETS: [u32; 7] = [0b001, 0b010, 0b100, 0b011, 0b101, 0b110, 0b111];

type Lanes<const L: usize> = [f64; L];

/// One QP per lane: P constraints c_pᵀ(u_i − u_j) ≥ b_p with (i, j) = `pairs[p]` on every lane,
/// A agent slots, D dimensions.
pub struct LaneQp<'a, const A: usize, const P: usize, const D: usize, const L: usize> {
    /// The constrained pairs (i, j).
    pub pairs: [(usize, usize); P],
    /// u_nom per agent, dimension and lane.
    pub u_nom: &'a [[Lanes<L>; D]; A],
    /// c_ij per pair.
    pub c: &'a [[Lanes<L>; D]; P],
    /// b_ij per pair.
    pub b: &'a [Lanes<L>; P],
}

/// The closed-form solver; stateless, so one value serves every thread.
#[derive(Clone, Copy, Debug, Default)]
pub struct ClosedForm;

/// Sign pattern of C_p · C_q: rows are +c on agent i, −c on agent j.
#[inline(always)]
fn incidence(p: (usize, usize), q: (usize, usize)) -> f64 {
    let s = |a: usize, b: usize| if a == b { 1.0 } else { 0.0 };
    s(p.0, q.0) - s(p.0, q.1) - s(p.1, q.0) + s(p.1, q.1)
}

/// a b − c d on every lane.
#[inline(always)]
fn cross_term<const L: usize>(a: &Lanes<L>, b: &Lanes<L>, c: &Lanes<L>, d: &Lanes<L>) -> Lanes<L> {
    lanes::<L>(|l| a[l] * b[l] - c[l] * d[l])
}

/// Solves the k×k system G x = r (k ≤ 3) on every lane. Also returns the mask of lanes whose
/// determinant relative to the product of the diagonal (a conditioning gauge; 1 for k = 1) is
/// below `REFINE_BELOW`, and of those where G is (relatively) singular, whose x is meaningless.
/// (Products with 1/det rather than divisions: fewer of the slow vector divides.)
#[inline(always)]
fn solve_small<const L: usize>(k: usize, g: &[[Lanes<L>; 3]; 3], r: &[Lanes<L>; 3]) -> ([Lanes<L>; 3], u32, u32) {
    match k {
        1 => {
            let x = lanes::<L>(|l| r[0][l] / g[0][0][l]);
            ([x, [0.0; L], [0.0; L]], 0, mask::<L>(|l| g[0][0][l].is_nan() || g[0][0][l] <= 0.0))
        }
        2 => {
            let diag = lanes::<L>(|l| g[0][0][l] * g[1][1][l]);
            let det = lanes::<L>(|l| diag[l] - g[0][1][l] * g[1][0][l]);
            let inv = lanes::<L>(|l| 1.0 / det[l]);
            let x0 = lanes::<L>(|l| (r[0][l] * g[1][1][l] - g[0][1][l] * r[1][l]) * inv[l]);
            let x1 = lanes::<L>(|l| (g[0][0][l] * r[1][l] - g[1][0][l] * r[0][l]) * inv[l]);
            let singular = mask::<L>(|l| det[l] <= SINGULAR * diag[l]);
            ([x0, x1, [0.0; L]], mask::<L>(|l| det[l] < REFINE_BELOW * diag[l]), singular)
        }
        _ => {
            // Cofactors c_ab of G: g_w g_x − g_y g_z for entries (row, column).
            let m = |w: (usize, usize), x: (usize, usize), y: (usize, usize), z: (usize, usize)| {
                cross_term(&g[w.0][w.1], &g[x.0][x.1], &g[y.0][y.1], &g[z.0][z.1])
            };
            let (c00, c01, c02) = (
                m((1, 1), (2, 2), (1, 2), (2, 1)),
                m((1, 2), (2, 0), (1, 0), (2, 2)),
                m((1, 0), (2, 1), (1, 1), (2, 0)),
            );
            let (c10, c11, c12) = (
                m((0, 2), (2, 1), (0, 1), (2, 2)),
                m((0, 0), (2, 2), (0, 2), (2, 0)),
                m((0, 1), (2, 0), (0, 0), (2, 1)),
            );
            let (c20, c21, c22) = (
                m((0, 1), (1, 2), (0, 2), (1, 1)),
                m((0, 2), (1, 0), (0, 0), (1, 2)),
                m((0, 0), (1, 1), (0, 1), (1, 0)),
            );
            let det = lanes::<L>(|l| g[0][0][l] * c00[l] + g[0][1][l] * c01[l] + g[0][2][l] * c02[l]);
            let diag = lanes::<L>(|l| g[0][0][l] * g[1][1][l] * g[2][2][l]);
            let singular = mask::<L>(|l| det[l] <= SINGULAR * diag[l]);
            // Inverse = adjugate / det; the adjugate is the transposed cofactor matrix.
            let inv = lanes::<L>(|l| 1.0 / det[l]);
            let x0 = lanes::<L>(|l| (c00[l] * r[0][l] + c10[l] * r[1][l] + c20[l] * r[2][l]) * inv[l]);
            let x1 = lanes::<L>(|l| (c01[l] * r[0][l] + c11[l] * r[1][l] + c21[l] * r[2][l]) * inv[l]);
            let x2 = lanes::<L>(|l| (c02[l] * r[0][l] + c12[l] * r[1][l] + c22[l] * r[2][l]) * inv[l]);
            ([x0, x1, x2], mask::<L>(|l| det[l] < REFINE_BELOW * diag[l]), singular)
        }
    }
}

/// λ_S for the active set `idx[..k]` on every lane, refined once where ill-conditioned, and the
/// mask of lanes where the set is singular.
#[inline(always)]
fn multipliers<const P: usize, const L: usize>(
    k: usize,
    idx: &[usize; 3],
    gram: &[[Lanes<L>; P]; P],
    rhs: &[Lanes<L>; P],
) -> ([Lanes<L>; 3], u32) {
    let mut g = [[[0.0; L]; 3]; 3];
    let mut r = [[0.0; L]; 3];
    for a in 0..k {
        r[a] = rhs[idx[a]];
        for b in 0..k {
            g[a][b] = gram[idx[a]][idx[b]];
        }
    }
    let (mut lam, ill, singular) = solve_small(k, &g, &r);
    let refine = ill & !singular;
    if refine != 0 {
        let mut res = [[0.0; L]; 3];
        for a in 0..k {
            let mut s = lanes::<L>(|l| g[a][0][l] * lam[0][l]);
            for b in 1..k {
                s = lanes::<L>(|l| s[l] + g[a][b][l] * lam[b][l]);
            }
            res[a] = lanes::<L>(|l| r[a][l] - s[l]);
        }
        let (fix, _, _) = solve_small(k, &g, &res);
        for a in 0..k {
            lam[a] = lanes::<L>(|l| if refine >> l & 1 != 0 { lam[a][l] + fix[a][l] } else { lam[a][l] });
        }
    }
    (lam, singular)
}

/// One active set evaluated on every lane: multipliers (indexed by constraint), objective,
/// worst scaled slack, and lane masks.
#[derive(Clone, Copy)]
struct Candidate<const P: usize, const L: usize> {
    lam: [Lanes<L>; P],
    objective: Lanes<L>,
    worst: Lanes<L>,
    /// The set's Gram matrix is regular.
    usable: u32,
    /// Every constraint holds (to round-off).
    feasible: u32,
    /// Feasible with non-negative multipliers: the KKT point.
    pass: u32,
}

/// Evaluates active set `set` on every lane.
#[inline(always)]
fn candidate<const P: usize, const L: usize>(
    set: u32,
    gram: &[[Lanes<L>; P]; P],
    slack: &[Lanes<L>; P],
    scale: &[Lanes<L>; P],
    inv_scale: &[Lanes<L>; P],
) -> Candidate<P, L> {
    let mut idx = [0usize; 3];
    let mut k = 0;
    for p in 0..P {
        if set & (1 << p) != 0 {
            idx[k] = p;
            k += 1;
        }
    }
    let mut rhs = [[0.0; L]; P];
    for p in 0..P {
        rhs[p] = lanes::<L>(|l| -slack[p][l]);
    }
    let (lam_s, singular) = multipliers(k, &idx, gram, &rhs);
    let mut lam = [[0.0; L]; P];
    for a in 0..k {
        lam[idx[a]] = lam_s[a];
    }
    let mut worst = [f64::INFINITY; L];
    let mut objective = [0.0; L];
    for q in 0..P {
        let mut t = lanes::<L>(|l| gram[q][0][l] * lam[0][l]);
        for p in 1..P {
            t = lanes::<L>(|l| t[l] + gram[q][p][l] * lam[p][l]);
        }
        let s_q = lanes::<L>(|l| slack[q][l] + t[l]);
        objective = lanes::<L>(|l| objective[l] + lam[q][l] * (s_q[l] - slack[q][l]));
        worst = lanes::<L>(|l| worst[l].min(if s_q[l] >= 0.0 { 0.0 } else { s_q[l] * inv_scale[q][l] }));
    }
    let feasible = mask::<L>(|l| worst[l] >= -FEAS_TOL);
    let mut dual_ok = u32::MAX;
    for a in 0..k {
        let (la, ia) = (lam_s[a], idx[a]);
        dual_ok &= mask::<L>(|l| la[l] >= 0.0 || la[l] * gram[ia][ia][l] >= -FEAS_TOL * scale[ia][l]);
    }
    let usable = !singular;
    Candidate { lam, objective, worst, usable, feasible: feasible & usable, pass: feasible & dual_ok & usable }
}

/// For lane `l` (every set evaluated): the first passing set in order (the violated set, then
/// the others smallest first), else the feasible one of least objective, else the least
/// violating; with whether it solves the QP. None when every set is singular.
fn choose<const P: usize, const L: usize>(
    cands: &[Candidate<P, L>; 7],
    violated: u32,
    l: usize,
) -> Option<(usize, bool)> {
    let bit = 1u32 << l;
    let order =
        std::iter::once(violated).chain(ACTIVE_SETS.iter().copied().filter(|&s| s != violated && s < (1u32 << P)));
    let (mut best, mut least_bad) = (None::<usize>, None::<usize>);
    for set in order {
        let i = set as usize - 1;
        let c = &cands[i];
        if c.usable & bit == 0 {
            continue;
        }
        if c.pass & bit != 0 {
            return Some((i, true));
        }
        if c.feasible & bit != 0 {
            if best.is_none_or(|b| c.objective[l] < cands[b].objective[l]) {
                best = Some(i);
            }
        } else if least_bad.is_none_or(|b| c.worst[l] > cands[b].worst[l]) {
            least_bad = Some(i);
        }
    }
    best.map(|b| (b, true)).or(least_bad.map(|b| (b, false)))
}

/// Solves the QP of every lane in `todo` (a lane mask) into `u`, leaving the other lanes' u at
/// u_nom. Returns the mask of lanes solved (lanes outside `todo` count as solved); a lane left
/// unsolved, where round-off left no candidate meeting every constraint, holds its
/// least-violating candidate (or u_nom if every set was singular).
#[inline(always)]
pub fn solve_lanes<const A: usize, const P: usize, const D: usize, const L: usize>(
    qp: &LaneQp<A, P, D, L>,
    todo: u32,
    u: &mut [[Lanes<L>; D]; A],
) -> u32 {
    solve_lanes_with(qp, todo, u, true)
}

/// `solve_lanes`, with the one-constraint shortcut or (for the test that checks it against the
/// search, bit for bit) without.
#[inline(always)]
fn solve_lanes_with<const A: usize, const P: usize, const D: usize, const L: usize>(
    qp: &LaneQp<A, P, D, L>,
    todo: u32,
    u: &mut [[Lanes<L>; D]; A],
    shortcut: bool,
) -> u32 {
    *u = *qp.u_nom;
    // Slacks at u_nom; u_nom meeting every constraint is the optimum (the common case: one
    // vector test per constraint, nothing else).
    let mut slack = [[0.0; L]; P];
    let mut any = 0u32;
    for p in 0..P {
        let (i, j) = qp.pairs[p];
        let s = dot(&qp.c[p], &sub(&qp.u_nom[i], &qp.u_nom[j]));
        slack[p] = lanes::<L>(|l| s[l] - qp.b[p][l]);
        any |= mask::<L>(|l| slack[p][l] < 0.0);
    }
    let todo = todo & any;
    if todo == 0 {
        return u32::MAX;
    }
    // Per lane, the set violated at u_nom: tried first.
    let mut violated = [0u32; L];
    for p in 0..P {
        for l in 0..L {
            violated[l] |= u32::from(slack[p][l] < 0.0) << p;
        }
    }
    let mut gram = [[[0.0; L]; P]; P];
    for p in 0..P {
        for q in p..P {
            let sign = incidence(qp.pairs[p], qp.pairs[q]);
            let d = dot(&qp.c[p], &qp.c[q]);
            gram[p][q] = lanes::<L>(|l| sign * d[l]);
            gram[q][p] = gram[p][q];
        }
    }
    // Scale of each constraint, for relative tolerances.
    let mut scale = [[0.0; L]; P];
    for q in 0..P {
        let (i, j) = qp.pairs[q];
        let c2 = dot(&qp.c[q], &qp.c[q]);
        let (ni, nj) = (dot(&qp.u_nom[i], &qp.u_nom[i]), dot(&qp.u_nom[j], &qp.u_nom[j]));
        scale[q] = lanes::<L>(|l| 1.0 + qp.b[q][l].abs() + c2[l].sqrt() * (ni[l].sqrt() + nj[l].sqrt()));
    }
    let mut inv_scale = [[0.0; L]; P];
    for q in 0..P {
        inv_scale[q] = lanes::<L>(|l| 1.0 / scale[q][l]);
    }
    if P == 1 && shortcut {
        // One constraint (N = 2): {0} is the only set, violated on every lane in `todo`, so the
        // search below would take it wherever it is regular (solved where feasible) — decided
        // here with lane masks, without the per-lane bookkeeping (BENCHMARKS.md).
        let c = candidate(1, &gram, &slack, &scale, &inv_scale);
        let applied = todo & c.usable;
        let lam = c.lam[0];
        let (i, j) = qp.pairs[0];
        let on = |l: usize| applied >> l & 1 != 0;
        for e in 0..D {
            let (ui, uj, ce) = (qp.u_nom[i][e], qp.u_nom[j][e], qp.c[0][e]);
            u[i][e] = lanes::<L>(|l| if on(l) { ui[l] + lam[l] * ce[l] } else { ui[l] });
            u[j][e] = lanes::<L>(|l| if on(l) { uj[l] - lam[l] * ce[l] } else { uj[l] });
        }
        return !todo | (applied & c.feasible);
    }

    // Candidates are evaluated lazily, for all lanes at once: first the sets violated at u_nom
    // (one per distinct set among the lanes), which are usually optimal; the other sets only if
    // some lane still has no winner. The choice per lane is the same as evaluating all of them.
    let empty = Candidate { lam: [[0.0; L]; P], objective: [0.0; L], worst: [0.0; L], usable: 0, feasible: 0, pass: 0 };
    let mut cands = [empty; 7];
    let mut have = 0u32;
    let mut want = 0u32;
    for l in 0..L {
        if todo >> l & 1 != 0 {
            want |= 1 << (violated[l] - 1);
        }
    }
    let mut lam = [[0.0; L]; P];
    let mut solved = !todo;
    let mut applied = 0u32;
    let mut pending = todo;
    for round in 0..2 {
        for set in 1..(1u32 << P) {
            let bit = 1u32 << (set - 1);
            if want & bit != 0 && have & bit == 0 {
                cands[set as usize - 1] = candidate(set, &gram, &slack, &scale, &inv_scale);
                have |= bit;
            }
        }
        for l in 0..L {
            if pending >> l & 1 == 0 {
                continue;
            }
            let bit = 1u32 << l;
            let chosen = if round == 0 {
                let c = violated[l] as usize - 1;
                (cands[c].pass & bit != 0).then_some((c, true))
            } else {
                choose(&cands, violated[l], l)
            };
            if let Some((c, ok)) = chosen {
                pending &= !bit;
                applied |= bit;
                if ok {
                    solved |= bit;
                }
                for p in 0..P {
                    lam[p][l] = cands[c].lam[p][l];
                }
            }
        }
        if pending == 0 {
            break;
        }
        want = u32::MAX;
    }
    if applied != 0 {
        for p in 0..P {
            let (i, j) = qp.pairs[p];
            for e in 0..D {
                u[i][e] = lanes::<L>(|l| u[i][e][l] + lam[p][l] * qp.c[p][e][l]);
                u[j][e] = lanes::<L>(|l| u[j][e][l] - lam[p][l] * qp.c[p][e][l]);
            }
        }
        for i in 0..A {
            for e in 0..D {
                u[i][e] = lanes::<L>(|l| if applied >> l & 1 != 0 { u[i][e][l] } else { qp.u_nom[i][e][l] });
            }
        }
    }
    solved
}

/// `solve_lanes` on one lane, for a QP given the scalar way.
fn solve_one<const P: usize, const D: usize>(qp: &Qp, u: &mut [Vec3]) -> bool {
    let mut u_nom = [[[0.0; 1]; D]; CLOSED_FORM_AGENTS];
    for (i, v) in qp.u_nom.iter().enumerate() {
        for e in 0..D {
            u_nom[i][e][0] = v[e];
        }
    }
    let mut pairs = [(0, 0); P];
    let mut c = [[[0.0; 1]; D]; P];
    let mut b = [[0.0; 1]; P];
    for (p, con) in qp.constraints.iter().enumerate() {
        pairs[p] = (con.i, con.j);
        for e in 0..D {
            c[p][e][0] = con.c[e];
        }
        b[p][0] = con.b;
    }
    let mut out = [[[0.0; 1]; D]; CLOSED_FORM_AGENTS];
    let solved =
        solve_lanes::<CLOSED_FORM_AGENTS, P, D, 1>(&LaneQp { pairs, u_nom: &u_nom, c: &c, b: &b }, 1, &mut out);
    u.copy_from_slice(qp.u_nom);
    for (i, v) in u.iter_mut().enumerate() {
        for e in 0..D {
            v[e] = out[i][e][0];
        }
    }
    solved & 1 != 0
}

impl ClosedForm {
    /// Solves `qp` (N ≤ 3, at most three constraints, n = 2 or 3 with components beyond n zero)
    /// into `u`. Returns false only when round-off left no candidate that meets every
    /// constraint; `u` then holds the least-violating candidate.
    pub fn solve_into(&self, qp: &Qp, u: &mut [Vec3]) -> bool {
        debug_assert!(qp.u_nom.len() <= CLOSED_FORM_AGENTS && u.len() == qp.u_nom.len());
        match (qp.constraints.len(), qp.dim) {
            (0, _) => {
                u.copy_from_slice(qp.u_nom);
                true
            }
            (1, 2) => solve_one::<1, 2>(qp, u),
            (1, _) => solve_one::<1, 3>(qp, u),
            (2, 2) => solve_one::<2, 2>(qp, u),
            (2, _) => solve_one::<2, 3>(qp, u),
            (3, 2) => solve_one::<3, 2>(qp, u),
            (3, _) => solve_one::<3, 3>(qp, u),
            (m, _) => panic!("closed form: {m} constraints (at most {CLOSED_FORM_PAIRS})"),
        }
    }
}

impl QpSolver for ClosedForm {
    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        self.solve_into(qp, u)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-constraint shortcut gives what the active-set search gives, bit for bit: u on
    /// every lane and the solved mask, regular and degenerate instances alike (c = 0, huge and
    /// non-finite entries, met and violated constraints).
    #[test]
    fn one_pair_shortcut_is_the_search() {
        const L: usize = 8;
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let specials = [0.0, -0.0, 1e300, -1e300, f64::INFINITY, f64::NAN, 1e-300];
        let mut seen_unsolved = 0;
        for round in 0..4000 {
            let mut value = |k: u64| -> f64 {
                let r = next();
                if round % 3 == 0 && r % 11 == 0 {
                    specials[(r >> 8) as usize % specials.len()]
                } else {
                    ((r >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 4.0 * (k as f64 + 1.0)
                }
            };
            let mut u_nom = [[[0.0; L]; 3]; CLOSED_FORM_AGENTS];
            let mut c = [[[0.0; L]; 3]; 1];
            let mut b = [[0.0; L]; 1];
            for l in 0..L {
                for e in 0..3 {
                    u_nom[0][e][l] = value(0);
                    u_nom[1][e][l] = value(0);
                    c[0][e][l] = if round % 5 == 0 && l % 2 == 0 { 0.0 } else { value(1) };
                }
                b[0][l] = value(2);
            }
            let qp = LaneQp::<CLOSED_FORM_AGENTS, 1, 3, L> { pairs: [(0, 1)], u_nom: &u_nom, c: &c, b: &b };
            let todo = (next() as u32) & 0xff;
            let (mut fast, mut slow) = ([[[0.0; L]; 3]; CLOSED_FORM_AGENTS], [[[0.0; L]; 3]; CLOSED_FORM_AGENTS]);
            let solved_fast = solve_lanes_with(&qp, todo, &mut fast, true);
            let solved_slow = solve_lanes_with(&qp, todo, &mut slow, false);
            assert_eq!(solved_fast, solved_slow, "round {round}");
            seen_unsolved += usize::from(solved_fast & 0xff != 0xff);
            for a in 0..CLOSED_FORM_AGENTS {
                for e in 0..3 {
                    for l in 0..L {
                        assert_eq!(
                            fast[a][e][l].to_bits(),
                            slow[a][e][l].to_bits(),
                            "round {round}, agent {a}, lane {l}"
                        );
                    }
                }
            }
        }
        assert!(seen_unsolved > 10, "only {seen_unsolved} rounds had an unsolved lane");
    }
}

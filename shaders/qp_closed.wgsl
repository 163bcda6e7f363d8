// The pair-constrained QP for N ≤ 3 by active-set enumeration, in f32.
// CPU twin: src/qp/closed.rs (same algorithm; the tolerances QP_SINGULAR and QP_FEAS_TOL of the
// generated header are sized for f32). Pairs are p = 0: (0,1), 1: (0,2), 2: (1,2).

struct Qp {
    n: u32,
    m: u32,
    unom: array<vec3<f32>, MAX_AGENTS>,
    c: array<vec3<f32>, MAX_PAIRS>,
    b: array<f32, MAX_PAIRS>,
}

struct QpResult {
    u: array<vec3<f32>, MAX_AGENTS>,
    ok: bool,
}

// The closed form keeps nothing between steps.
fn qp_new_rollout() {}

fn same(a: u32, b: u32) -> f32 {
    return select(0.0, 1.0, a == b);
}

// Sign pattern of C_p · C_q: rows are +c on agent i, −c on agent j.
fn incidence(p: u32, q: u32) -> f32 {
    return same(pair_i(p), pair_i(q)) - same(pair_i(p), pair_j(q)) - same(pair_j(p), pair_i(q)) + same(pair_j(p), pair_j(q));
}

struct Solve {
    x: vec3<f32>,
    rel_det: f32,
    ok: bool,
}

// G x = r for a 3×3 G (rows g0, g1, g2); fails when G is relatively singular. rel_det is the
// determinant over the product of the diagonal, a conditioning gauge.
fn solve3(g0: vec3<f32>, g1: vec3<f32>, g2: vec3<f32>, r: vec3<f32>) -> Solve {
    let c00 = g1.y * g2.z - g1.z * g2.y;
    let c01 = g1.z * g2.x - g1.x * g2.z;
    let c02 = g1.x * g2.y - g1.y * g2.x;
    let det = g0.x * c00 + g0.y * c01 + g0.z * c02;
    let diag = g0.x * g1.y * g2.z;
    let c10 = g0.z * g2.y - g0.y * g2.z;
    let c11 = g0.x * g2.z - g0.z * g2.x;
    let c12 = g0.y * g2.x - g0.x * g2.y;
    let c20 = g0.y * g1.z - g0.z * g1.y;
    let c21 = g0.z * g1.x - g0.x * g1.z;
    let c22 = g0.x * g1.y - g0.y * g1.x;
    let x = vec3<f32>(
        c00 * r.x + c10 * r.y + c20 * r.z,
        c01 * r.x + c11 * r.y + c21 * r.z,
        c02 * r.x + c12 * r.y + c22 * r.z) / det;
    return Solve(x, det / diag, det > QP_SINGULAR * diag);
}

// Candidates are evaluated in multiplier space, as in the CPU twin: slacks at u_nom + C_Sᵀλ are
// s + G λ and the objective is λᵀ G λ; u is built once, for the winner. The set violated at
// u_nom is tried first.
fn qp_solve(q: Qp) -> QpResult {
    var cc = q.c;
    var bb = q.b;
    var un = q.unom;
    var slack = vec3<f32>(0.0);
    var violated = 0u;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        if (p >= q.m) { break; }
        slack[p] = dot(cc[p], un[pair_i(p)] - un[pair_j(p)]) - bb[p];
        if (slack[p] < 0.0) {
            violated = violated | (1u << p);
        }
    }
    // Fast path: u_nom meets every constraint, so it is the optimum.
    if (violated == 0u) {
        return QpResult(q.unom, true);
    }
    // One pair (N = 2): the search below tries the violated set {0} first and accepts it, with
    // λ = −s / G₀₀, G₀₀ = 2‖c‖² (its 3×3 solve reduces to that division, bit for bit; a zero or
    // non-finite G₀₀ is singular, no candidate). The same u and verdict wherever s is finite (an
    // infinite s makes the search's feasibility test NaN). Written out so that a kernel
    // specialised to N = 2 drops the search: drivers that run both sides of every branch
    // (lavapipe) would pay for all of it.
    if (q.m == 1u) {
        let g = incidence(0u, 0u) * dot(cc[0], cc[0]);
        if (!(g > QP_SINGULAR * g)) {
            return QpResult(q.unom, false);
        }
        let lam = -slack[0] / g;
        var u1 = q.unom;
        u1[0] = u1[0] + lam * cc[0];
        u1[1] = u1[1] - lam * cc[0];
        return QpResult(u1, true);
    }
    var gram: array<vec3<f32>, 3>;
    var scale = vec3<f32>(1.0);
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        if (p >= q.m) { break; }
        for (var r = 0u; r < MAX_PAIRS; r = r + 1u) {
            if (r >= q.m) { break; }
            gram[p][r] = incidence(p, r) * dot(cc[p], cc[r]);
        }
        scale[p] = 1.0 + abs(bb[p]) + length(cc[p]) * (length(un[pair_i(p)]) + length(un[pair_j(p)]));
    }
    var have_best = false;
    var best_f = 0.0;
    var best = vec3<f32>(0.0);
    var have_bad = false;
    var bad_w = 0.0;
    var bad = vec3<f32>(0.0);
    var have_win = false;
    var win = vec3<f32>(0.0);
    for (var s = 0u; s < 8u; s = s + 1u) {
        var mask = violated;
        if (s > 0u) {
            // The sets 1, 2, 4, 3, 5, 6, 7 (smallest first), packed four bits each: no array.
            mask = (0x7653421u >> (4u * (s - 1u))) & 0xfu;
            if (mask == violated) {
                continue;
            }
        }
        if (mask >= (1u << q.m)) {
            continue;
        }
        // The Gram matrix of the active set, with identity rows and columns for the other
        // constraints: one 3×3 solve serves every set size, with no branch on the size and no
        // dynamic indexing (on the active rows it is exactly the k×k solve; the inactive
        // multipliers come out 0).
        let on = vec3<bool>((mask & 1u) != 0u, (mask & 2u) != 0u, (mask & 4u) != 0u);
        let h0 = select(vec3<f32>(1.0, 0.0, 0.0), gram[0], vec3<bool>(on.x) & on);
        let h1 = select(vec3<f32>(0.0, 1.0, 0.0), gram[1], vec3<bool>(on.y) & on);
        let h2 = select(vec3<f32>(0.0, 0.0, 1.0), gram[2], vec3<bool>(on.z) & on);
        let r = select(vec3<f32>(0.0), -slack, on);
        let first = solve3(h0, h1, h2, r);
        if (!first.ok) {
            continue;
        }
        var lam = first.x;
        if (first.rel_det < QP_REFINE_BELOW) {
            let res = r - vec3<f32>(dot(h0, lam), dot(h1, lam), dot(h2, lam));
            lam = lam + solve3(h0, h1, h2, res).x;
        }
        lam = select(vec3<f32>(0.0), lam, on);
        let diag = vec3<f32>(gram[0].x, gram[1].y, gram[2].z);
        let dual_ok = all(!on | (lam >= vec3<f32>(0.0)) | (lam * diag >= -QP_FEAS_TOL * scale));
        var worst = BIG;
        var f = 0.0;
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            if (p >= q.m) { break; }
            let s_p = slack[p] + dot(gram[p], lam);
            f = f + lam[p] * (s_p - slack[p]);
            worst = min(worst, select(s_p / scale[p], 0.0, s_p >= 0.0));
        }
        let feasible = worst >= -QP_FEAS_TOL;
        if (feasible && dual_ok) {
            have_win = true;
            win = lam;
            break;
        }
        if (feasible) {
            if (!have_best || f < best_f) {
                have_best = true;
                best_f = f;
                best = lam;
            }
        } else if (!have_bad || worst > bad_w) {
            have_bad = true;
            bad_w = worst;
            bad = lam;
        }
    }
    var lam = win;
    var ok = true;
    if (!have_win) {
        if (have_best) {
            lam = best;
        } else if (have_bad) {
            lam = bad;
            ok = false;
        } else {
            return QpResult(q.unom, false);
        }
    }
    var u = q.unom;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        if (p >= q.m) { break; }
        u[pair_i(p)] = u[pair_i(p)] + lam[p] * cc[p];
        u[pair_j(p)] = u[pair_j(p)] - lam[p] * cc[p];
    }
    return QpResult(u, ok);
}

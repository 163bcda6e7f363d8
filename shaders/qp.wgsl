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

fn pair_i(p: u32) -> u32 {
    return select(0u, 1u, p == 2u);
}

fn pair_j(p: u32) -> u32 {
    return select(2u, 1u, p == 0u);
}

fn same(a: u32, b: u32) -> f32 {
    return select(0.0, 1.0, a == b);
}

// Sign pattern of C_p · C_q: rows are +c on agent i, −c on agent j.
fn incidence(p: u32, q: u32) -> f32 {
    return same(pair_i(p), pair_i(q)) - same(pair_i(p), pair_j(q)) - same(pair_j(p), pair_i(q)) + same(pair_j(p), pair_j(q));
}

struct Solve {
    x: vec3<f32>,
    ok: bool,
}

// G x = r for k ≤ 3 (rows g0, g1, g2); fails when G is relatively singular.
fn solve_small(k: u32, g0: vec3<f32>, g1: vec3<f32>, g2: vec3<f32>, r: vec3<f32>) -> Solve {
    var out = Solve(vec3<f32>(0.0), false);
    if (k == 1u) {
        if (g0.x > 0.0) {
            out = Solve(vec3<f32>(r.x / g0.x, 0.0, 0.0), true);
        }
    } else if (k == 2u) {
        let det = g0.x * g1.y - g0.y * g1.x;
        if (det > QP_SINGULAR * g0.x * g1.y) {
            out = Solve(vec3<f32>((r.x * g1.y - g0.y * r.y) / det, (g0.x * r.y - g1.x * r.x) / det, 0.0), true);
        }
    } else {
        let c00 = g1.y * g2.z - g1.z * g2.y;
        let c01 = g1.z * g2.x - g1.x * g2.z;
        let c02 = g1.x * g2.y - g1.y * g2.x;
        let det = g0.x * c00 + g0.y * c01 + g0.z * c02;
        if (det > QP_SINGULAR * g0.x * g1.y * g2.z) {
            let c10 = g0.z * g2.y - g0.y * g2.z;
            let c11 = g0.x * g2.z - g0.z * g2.x;
            let c12 = g0.y * g2.x - g0.x * g2.y;
            let c20 = g0.y * g1.z - g0.z * g1.y;
            let c21 = g0.z * g1.x - g0.x * g1.z;
            let c22 = g0.x * g1.y - g0.y * g1.x;
            out = Solve(vec3<f32>(
                (c00 * r.x + c10 * r.y + c20 * r.z) / det,
                (c01 * r.x + c11 * r.y + c21 * r.z) / det,
                (c02 * r.x + c12 * r.y + c22 * r.z) / det), true);
        }
    }
    return out;
}

fn qp_slack(q: Qp, u: array<vec3<f32>, MAX_AGENTS>, p: u32) -> f32 {
    var uu = u;
    var cc = q.c;
    var bb = q.b;
    return dot(cc[p], uu[pair_i(p)] - uu[pair_j(p)]) - bb[p];
}

fn qp_objective(q: Qp, u: array<vec3<f32>, MAX_AGENTS>) -> f32 {
    var uu = u;
    var un = q.unom;
    var f = 0.0;
    for (var i = 0u; i < q.n; i = i + 1u) {
        let d = uu[i] - un[i];
        f = f + dot(d, d);
    }
    return f;
}

fn qp_solve(q: Qp) -> QpResult {
    var res = QpResult(q.unom, true);
    var cc = q.c;
    var bb = q.b;
    var un = q.unom;
    var rhs = vec3<f32>(0.0);
    var all_met = true;
    for (var p = 0u; p < q.m; p = p + 1u) {
        let s = qp_slack(q, q.unom, p);
        rhs[p] = -s;
        all_met = all_met && s >= 0.0;
    }
    // Fast path: u_nom meets every constraint, so it is the optimum.
    if (all_met) {
        return res;
    }
    var gram: array<vec3<f32>, 3>;
    var scale = vec3<f32>(1.0);
    for (var p = 0u; p < q.m; p = p + 1u) {
        for (var r = 0u; r < q.m; r = r + 1u) {
            gram[p][r] = incidence(p, r) * dot(cc[p], cc[r]);
        }
        scale[p] = 1.0 + abs(bb[p]) + length(cc[p]) * (length(un[pair_i(p)]) + length(un[pair_j(p)]));
    }
    var sets = array<u32, 7>(1u, 2u, 4u, 3u, 5u, 6u, 7u);
    var have_best = false;
    var best_f = 0.0;
    var best: array<vec3<f32>, MAX_AGENTS>;
    var have_bad = false;
    var bad_w = 0.0;
    var bad: array<vec3<f32>, MAX_AGENTS>;
    for (var s = 0u; s < 7u; s = s + 1u) {
        let mask = sets[s];
        if (mask >= (1u << q.m)) {
            continue;
        }
        var idx = vec3<u32>(0u);
        var k = 0u;
        for (var p = 0u; p < q.m; p = p + 1u) {
            if ((mask & (1u << p)) != 0u) {
                idx[k] = p;
                k = k + 1u;
            }
        }
        // The k×k Gram submatrix and right-hand side of this active set.
        var g: array<vec3<f32>, 3>;
        var r = vec3<f32>(0.0);
        for (var a = 0u; a < k; a = a + 1u) {
            r[a] = rhs[idx[a]];
            for (var b = 0u; b < k; b = b + 1u) {
                g[a][b] = gram[idx[a]][idx[b]];
            }
        }
        let first = solve_small(k, g[0], g[1], g[2], r);
        if (!first.ok) {
            continue;
        }
        // One step of iterative refinement.
        var res_r = vec3<f32>(0.0);
        for (var a = 0u; a < k; a = a + 1u) {
            res_r[a] = r[a] - dot(g[a], first.x);
        }
        let fix = solve_small(k, g[0], g[1], g[2], res_r);
        let lam = first.x + fix.x;
        var cand = q.unom;
        for (var a = 0u; a < k; a = a + 1u) {
            let p = idx[a];
            cand[pair_i(p)] = cand[pair_i(p)] + lam[a] * cc[p];
            cand[pair_j(p)] = cand[pair_j(p)] - lam[a] * cc[p];
        }
        var worst = 3.0e38;
        for (var p = 0u; p < q.m; p = p + 1u) {
            worst = min(worst, qp_slack(q, cand, p) / scale[p]);
        }
        let feasible = worst >= -QP_FEAS_TOL;
        var dual_ok = true;
        for (var a = 0u; a < k; a = a + 1u) {
            dual_ok = dual_ok && lam[a] * gram[idx[a]][idx[a]] >= -QP_FEAS_TOL * scale[idx[a]];
        }
        if (feasible && dual_ok) {
            return QpResult(cand, true);
        }
        if (feasible) {
            let f = qp_objective(q, cand);
            if (!have_best || f < best_f) {
                have_best = true;
                best_f = f;
                best = cand;
            }
        } else if (!have_bad || worst > bad_w) {
            have_bad = true;
            bad_w = worst;
            bad = cand;
        }
    }
    if (have_best) {
        return QpResult(best, true);
    }
    if (have_bad) {
        return QpResult(bad, false);
    }
    return QpResult(q.unom, false);
}

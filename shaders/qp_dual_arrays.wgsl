// The dual active-set method of shaders/qp_swarm.wgsl (1 of its header comment) in its array
// form, for the N and n where the host does not write it out (nN > 32, src/backend/gpu/dual.rs):
// the same method, its state in arrays indexed by the active set at run time. A driver keeps
// such arrays in memory (lavapipe in per-lane scratch memory, an access a loop over the lanes),
// and every loop over the active set counts against a driver's limit on the loop iterations of
// a dispatch (src/backend/gpu/swarm.rs counts them), but its code grows like nN, not (nN)³, so
// it builds at every N ≤ 32. The host prepends QP_NV = nN and writes out its loops over the
// pairs and agents as it does the kernel's.
//
// Sizes: at most nN constraints are active (their normals stay independent), and R holds
// column k's rows 0 … k from k(k + 1)/2 on: QP_RR + 15·QP_NV + 11·MAX_PAIRS + 8·MAX_AGENTS words
// an invocation with qp_solve's per-pair terms for it (vec3 arrays at a stride of 4): 35.0 KB
// at N = 32 in dim 2, 10.9 KB at N = 17, 7.0 KB at N = 11 in dim 3.

const QP_RR: u32 = QP_NV * (QP_NV + 1u) / 2u;

// Per pair, set at the start of a solve: its agents and whether it is active (its c_p, r_p and
// ‖g_p‖² are qp_solve's gi_c, gi_r, gi_g2).
var<private> gi_pi: array<u32, MAX_PAIRS>;
var<private> gi_pj: array<u32, MAX_PAIRS>;
var<private> gi_is_act: array<bool, MAX_PAIRS>;
// The warm start's candidates, in pair order.
var<private> gi_list: array<u32, MAX_PAIRS>;
// v = u − û and z (the new normal's part outside the active span), per agent.
var<private> gi_v: array<vec3<f32>, MAX_AGENTS>;
var<private> gi_z: array<vec3<f32>, MAX_AGENTS>;
// The active set: constraints, multipliers, 1/R_kk; the dual step, R's new column, scratch,
// and the Givens rotations of a drop.
var<private> gi_act: array<u32, QP_NV>;
// What the loops over the active set read of each member, by position: its agents, its c and
// its r (one indexed load each, not two through gi_act).
var<private> gi_ai: array<u32, QP_NV>;
var<private> gi_aj: array<u32, QP_NV>;
var<private> gi_ac: array<vec3<f32>, QP_NV>;
var<private> gi_ar: array<f32, QP_NV>;
var<private> gi_mu: array<f32, QP_NV>;
var<private> gi_inv: array<f32, QP_NV>;
var<private> gi_stp: array<f32, QP_NV>;
var<private> gi_y: array<f32, QP_NV>;
var<private> gi_w: array<f32, QP_NV>;
var<private> gi_gc: array<f32, QP_NV>;
var<private> gi_gs: array<f32, QP_NV>;
var<private> gi_rr: array<f32, QP_RR>;
var<private> gi_q: u32;

fn gi_col(k: u32) -> u32 {
    return k * (k + 1u) / 2u;
}

// g_aᵀg_p for the active member at position k and a pair p = (pi, pj) not active, with c_p:
// ±c_a·c_p where they share an agent, else 0.
fn gi_gram(k: u32, pi: u32, pj: u32, cp: vec3<f32>) -> f32 {
    let ai = gi_ai[k];
    let aj = gi_aj[k];
    let d = dot(gi_ac[k], cp);
    let plus = ai == pi || aj == pj;
    let minus = ai == pj || aj == pi;
    return select(select(0.0, -d, minus), d, plus);
}

// g_aᵀw for the active member at position k and w per agent.
fn gi_along(k: u32, w: ptr<private, array<vec3<f32>, MAX_AGENTS>>) -> f32 {
    return dot(gi_ac[k], (*w)[gi_ai[k]] - (*w)[gi_aj[k]]);
}

// Solves RᵀR x = x in place over the active set.
fn gi_solve(x: ptr<private, array<f32, QP_NV>>) {
    let n = gi_q;
    for (var k = 0u; k < n; k = k + 1u) {
        let base = gi_col(k);
        var e = (*x)[k];
        for (var l = 0u; l < k; l = l + 1u) {
            e = e - gi_rr[base + l] * (*x)[l];
        }
        (*x)[k] = e * gi_inv[k];
    }
    for (var kk = 0u; kk < n; kk = kk + 1u) {
        let k = n - 1u - kk;
        var e = (*x)[k];
        for (var m = k + 1u; m < n; m = m + 1u) {
            e = e - gi_rr[gi_col(m) + k] * (*x)[m];
        }
        (*x)[k] = e * gi_inv[k];
    }
}

// z −= Σ_k x_k g_{a_k}.
fn gi_subtract(x: ptr<private, array<f32, QP_NV>>) {
    let n = gi_q;
    for (var k = 0u; k < n; k = k + 1u) {
        let s = (*x)[k] * gi_ac[k];
        gi_z[gi_ai[k]] = gi_z[gi_ai[k]] - s;
        gi_z[gi_aj[k]] = gi_z[gi_aj[k]] + s;
    }
}

// z = g_p − N_A stp with stp = (N_AᵀN_A)⁻¹N_Aᵀg_p, by two passes of Gram–Schmidt, and
// y = R·stp (R's new column if p is added); returns ‖z‖².
fn gi_directions(p: u32) -> f32 {
    let n = gi_q;
    let pi = gi_pi[p];
    let pj = gi_pj[p];
    let cp = gi_c[p];
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        gi_z[a] = vec3<f32>(0.0);
    }
    gi_z[pi] = cp;
    gi_z[pj] = -cp;
    for (var k = 0u; k < n; k = k + 1u) {
        gi_stp[k] = gi_gram(k, pi, pj, cp);
    }
    gi_solve(&gi_stp);
    gi_subtract(&gi_stp);
    // The second pass: what of z the first left inside the span.
    for (var k = 0u; k < n; k = k + 1u) {
        gi_w[k] = gi_along(k, &gi_z);
    }
    gi_solve(&gi_w);
    gi_subtract(&gi_w);
    for (var k = 0u; k < n; k = k + 1u) {
        gi_stp[k] = gi_stp[k] + gi_w[k];
        var s = 0.0;
        for (var m = k; m < n; m = m + 1u) {
            s = s + gi_rr[gi_col(m) + k] * gi_stp[m];
        }
        gi_y[k] = s;
    }
    var zz = 0.0;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        zz = zz + dot(gi_z[a], gi_z[a]);
    }
    return zz;
}

// Adds constraint p with multiplier mu; y and ‖z‖ are R's new column.
fn gi_add(p: u32, mu: f32, znorm: f32) {
    let n = gi_q;
    let base = gi_col(n);
    for (var k = 0u; k < n; k = k + 1u) {
        gi_rr[base + k] = gi_y[k];
    }
    gi_rr[base + n] = znorm;
    gi_inv[n] = 1.0 / znorm;
    gi_act[n] = p;
    gi_ai[n] = gi_pi[p];
    gi_aj[n] = gi_pj[p];
    gi_ac[n] = gi_c[p];
    gi_ar[n] = gi_r[p];
    gi_mu[n] = mu;
    gi_is_act[p] = true;
    gi_q = n + 1u;
}

// Drops the active constraint at position l: each later column moves one to the left, turned by
// the Givens rotations found for the columns before it, then back to triangular by its own.
fn gi_drop(l: u32) {
    let n = gi_q;
    for (var col = l; col + 1u < n; col = col + 1u) {
        let src = gi_col(col + 1u);
        for (var x = 0u; x < col + 2u; x = x + 1u) {
            gi_y[x] = gi_rr[src + x];
        }
        for (var x = l; x < col; x = x + 1u) {
            let a = gi_y[x];
            let b = gi_y[x + 1u];
            gi_y[x] = gi_gc[x] * a + gi_gs[x] * b;
            gi_y[x + 1u] = -gi_gs[x] * a + gi_gc[x] * b;
        }
        let a = gi_y[col];
        let b = gi_y[col + 1u];
        var cs = 1.0;
        var sn = 0.0;
        var top = a;
        if (b != 0.0) {
            top = sqrt(a * a + b * b);
            cs = a / top;
            sn = b / top;
        }
        gi_gc[col] = cs;
        gi_gs[col] = sn;
        gi_y[col] = top;
        let dst = gi_col(col);
        for (var x = 0u; x <= col; x = x + 1u) {
            gi_rr[dst + x] = gi_y[x];
        }
        gi_inv[col] = 1.0 / top;
    }
    gi_is_act[gi_act[l]] = false;
    for (var k = l; k + 1u < n; k = k + 1u) {
        gi_act[k] = gi_act[k + 1u];
        gi_ai[k] = gi_ai[k + 1u];
        gi_aj[k] = gi_aj[k + 1u];
        gi_ac[k] = gi_ac[k + 1u];
        gi_ar[k] = gi_ar[k + 1u];
        gi_mu[k] = gi_mu[k + 1u];
    }
    gi_q = n - 1u;
}

// The method from the last step's active set (the pairs with λ > 0 in `qp_lambda`): false when
// it stops without an answer (a cap, or a constraint no step can meet); else true with the
// answer's multipliers in gi_lam.
fn qp_dual(tol: ptr<function, array<f32, MAX_PAIRS>>) -> bool {
    let nv = QP_NV;
    gi_q = 0u;
    var candidates = 0u;
    var ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        gi_pi[p] = ij.x;
        gi_pj[p] = ij.y;
        ij = pair_next(ij);
        gi_is_act[p] = false;
        gi_list[candidates] = p;
        candidates = candidates + select(0u, 1u, qp_lambda[p] > 0.0 && gi_g2[p] > 0.0);
    }
    // The warm start: R by Cholesky of the candidates' Gram matrix, in pair order; a column
    // whose part outside the span is below QP_DUAL_DEPENDENT of its length is left out (the
    // method adds it if it is violated).
    // (At most n·N candidates are looked at: any subset of constraints is a valid start.)
    let looked = min(candidates, nv);
    for (var t = 0u; t < looked; t = t + 1u) {
        if (gi_q == nv) {
            break;
        }
        let p = gi_list[t];
        let pi = gi_pi[p];
        let pj = gi_pj[p];
        let cp = gi_c[p];
        let n = gi_q;
        var yy = 0.0;
        for (var k = 0u; k < n; k = k + 1u) {
            let base = gi_col(k);
            var e = gi_gram(k, pi, pj, cp);
            for (var l = 0u; l < k; l = l + 1u) {
                e = e - gi_rr[base + l] * gi_y[l];
            }
            let y = e * gi_inv[k];
            gi_y[k] = y;
            yy = yy + y * y;
        }
        let d = gi_g2[p] - yy;
        if (d > QP_DUAL_DEPENDENT * QP_DUAL_DEPENDENT * gi_g2[p]) {
            gi_add(p, 0.0, sqrt(d));
        }
    }
    // Its multipliers (N_WᵀN_W)⁻¹r_W, dropping the most negative while one is.
    var rounds = 0u;
    loop {
        rounds = rounds + 1u;
        if (rounds > QP_DUAL_DROP_ROUNDS) {
            return false;
        }
        let n = gi_q;
        for (var k = 0u; k < n; k = k + 1u) {
            gi_w[k] = gi_ar[k];
        }
        gi_solve(&gi_w);
        var worst = n;
        var least = 0.0;
        for (var k = 0u; k < n; k = k + 1u) {
            if (gi_w[k] < least) {
                least = gi_w[k];
                worst = k;
            }
        }
        if (worst == n) {
            break;
        }
        gi_drop(worst);
    }
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        gi_v[a] = vec3<f32>(0.0);
    }
    for (var k = 0u; k < gi_q; k = k + 1u) {
        gi_mu[k] = gi_w[k];
        let s = gi_w[k] * gi_ac[k];
        gi_v[gi_ai[k]] = gi_v[gi_ai[k]] + s;
        gi_v[gi_aj[k]] = gi_v[gi_aj[k]] - s;
    }
    let cap = min(4u * (MAX_PAIRS + nv) + 16u, QP_DUAL_ITERATIONS);
    var iterations = 0u;
    // One loop, one iteration of the method a pass (a new violated constraint looked for when the
    // last one was added), so that lanes in lockstep take its passes together.
    var p = MAX_PAIRS;
    var mu_p = 0.0;
    loop {
        if (p == MAX_PAIRS) {
            // The most violated constraint (by distance to its half-space) not yet active.
            var best = 0.0;
            for (var m = 0u; m < MAX_PAIRS; m = m + 1u) {
                let s = dot(gi_c[m], gi_v[gi_pi[m]] - gi_v[gi_pj[m]]) - gi_r[m];
                let dist = s * inverseSqrt(max(gi_g2[m], 1e-30));
                let violated = !gi_is_act[m] && gi_g2[m] > 0.0 && s < -QP_DUAL_VIOLATED * (*tol)[m];
                let better = violated && (p == MAX_PAIRS || dist < best);
                p = select(p, m, better);
                best = select(best, dist, better);
            }
            if (p == MAX_PAIRS) {
                break;
            }
            mu_p = 0.0;
        }
        iterations = iterations + 1u;
        if (iterations > cap) {
            return false;
        }
        let zg = gi_directions(p);
        let n = gi_q;
        let dependent = zg <= QP_DUAL_DEPENDENT * QP_DUAL_DEPENDENT * gi_g2[p];
        // The largest dual step keeping every active multiplier ≥ 0, and who limits it.
        var t1 = BIG;
        var limit = n;
        for (var k = 0u; k < n; k = k + 1u) {
            let s = gi_stp[k];
            if (s > 0.0 && gi_mu[k] / s < t1) {
                t1 = gi_mu[k] / s;
                limit = k;
            }
        }
        let slack = dot(gi_c[p], gi_v[gi_pi[p]] - gi_v[gi_pj[p]]) - gi_r[p];
        var t2 = BIG;
        if (!dependent) {
            t2 = max(-slack / zg, 0.0);
        }
        let t = min(t1, t2);
        if (!(t < BIG)) {
            return false;
        }
        if (!dependent) {
            for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
                gi_v[a] = gi_v[a] + t * gi_z[a];
            }
        }
        for (var k = 0u; k < n; k = k + 1u) {
            gi_mu[k] = max(gi_mu[k] - t * gi_stp[k], 0.0);
        }
        mu_p = mu_p + t;
        if (t2 <= t1) {
            // nN independent normals span everything, so a full set takes no more: round-off
            // found a part outside their span, and the solve has no answer.
            if (gi_q == nv) {
                return false;
            }
            gi_add(p, mu_p, sqrt(zg));
            p = MAX_PAIRS;
        } else {
            gi_drop(limit);
        }
    }
    // The answer's multipliers, per pair.
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        gi_lam[p] = 0.0;
    }
    for (var k = 0u; k < gi_q; k = k + 1u) {
        gi_lam[gi_act[k]] = gi_mu[k];
    }
    return true;
}

// The QP for any N in f32: the dual active-set method of Goldfarb and Idnani, the twin of
// src/qp/dual.rs (its f32 instance, `DualQp<f32>`, is the named twin the tests hold this one
// to; the cpu backend runs its f64 instance). The same steps and drop rule: from the active set
// of the rollout's last step (the warm start, its multipliers dropped while one is negative),
// the most violated constraint is added, the multipliers kept ≥ 0, a constraint whose
// multiplier would turn negative leaves; R of N_A = QR is held by columns, Q never formed. Its
// state is in arrays indexed by the active set at run time (its loops over the pairs and agents
// are written out by the host as the kernel's are). The answer stands only if it passes the
// KKT check of src/qp/dual.rs (`kkt_holds`) with the f32 τ; a solve that does not is a failed
// solve, and its rollout is re-run in f64 on the cpu.
//
// With v = u − û stacked (nN components) the problem is min ½‖v‖² s.t. g_mᵀv ≥ r_m, g_m = +c_m
// at agent i and −c_m at agent j, r_m = b_m − c_m·(û_i − û_j); a scene's one-agent constraint
// (an obstacle, a wall: j = i, `bar_two` false) has no j side, as s = 0 in src/qp/dual.rs. Its
// j terms are selected out, never multiplied, so that a pair's numbers are the paper model's
// and the paper model's module (SCENE false) keeps none of the selections. At most nN
// constraints are active (their normals stay independent), and R holds column k's rows 0 … k
// from k(k + 1)/2 on: QP_RR + 16·QP_NV + 12·MAX_BARRIERS + 8·MAX_AGENTS words an invocation
// (37 KB at N = 32 in dim 2 without a scene, 61 KB at the most barriers, `GPU_BARRIERS`).

// The instance, built in place by the kernel and read through a pointer (an array passed or
// returned by value is copied into memory at each indexed access by the SPIR-V translation).
struct Qp {
    unom: array<vec3<f32>, MAX_AGENTS>,
    c: array<vec3<f32>, MAX_BARRIERS>,
    b: array<f32, MAX_BARRIERS>,
}

// The active set of this invocation's last solve, in its order (the next solve's warm start),
// and its length; kept in the rollout's state between dispatches (STATE_WARM).
var<private> qp_warm: array<u32, QP_NV>;
var<private> qp_warm_len: u32;

// Forgets the warm start: a rollout's numbers must not depend on what ran before it.
fn qp_new_rollout() {
    qp_warm_len = 0u;
}

fn qp_load_warm(k: u32) {
    qp_warm_len = states[k];
    for (var t = 0u; t < qp_warm_len; t = t + 1u) {
        qp_warm[t] = states[k + 1u + t];
    }
}

fn qp_store_warm(k: u32) {
    states[k] = qp_warm_len;
    for (var t = 0u; t < qp_warm_len; t = t + 1u) {
        states[k + 1u + t] = qp_warm[t];
    }
}

// Per constraint, set at the start of a solve: c_p, r_p, ‖g_p‖² (2‖c_p‖² for a pair), the scale
// 1 + |b_p| + ‖c_p‖(‖û_i‖ + ‖û_j‖) of its violation test, and the answer's multiplier μ_p.
var<private> gi_c: array<vec3<f32>, MAX_BARRIERS>;
var<private> gi_r: array<f32, MAX_BARRIERS>;
var<private> gi_g2: array<f32, MAX_BARRIERS>;
var<private> gi_scale: array<f32, MAX_BARRIERS>;
var<private> gi_lam: array<f32, MAX_BARRIERS>;

const QP_RR: u32 = QP_NV * (QP_NV + 1u) / 2u;

// Per constraint, set at the start of a solve: its agents (j = i for a one-agent constraint),
// whether it is a pair's, and whether it is active.
var<private> gi_pi: array<u32, MAX_BARRIERS>;
var<private> gi_pj: array<u32, MAX_BARRIERS>;
var<private> gi_ps: array<bool, MAX_BARRIERS>;
var<private> gi_is_act: array<bool, MAX_BARRIERS>;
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
var<private> gi_as: array<bool, QP_NV>;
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

// Whether constraint p, or the active member at position k, is a pair's (always, without a
// scene: the selections below then fold away).
fn gi_two(p: u32) -> bool {
    return !SCENE || gi_ps[p];
}

fn gi_atwo(k: u32) -> bool {
    return !SCENE || gi_as[k];
}

// w_j where a constraint of agents (i, j) has a j side (`two`), else 0.
fn gi_side(w: vec3<f32>, two: bool) -> vec3<f32> {
    return select(vec3<f32>(0.0), w, two);
}

// g_aᵀg_p for the active member at position k and a constraint p = (pi, pj) not active, with
// c_p and whether it is a pair's: ±c_a·c_p where they share an agent on a side each has, else 0.
fn gi_gram(k: u32, pi: u32, pj: u32, cp: vec3<f32>, ptwo: bool) -> f32 {
    let ai = gi_ai[k];
    let aj = gi_aj[k];
    let atwo = gi_atwo(k);
    let d = dot(gi_ac[k], cp);
    let plus = ai == pi || (aj == pj && atwo && ptwo);
    let minus = (ai == pj && ptwo) || (aj == pi && atwo);
    return select(select(0.0, -d, minus), d, plus);
}

// g_aᵀw for the active member at position k and w per agent.
fn gi_along(k: u32, w: ptr<private, array<vec3<f32>, MAX_AGENTS>>) -> f32 {
    return dot(gi_ac[k], (*w)[gi_ai[k]] - gi_side((*w)[gi_aj[k]], gi_atwo(k)));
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
        gi_z[gi_aj[k]] = gi_z[gi_aj[k]] + gi_side(s, gi_atwo(k));
    }
}

// z = g_p − N_A stp with stp = (N_AᵀN_A)⁻¹N_Aᵀg_p, by two passes of Gram–Schmidt, and
// y = R·stp (R's new column if p is added); returns ‖z‖².
fn gi_directions(p: u32) -> f32 {
    let n = gi_q;
    let pi = gi_pi[p];
    let pj = gi_pj[p];
    let cp = gi_c[p];
    let two = gi_two(p);
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        gi_z[a] = vec3<f32>(0.0);
    }
    // (j first: a one-agent constraint's j is its i, which then takes c_p.)
    gi_z[pj] = gi_side(-cp, two);
    gi_z[pi] = cp;
    for (var k = 0u; k < n; k = k + 1u) {
        gi_stp[k] = gi_gram(k, pi, pj, cp, two);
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
    if (SCENE) {
        gi_as[n] = gi_ps[p];
    }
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
        if (SCENE) {
            gi_as[k] = gi_as[k + 1u];
        }
        gi_ac[k] = gi_ac[k + 1u];
        gi_ar[k] = gi_ar[k + 1u];
        gi_mu[k] = gi_mu[k + 1u];
    }
    gi_q = n - 1u;
}

// The method from the last step's active set (`qp_warm`): false when it stops without an answer
// (the cap, a constraint no step can meet, or round-off that finds a normal outside the span of
// a full set); else true with the answer's multipliers in gi_lam.
fn qp_dual() -> bool {
    let nv = QP_NV;
    gi_q = 0u;
    var ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        gi_pi[p] = ij.x;
        gi_pj[p] = bar_j(ij);
        gi_ps[p] = bar_two(ij);
        ij = pair_next(ij);
        gi_is_act[p] = false;
    }
    // The warm start: R by Cholesky of the warm set's Gram matrix, in its order; a column whose
    // part outside the span of those kept before it is at most QP_DUAL_WARM_KEPT of ‖g‖² (squared)
    // is left out (the method adds it if it is violated).
    for (var t = 0u; t < qp_warm_len; t = t + 1u) {
        let p = qp_warm[t];
        let n = gi_q;
        if (gi_g2[p] == 0.0 || n == nv) {
            continue;
        }
        let pi = gi_pi[p];
        let pj = gi_pj[p];
        let cp = gi_c[p];
        let two = gi_two(p);
        var yy = 0.0;
        for (var k = 0u; k < n; k = k + 1u) {
            let base = gi_col(k);
            var e = gi_gram(k, pi, pj, cp, two);
            for (var l = 0u; l < k; l = l + 1u) {
                e = e - gi_rr[base + l] * gi_y[l];
            }
            let y = e * gi_inv[k];
            gi_y[k] = y;
            yy = yy + y * y;
        }
        let d = gi_g2[p] - yy;
        if (d > QP_DUAL_WARM_KEPT * gi_g2[p]) {
            gi_add(p, 0.0, sqrt(d));
        }
    }
    // Its multipliers (N_WᵀN_W)⁻¹r_W, dropping the most negative while one is.
    loop {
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
        gi_v[gi_aj[k]] = gi_v[gi_aj[k]] - gi_side(s, gi_atwo(k));
    }
    let cap = 4u * (MAX_BARRIERS + nv) + 16u;
    var iterations = 0u;
    // One loop, one iteration of the method a pass (a new violated constraint looked for when the
    // last one was added), so that lanes in lockstep take its passes together.
    var p = MAX_BARRIERS;
    var mu_p = 0.0;
    loop {
        if (p == MAX_BARRIERS) {
            // The most violated constraint (by distance to its half-space) not yet active.
            var best = 0.0;
            for (var m = 0u; m < MAX_BARRIERS; m = m + 1u) {
                let s = dot(gi_c[m], gi_v[gi_pi[m]] - gi_side(gi_v[gi_pj[m]], gi_two(m))) - gi_r[m];
                let dist = s * inverseSqrt(max(gi_g2[m], 1e-30));
                let violated = !gi_is_act[m] && gi_g2[m] > 0.0 && s < -QP_DUAL_VIOLATED * gi_scale[m];
                let better = violated && (p == MAX_BARRIERS || dist < best);
                p = select(p, m, better);
                best = select(best, dist, better);
            }
            if (p == MAX_BARRIERS) {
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
        let slack = dot(gi_c[p], gi_v[gi_pi[p]] - gi_side(gi_v[gi_pj[p]], gi_two(p))) - gi_r[p];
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
            p = MAX_BARRIERS;
        } else {
            gi_drop(limit);
        }
    }
    // The answer's multipliers, per constraint.
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        gi_lam[p] = 0.0;
    }
    for (var k = 0u; k < gi_q; k = k + 1u) {
        gi_lam[gi_act[k]] = gi_mu[k];
    }
    return true;
}

// The KKT check of src/qp/dual.rs (`kkt_holds`) at u = û + v with the answer's multipliers μ
// (gi_lam), τ = QP_GENERAL_TOL: every constraint violated by at most τ(1 + |b|), an active one
// slack by at most τ(1 + |b| + ‖c‖(‖u_i‖ + ‖u_j‖)), and the stationarity residual ‖v − Σ μ g‖
// at most τ(1 + ‖v‖ + Σ μ‖g‖).
fn qp_kkt(q: ptr<function, Qp>, u: ptr<function, array<vec3<f32>, MAX_AGENTS>>) -> bool {
    let tau = QP_GENERAL_TOL;
    var ok = true;
    var sum: array<vec3<f32>, MAX_AGENTS>;
    var len: array<f32, MAX_AGENTS>;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        sum[a] = vec3<f32>(0.0);
        len[a] = length((*u)[a]);
    }
    var size = 0.0;
    var ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        let i = ij.x;
        let j = bar_j(ij);
        let two = bar_two(ij);
        ij = pair_next(ij);
        let c = (*q).c[p];
        let b = (*q).b[p];
        let s = dot(c, (*u)[i] - gi_side((*u)[j], two)) - b;
        let mu = gi_lam[p];
        let cn = length(c);
        let terms = 1.0 + abs(b) + cn * (len[i] + select(0.0, len[j], two));
        // (A NaN slack fails the first test.)
        ok = ok && s >= -tau * (1.0 + abs(b)) && mu >= 0.0 && (mu == 0.0 || s <= tau * terms);
        sum[i] = sum[i] + mu * c;
        sum[j] = sum[j] - gi_side(mu * c, two);
        // μ‖g‖: ‖g‖ = √2‖c‖ for a pair, ‖c‖ for a one-agent constraint.
        size = size + mu * select(1.0, 1.41421356, two) * cn;
    }
    var residual = 0.0;
    var v2 = 0.0;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        let v = (*u)[a] - (*q).unom[a];
        let e = v - sum[a];
        residual = residual + dot(e, e);
        v2 = v2 + dot(v, v);
    }
    return ok && sqrt(residual) <= tau * (1.0 + sqrt(v2) + size);
}

// Solves the QP `q` into `u`; false when the method stops without an answer or its answer fails
// the check (u then holds that answer, or û).
fn qp_solve(q: ptr<function, Qp>, u: ptr<function, array<vec3<f32>, MAX_AGENTS>>) -> bool {
    // Per constraint, once a solve: the method's terms; the fast path where û meets every constraint
    // (r ≤ 0), and is then the optimum with μ = 0.
    var len: array<f32, MAX_AGENTS>;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        len[a] = length((*q).unom[a]);
    }
    var met = true;
    var ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        let c = (*q).c[p];
        let j = bar_j(ij);
        let two = bar_two(ij);
        gi_c[p] = c;
        // ‖g‖² = 2‖c‖² for a pair, ‖c‖² for a one-agent constraint.
        gi_g2[p] = select(1.0, 2.0, two) * dot(c, c);
        gi_r[p] = (*q).b[p] - dot(c, (*q).unom[ij.x] - gi_side((*q).unom[j], two));
        gi_scale[p] = 1.0 + abs((*q).b[p]) + length(c) * (len[ij.x] + select(0.0, len[j], two));
        met = met && gi_r[p] <= 0.0;
        ij = pair_next(ij);
    }
    if (met) {
        qp_warm_len = 0u;
        *u = (*q).unom;
        return true;
    }
    let finished = qp_dual();
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        (*u)[a] = (*q).unom[a] + gi_v[a];
    }
    if (finished && qp_kkt(q, u)) {
        for (var k = 0u; k < gi_q; k = k + 1u) {
            qp_warm[k] = gi_act[k];
        }
        qp_warm_len = gi_q;
        return true;
    }
    qp_warm_len = 0u;
    return false;
}

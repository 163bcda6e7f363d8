// The pair-constrained QP for N > 3 in f32, solved in two ways (docs/design.md §2.2):
//   1. the dual active-set method of Goldfarb and Idnani, the f32 twin of src/qp/dual.rs (the
//      cpu backend's, f64): from the active set of the rollout's last step, violated constraints
//      are added one at a time and the multipliers kept ≥ 0, with R of N_A = QR packed column by
//      column; it ends in a handful of iterations where coordinate sweeps crawl;
//   2. where 1 stops without an answer that passes the check (its iteration cap
//      QP_DUAL_ITERATIONS, a constraint it cannot meet, or round-off), dual coordinate ascent
//      (Hildreth's method, over-relaxed: ω = QP_OMEGA, and QP_OMEGA_LATE from sweep
//      QP_OMEGA_SWITCH on), warm-started from the rollout's last two steps (their multipliers
//      extrapolated).
// Either answer is accepted only by the KKT check below. The module is built for one N:
// MAX_AGENTS = N, MAX_PAIRS = N(N−1)/2; the gpu-vs-cpu rollout tests hold the two backends
// within the f32 tolerance.
//
// The dual of  min ½‖u − û‖²  s.t.  s_p(u) = c_p·(u_i − u_j) − b_p ≥ 0  is a concave quadratic in
// λ ≥ 0 with u = û + Σ_p λ_p C_pᵀ (C_p: +c_p on agent i, −c_p on agent j). One coordinate step
// is exact: λ_p ← max(0, λ_p − s_p / G_pp), G_pp = 2‖c_p‖², and u moves with it, O(dim) work;
// a sweep is one step on every pair. The answer is accepted when, with u rebuilt from λ,
//   every s_p ≥ −τ·scale_p   and   min(λ_p·G_pp, |s_p|) ≤ τ·scale_p
// (primal feasibility and complementarity; λ ≥ 0 and stationarity hold by construction), with
// τ = QP_SWARM_TOL and scale_p = 1 + |b_p| + ‖c_p‖(‖û_i‖ + ‖û_j‖) as in the closed form. A solve
// that has not passed after QP_SWEEPS sweeps returns its last iterate with ok = false: a
// counted solver failure, and the swarm engine re-runs that rollout in f64 on the cpu.

// The sweep cap: QP_MAX_SWEEPS, or fewer where the engine must fit a step into a driver's
// limit on the loop iterations of a dispatch (src/backend/gpu/swarm.rs).
override QP_SWEEPS: u32 = QP_MAX_SWEEPS;
// The dual method's iterations (0: not run), and the rounds of drops of its warm start, before
// it hands the solve to the sweeps: a driver that limits a dispatch's loops gets a plan with
// few (src/backend/gpu/swarm.rs), unlimited by default. Each of its loops over the active set
// runs at most n·N iterations, and each phase of it (warm start, drops, iterations) is one loop
// whose iterations every lane of a group in lockstep takes together, so the loops a group runs
// are bounded by these caps alone, however its lanes' active sets differ.
override QP_DUAL_ITERATIONS: u32 = 4294967295u;
override QP_DUAL_DROP_ROUNDS: u32 = 4294967295u;

// The multipliers of the last step of this invocation's rollout and of the step before,
// zeroed by qp_new_rollout (set explicitly: a driver may reuse an invocation's private memory
// without clearing it).
var<private> qp_lambda: array<f32, MAX_PAIRS>;
var<private> qp_lambda_prev: array<f32, MAX_PAIRS>;

// Forgets the warm start: a rollout's numbers must not depend on what ran before it.
fn qp_new_rollout() {
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        qp_lambda[p] = 0.0;
        qp_lambda_prev[p] = 0.0;
    }
}

// The instance, built in place by the kernel and read through a pointer (an array passed or
// returned by value is copied into memory at each indexed access by the SPIR-V translation).
struct Qp {
    unom: array<vec3<f32>, MAX_AGENTS>,
    c: array<vec3<f32>, MAX_PAIRS>,
    b: array<f32, MAX_PAIRS>,
}

// u = û + Σ λ_p C_pᵀ from scratch, free of the drift of the incremental updates.
fn qp_primal(
    lam: ptr<private, array<f32, MAX_PAIRS>>,
    q: ptr<function, Qp>,
    u: ptr<function, array<vec3<f32>, MAX_AGENTS>>,
) {
    *u = (*q).unom;
    var ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        let l = (*lam)[p];
        if (l != 0.0) {
            let step = l * (*q).c[p];
            (*u)[ij.x] = (*u)[ij.x] + step;
            (*u)[ij.y] = (*u)[ij.y] - step;
        }
        ij = pair_next(ij);
    }
}

// The KKT check of the header comment at u (built from `lam` by qp_primal), with each pair's
// τ·scale_p in `tol`.
fn qp_kkt(
    lam: ptr<private, array<f32, MAX_PAIRS>>,
    q: ptr<function, Qp>,
    u: ptr<function, array<vec3<f32>, MAX_AGENTS>>,
    tol: ptr<function, array<f32, MAX_PAIRS>>,
) -> bool {
    var ok = true;
    var ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        let i = ij.x;
        let j = ij.y;
        let c = (*q).c[p];
        let s = dot(c, (*u)[i] - (*u)[j]) - (*q).b[p];
        ok = ok && s >= -(*tol)[p] && min((*lam)[p] * 2.0 * dot(c, c), abs(s)) <= (*tol)[p];
        ij = pair_next(ij);
    }
    return ok;
}

// The dual active-set method (1 of the header comment). Sizes: at most n·N ≤ 3N constraints
// are active (their normals stay independent), and R holds column k's rows 0 … k from
// k(k + 1)/2 on. Its arrays are indexed at run time (the active set), so they stay in memory:
// QP_RR + 15·QP_NV + 11·MAX_PAIRS + 8·MAX_AGENTS words an invocation (vec3 arrays at a stride of
// 4; 4.1 KB at N = 8, 47.2 KB at N = 32).
const QP_NV: u32 = 3u * MAX_AGENTS;
const QP_RR: u32 = QP_NV * (QP_NV + 1u) / 2u;

// Per pair, set once a solve: c_p (a copy, so that only the method's own arrays are indexed at
// run time: lavapipe moves every such array to scratch memory), its agents, r_p = b_p − c_p·(û_i − û_j),
// ‖g_p‖² = 2‖c_p‖², whether it is active; and the answer's multipliers.
var<private> gi_c: array<vec3<f32>, MAX_PAIRS>;
var<private> gi_pi: array<u32, MAX_PAIRS>;
var<private> gi_pj: array<u32, MAX_PAIRS>;
var<private> gi_r: array<f32, MAX_PAIRS>;
var<private> gi_g2: array<f32, MAX_PAIRS>;
var<private> gi_is_act: array<bool, MAX_PAIRS>;
var<private> gi_lam: array<f32, MAX_PAIRS>;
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
// it stops without an answer (a cap, or a constraint no step can meet); else the active set and
// its multipliers hold the answer.
fn qp_dual(tol: ptr<function, array<f32, MAX_PAIRS>>) -> bool {
    let nv = DIM * AGENTS;
    gi_q = 0u;
    var candidates = 0u;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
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
            var ij = PAIR_FIRST;
            for (var m = 0u; m < MAX_PAIRS; m = m + 1u) {
                let s = dot(gi_c[m], gi_v[ij.x] - gi_v[ij.y]) - gi_r[m];
                ij = pair_next(ij);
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
            gi_add(p, mu_p, sqrt(zg));
            p = MAX_PAIRS;
        } else {
            gi_drop(limit);
        }
    }
    return true;
}

// Solves the QP `q` into `u`; false when the check has not passed within QP_SWEEPS sweeps (u
// then holds the last iterate).
fn qp_solve(q: ptr<function, Qp>, u: ptr<function, array<vec3<f32>, MAX_AGENTS>>) -> bool {
    // Fast path: û meets every constraint, so it is the optimum, with λ = 0.
    var met = true;
    var ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        met = met && dot((*q).c[p], (*q).unom[ij.x] - (*q).unom[ij.y]) >= (*q).b[p];
        ij = pair_next(ij);
    }
    if (met) {
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            qp_lambda[p] = 0.0;
            qp_lambda_prev[p] = 0.0;
        }
        *u = (*q).unom;
        return true;
    }
    // Per pair, once a solve: 1/G_pp (0 where c = 0: such a pair has no step, and the check
    // decides it), the bound on a step's |Δλ| of the sweep's movement test, and the check's
    // τ·scale_p (a group of lanes in lockstep runs the check whenever one of them is ready, so
    // several times a solve).
    var g_inv: array<f32, MAX_PAIRS>;
    var still: array<f32, MAX_PAIRS>;
    var tol: array<f32, MAX_PAIRS>;
    var len: array<f32, MAX_AGENTS>;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        len[a] = length((*q).unom[a]);
    }
    ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        let c = (*q).c[p];
        let g = 2.0 * dot(c, c);
        g_inv[p] = select(0.0, 1.0 / g, g > 0.0);
        still[p] = QP_SWARM_TOL * (1.0 + abs((*q).b[p])) * g_inv[p];
        tol[p] = QP_SWARM_TOL * (1.0 + abs((*q).b[p]) + length(c) * (len[ij.x] + len[ij.y]));
        // The dual method's per-pair terms (a condition the pipeline's constants decide).
        if (QP_DUAL_ITERATIONS > 0u) {
            gi_c[p] = c;
            gi_pi[p] = ij.x;
            gi_pj[p] = ij.y;
            gi_g2[p] = g;
            gi_r[p] = (*q).b[p] - dot(c, (*q).unom[ij.x] - (*q).unom[ij.y]);
        }
        ij = pair_next(ij);
    }
    // The dual method first (where the plan gives it iterations); its answer stands if it passes
    // the check.
    if (QP_DUAL_ITERATIONS > 0u && qp_dual(&tol)) {
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            gi_lam[p] = 0.0;
        }
        for (var k = 0u; k < gi_q; k = k + 1u) {
            gi_lam[gi_act[k]] = gi_mu[k];
        }
        qp_primal(&gi_lam, q, u);
        if (qp_kkt(&gi_lam, q, u, &tol)) {
            for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
                qp_lambda_prev[p] = qp_lambda[p];
                qp_lambda[p] = gi_lam[p];
            }
            return true;
        }
    }
    // From the last two steps' multipliers extrapolated, λ + β(λ − λ_prev), clipped at 0 (zero at
    // a rollout's first QP): multipliers move smoothly along a rollout, and any λ ≥ 0 is a valid
    // start (the check, not the start, decides).
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        let l = qp_lambda[p];
        qp_lambda[p] = max(0.0, l + QP_EXTRAPOLATE * (l - qp_lambda_prev[p]));
        qp_lambda_prev[p] = l;
    }
    qp_primal(&qp_lambda, q, u);
    for (var sweep = 0u; sweep < QP_SWEEPS; sweep = sweep + 1u) {
        // Whether some step moved its slack by more than τ(1 + |b_p|) (|Δλ| G_pp), a bound no
        // larger than the check's: only a sweep that moved nothing is worth checking. (The
        // check's own test as the sweep meets each pair would end solves sooner, 23% fewer
        // sweeps a step at N = 8, but at an f32 answer too far from the f64 one: h̃ off by up
        // to 5.7e-4 at N = 16. Moving nothing leaves the answer nearer the optimum.)
        var moved = false;
        let omega = select(QP_OMEGA, QP_OMEGA_LATE, sweep >= QP_OMEGA_SWITCH);
        ij = PAIR_FIRST;
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            let i = ij.x;
            let j = ij.y;
            ij = pair_next(ij);
            let c = (*q).c[p];
            let s = dot(c, (*u)[i] - (*u)[j]) - (*q).b[p];
            let l = qp_lambda[p];
            // (s is finite wherever u is: a pair with c = 0 gets d = 0.)
            let d = max(-l, -omega * s * g_inv[p]);
            // Without a branch on d = 0: lanes in lockstep would run both sides (and did, 18%
            // slower at N = 8 on lavapipe).
            qp_lambda[p] = l + d;
            (*u)[i] = (*u)[i] + d * c;
            (*u)[j] = (*u)[j] - d * c;
            moved = moved || abs(d) > still[p];
        }
        if (!moved) {
            qp_primal(&qp_lambda, q, u);
            if (qp_kkt(&qp_lambda, q, u, &tol)) {
                return true;
            }
        }
    }
    qp_primal(&qp_lambda, q, u);
    return qp_kkt(&qp_lambda, q, u, &tol);
}

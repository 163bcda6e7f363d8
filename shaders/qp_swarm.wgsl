// The pair-constrained QP for N > 3 in f32: dual coordinate ascent (Hildreth's method,
// over-relaxed), warm-started from the rollout's previous step and ended by a KKT check.
// CPU twin: src/qp/dual.rs, which solves the same QP exactly in f64 by a dual active-set
// method; the gpu-vs-cpu rollout tests hold the two within the f32 tolerance (docs/design.md
// §2.2). The module is built for one N: MAX_AGENTS = N, MAX_PAIRS = N(N−1)/2.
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

// The multipliers of the previous step of this invocation's rollout, zeroed by qp_new_rollout
// (set explicitly: a driver may reuse an invocation's private memory without clearing it).
var<private> qp_lambda: array<f32, MAX_PAIRS>;

// Forgets the warm start: a rollout's numbers must not depend on what ran before it.
fn qp_new_rollout() {
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        qp_lambda[p] = 0.0;
    }
}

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

// u = û + Σ λ_p C_pᵀ from scratch, free of the drift of the incremental updates.
fn qp_primal(q: ptr<function, Qp>) -> array<vec3<f32>, MAX_AGENTS> {
    var u = (*q).unom;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        if (p >= (*q).m) { break; }
        let l = qp_lambda[p];
        if (l != 0.0) {
            let step = l * (*q).c[p];
            u[pair_i(p)] = u[pair_i(p)] + step;
            u[pair_j(p)] = u[pair_j(p)] - step;
        }
    }
    return u;
}

// The KKT check of the header comment at u (built from qp_lambda by qp_primal).
fn qp_kkt(q: ptr<function, Qp>, u: ptr<function, array<vec3<f32>, MAX_AGENTS>>) -> bool {
    var ok = true;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        if (p >= (*q).m) { break; }
        let i = pair_i(p);
        let j = pair_j(p);
        let c = (*q).c[p];
        let s = dot(c, (*u)[i] - (*u)[j]) - (*q).b[p];
        let tol = QP_SWARM_TOL * (1.0 + abs((*q).b[p]) + length(c) * (length((*q).unom[i]) + length((*q).unom[j])));
        ok = ok && s >= -tol && min(qp_lambda[p] * 2.0 * dot(c, c), abs(s)) <= tol;
    }
    return ok;
}

fn qp_solve(q_in: Qp) -> QpResult {
    var q = q_in;
    // Fast path: û meets every constraint, so it is the optimum, with λ = 0.
    var met = true;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        if (p >= q.m) { break; }
        met = met && dot(q.c[p], q.unom[pair_i(p)] - q.unom[pair_j(p)]) >= q.b[p];
    }
    if (met) {
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            qp_lambda[p] = 0.0;
        }
        return QpResult(q.unom, true);
    }
    // From the previous step's multipliers (zero at a rollout's first QP).
    var u = qp_primal(&q);
    for (var sweep = 0u; sweep < QP_SWEEPS; sweep = sweep + 1u) {
        // Whether some step moved its slack by more than τ(1 + |b_p|), a bound no larger than
        // the check's: only a sweep that moved nothing is worth checking.
        var moved = false;
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            if (p >= q.m) { break; }
            let i = pair_i(p);
            let j = pair_j(p);
            let c = q.c[p];
            let g = 2.0 * dot(c, c);
            let s = dot(c, u[i] - u[j]) - q.b[p];
            let l = qp_lambda[p];
            // A pair with c = 0 (coincident agents) has no step: the check decides it.
            let d = select(0.0, max(-l, -QP_OMEGA * s / g), g > 0.0);
            if (d != 0.0) {
                qp_lambda[p] = l + d;
                u[i] = u[i] + d * c;
                u[j] = u[j] - d * c;
            }
            moved = moved || abs(d) * g > QP_SWARM_TOL * (1.0 + abs(q.b[p]));
        }
        if (!moved) {
            u = qp_primal(&q);
            if (qp_kkt(&q, &u)) {
                return QpResult(u, true);
            }
        }
    }
    u = qp_primal(&q);
    return QpResult(u, qp_kkt(&q, &u));
}

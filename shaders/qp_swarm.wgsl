// The pair-constrained QP for N > 3 in f32, solved in two ways (docs/design.md §2.2):
//   1. the dual active-set method of Goldfarb and Idnani, the f32 twin of src/qp/dual.rs (the
//      cpu backend's, f64): from the active set of the rollout's last step, violated constraints
//      are added one at a time and the multipliers kept ≥ 0, with R of N_A = QR; it ends in a
//      handful of iterations where coordinate sweeps crawl. It is written out for this N and n
//      by the host (`qp_dual`, below) where nN ≤ 32, and beyond is its array form
//      (shaders/qp_dual_arrays.wgsl);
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
// limit on the loop iterations of a dispatch (src/backend/gpu/swarm.rs); 0 where no sweeps
// stand behind the dual method, so that a solve it leaves fails (lavapipe runs a block that no
// lane takes all the same, so there the sweeps' code would cost every solve).
override QP_SWEEPS: u32 = QP_MAX_SWEEPS;
// The dual method's iterations (0: not run), and the drops of its warm start, before it hands
// the solve to the sweeps or fails it (src/backend/gpu/swarm.rs plans them; unlimited by
// default, its own caps 4(M + nN) + 16 and nN then). Each is one pass of the method's one
// loop, so the passes a group of lanes in lockstep runs are bounded by these caps, however its
// lanes' active sets differ.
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

// The dual active-set method (1 of the header comment), `qp_dual(tol)`, follows this file: written
// out for this N and n by the host (src/backend/gpu/dual.rs), its state named values, not arrays,
// so that no index of it is known only at run time (nN ≤ 32), or its array form (beyond). It
// reads, per pair, set once a solve: c_p, r_p = b_p − c_p·(û_i − û_j) and ‖g_p‖² = 2‖c_p‖²; it
// leaves the answer's multipliers in gi_lam.
var<private> gi_c: array<vec3<f32>, MAX_PAIRS>;
var<private> gi_r: array<f32, MAX_PAIRS>;
var<private> gi_g2: array<f32, MAX_PAIRS>;
var<private> gi_lam: array<f32, MAX_PAIRS>;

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
    // Per pair, once a solve: the check's τ·scale_p (a group of lanes in lockstep runs the check
    // whenever one of them is ready, so several times a solve), and the dual method's terms.
    var tol: array<f32, MAX_PAIRS>;
    var len: array<f32, MAX_AGENTS>;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        len[a] = length((*q).unom[a]);
    }
    ij = PAIR_FIRST;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        let c = (*q).c[p];
        tol[p] = QP_SWARM_TOL * (1.0 + abs((*q).b[p]) + length(c) * (len[ij.x] + len[ij.y]));
        // (A condition the pipeline's constants decide.)
        if (QP_DUAL_ITERATIONS > 0u) {
            gi_c[p] = c;
            gi_g2[p] = 2.0 * dot(c, c);
            gi_r[p] = (*q).b[p] - dot(c, (*q).unom[ij.x] - (*q).unom[ij.y]);
        }
        ij = pair_next(ij);
    }
    // The dual method first (where the plan gives it iterations); its answer stands if it passes
    // the check.
    if (QP_DUAL_ITERATIONS > 0u && qp_dual(&tol)) {
        qp_primal(&gi_lam, q, u);
        if (qp_kkt(&gi_lam, q, u, &tol)) {
            for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
                qp_lambda_prev[p] = qp_lambda[p];
                qp_lambda[p] = gi_lam[p];
            }
            return true;
        }
    }
    // No sweeps behind the dual method (the plan's choice): the solve has failed.
    if (QP_SWEEPS == 0u) {
        return false;
    }
    // From the last two steps' multipliers extrapolated, λ + β(λ − λ_prev), clipped at 0 (zero at
    // a rollout's first QP): multipliers move smoothly along a rollout, and any λ ≥ 0 is a valid
    // start (the check, not the start, decides).
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        let l = qp_lambda[p];
        qp_lambda[p] = max(0.0, l + QP_EXTRAPOLATE * (l - qp_lambda_prev[p]));
        qp_lambda_prev[p] = l;
    }
    // The sweeps' terms, only where they run: 1/G_pp (0 where c = 0: such a pair has no step,
    // and the check decides it) and the bound on a step's |Δλ| of the movement test.
    var g_inv: array<f32, MAX_PAIRS>;
    var still: array<f32, MAX_PAIRS>;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        let c = (*q).c[p];
        let g = 2.0 * dot(c, c);
        g_inv[p] = select(0.0, 1.0 / g, g > 0.0);
        still[p] = QP_SWARM_TOL * (1.0 + abs((*q).b[p])) * g_inv[p];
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

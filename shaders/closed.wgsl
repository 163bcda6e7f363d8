// The rollout kernel for N ≤ 3, pairs only: one invocation per rollout, the QP in closed form
// (qp_closed.wgsl), a dispatch's steps in registers (docs/design.md §1–3, §9). CPU twins:
// src/dynamics/mod.rs (`simulate`) and lanes.rs, which run the same loop in f64. Needs
// step.wgsl (bindings, records, the pieces of a step, the protocol of a dispatch). The module
// has MAX_AGENTS = 3 and MAX_BARRIERS = 3 whatever N; AGENTS (2 or 3) bounds its loops.

@compute @workgroup_size(WORKGROUP_SIZE)
fn rollout(@builtin(global_invocation_id) gid: vec3<u32>) {
    // A 2-D grid when one dimension of workgroups is not enough; row_stride = invocations a row.
    let i = gid.x + gid.y * params.row_stride;
    if (i >= params.count) {
        return;
    }
    // The parameters in registers: a uniform read inside the loops is a per-lane gather on some
    // drivers.
    let P = params;
    let n = AGENTS;
    let m = n * (n - 1u) / 2u;
    var out: Summary;
    var x: array<vec3<f32>, MAX_AGENTS>;
    var prev_ht: array<f32, MAX_BARRIERS>;
    if (!rollout_begin(&out, &x, &prev_ht, i)) {
        return;
    }
    var goals: array<vec3<f32>, MAX_AGENTS>;
    rollout_goals(&goals, i);
    let stream = rollout_stream(i);
    var qp: Qp;
    qp.n = n;
    qp.m = m;
    var a_vec: array<vec3<f32>, MAX_BARRIERS>;
    var h: array<f32, MAX_BARRIERS>;
    var exit = Exit(false, false, false, false);
    var k = P.step_begin;
    loop {
        if (k == P.step_end) {
            exit.finished = true;
            break;
        }
        // Pair terms at x_k, then the constraints of step k.
        for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
            if (p >= m) { break; }
            let t = pair_terms(x[pair_i(p)], x[pair_j(p)], P.d_safe2);
            out.min_r2 = min(out.min_r2, t.r2);
            out.max_r2 = max(out.max_r2, t.r2);
            h[p] = t.h;
            let con = build_constraint(t, P);
            a_vec[p] = con.a;
            qp.c[p] = con.c;
            qp.b[p] = con.b;
        }
        if (k == P.steps) {
            exit.last = true;
            exit.finished = true;
            break;
        }
        for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
            if (a >= n) { break; }
            qp.unom[a] = nominal_control(x[a], goals[a], P.kp, P.v_max);
        }
        let sol = qp_solve(qp);
        var u = sol.u;
        if (!sol.ok) {
            out.solver_failures = out.solver_failures + 1u;
            exit.failed = true;
            exit.finished = loops_whole(n);
            break;
        }
        for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
            if (p >= m) { break; }
            let ht = h[p] + P.psi * dot(a_vec[p], u[pair_i(p)] - u[pair_j(p)]);
            htilde_extremes(&out, &prev_ht, k, p, ht);
        }
        var noise = stream_noise_step(stream, k, n, DIM, P.w_bar);
        if (!state_update(&x, &u, &noise, n, P.dt)) {
            exit.nonfinite = true;
            exit.finished = loops_whole(n);
            break;
        }
        k = k + 1u;
    }
    rollout_end(&out, &x, &prev_ht, i, exit);
}

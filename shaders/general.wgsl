// The rollout kernel for any N: one invocation per rollout, the QP by the dual active-set method
// (qp_general.wgsl), warm-started from the rollout's last step (docs/design.md §2, §9). CPU twin:
// src/dynamics/mod.rs (`simulate`), in f64 with the same method. Needs step.wgsl,
// noise_general.wgsl and qp_general.wgsl; the module is built for one N, n and scene shape
// (MAX_AGENTS = N, MAX_BARRIERS = M pairs and a scene's one-agent barriers, QP_NV = nN, the walk
// `pair_next` over the barriers and the STATE_* offsets of the generated header), and its loops
// `for (var v = 0u; v < B; v = v + 1u)` with B = MAX_BARRIERS, MAX_AGENTS or a literal are
// written out by the module builder (src/backend/gpu/layout.rs, `unroll_loops`), so that every
// index of the per-agent and per-barrier arrays is a constant. Such a loop must not `break` or
// `continue` (the builder refuses it).

@compute @workgroup_size(WORKGROUP_SIZE)
fn rollout(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row_stride;
    if (i >= params.count) {
        return;
    }
    let P = params;
    let n = AGENTS;
    var out: Summary;
    var x: array<vec3<f32>, MAX_AGENTS>;
    var prev_ht: array<f32, MAX_BARRIERS>;
    if (!rollout_begin(&out, &x, &prev_ht, i)) {
        return;
    }
    let s0 = i * STATE_WORDS;
    if (P.step_begin == 0u) {
        qp_new_rollout();
    } else {
        qp_load_warm(s0 + STATE_WARM);
    }
    var goals: array<vec3<f32>, MAX_AGENTS>;
    rollout_goals(&goals, i);
    let stream = rollout_stream(i);
    var qp: Qp;
    var u: array<vec3<f32>, MAX_AGENTS>;
    var noise: array<vec3<f32>, MAX_AGENTS>;
    var a_vec: array<vec3<f32>, MAX_BARRIERS>;
    var h: array<f32, MAX_BARRIERS>;
    var exit = Exit(false, false, false, false);
    var k = P.step_begin;
    loop {
        if (k == P.step_end) {
            exit.finished = true;
            break;
        }
        // Every barrier's terms (src/dynamics/scene.rs, `Geometry::terms`): the pairs, then a
        // scene's obstacles and walls, their numbers in the scene's table. The walk is constant
        // in each written-out copy, so each keeps one branch.
        var ij = PAIR_FIRST;
        for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
            var con: Constraint;
            if (bar_two(ij)) {
                var reach2 = P.d_safe2;
                if (SCENE) {
                    reach2 = scene_row(p).w;
                }
                let t = pair_terms(x[ij.x], x[ij.y], reach2);
                out.min_r2 = min(out.min_r2, t.r2);
                out.max_r2 = max(out.max_r2, t.r2);
                h[p] = t.h;
                con = build_constraint(t, P);
            } else if (bar_obstacle(ij)) {
                let row = scene_row(p);
                let t = pair_terms(x[ij.x], row.xyz, row.w);
                h[p] = t.h;
                con = ball_constraint(t, P, 2.0);
                out.min_clearance = min(out.min_clearance, t.h);
            } else {
                // A wall: h = n·x_i + w, A = 0, the constraint n·u_i ≥ −α_w(h) + ρ w̄.
                let row = scene_row(p);
                let hw = dot(row.xyz, x[ij.x]) + row.w;
                h[p] = hw;
                con = Constraint(vec3<f32>(0.0), row.xyz, -class_k(P.wall_alpha, hw) + P.rho * P.w_bar);
                out.min_clearance = min(out.min_clearance, hw);
            }
            if (SCENE) {
                out.min_h = min(out.min_h, h[p]);
            }
            ij = pair_next(ij);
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
            qp.unom[a] = nominal_control(x[a], goals[a], P.kp, P.v_max);
        }
        if (!qp_solve(&qp, &u)) {
            // The backend re-runs this rollout in f64 (src/backend/gpu/mod.rs): nothing more
            // of it is needed here, and its lanes stop holding up their invocation group.
            out.solver_failures = out.solver_failures + 1u;
            exit.failed = true;
            exit.finished = loops_whole(n);
            break;
        }
        ij = PAIR_FIRST;
        for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
            // (A one-agent barrier's partner does not move.)
            let ht = h[p] + P.psi * dot(a_vec[p], u[ij.x] - select(vec3<f32>(0.0), u[bar_j(ij)], bar_two(ij)));
            ij = pair_next(ij);
            htilde_extremes(&out, &prev_ht, k, p, ht);
        }
        noise = stream_noise_step(stream, k, n, DIM, P.w_bar);
        if (!state_update(&x, &u, &noise, n, P.dt)) {
            exit.nonfinite = true;
            exit.finished = loops_whole(n);
            break;
        }
        k = k + 1u;
    }
    if (rollout_end(&out, &x, &prev_ht, i, exit)) {
        qp_store_warm(s0 + STATE_WARM);
    }
}

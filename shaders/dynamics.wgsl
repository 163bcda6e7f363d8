// The rollout kernel: one invocation per rollout, the whole horizon in registers (docs/design.md §1–3).
// CPU twins: src/dynamics/mod.rs (`simulate`) and lanes.rs, which run the same loop in f64.
// Needs step.wgsl (the records and the pieces of a step).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> summaries: array<Summary>;
// With params.indexed, invocation i runs rollout base + indices[i] (the re-run of the rollouts
// that the fast kernel flagged); otherwise rollout base + i.
@group(0) @binding(2) var<storage, read> indices: array<u32>;

fn run_rollout(index_lo: u32, index_hi: u32) -> Summary {
    // The parameters in registers: a uniform read inside the loops is a per-lane gather on some
    // drivers (lavapipe, with robust buffer access), six of them a step.
    let P = params;
    let n = AGENTS;
    let m = n * (n - 1u) / 2u;
    let dim = DIM;
    let stream = Stream(vec2<u32>(P.seed_lo, P.seed_hi), vec2<u32>(index_lo, index_hi));
    let init = sample_initial(stream, n, dim, INIT, P.box_lo, P.box_hi, P.radius, P.min_separation);

    var out: Summary;
    fresh_summary(&out);
    if (!init.ok) {
        out.flags = FLAG_INIT_FAILED | FLAG_VIOLATED | select(0u, FLAG_TRUNCATED, init.truncated);
        return out;
    }

    var x = init.positions;
    let goals = init.goals;
    qp_new_rollout();
    var qp: Qp;
    qp.n = n;
    qp.m = m;
    var a_vec: array<vec3<f32>, MAX_PAIRS>;
    var h: array<f32, MAX_PAIRS>;
    var prev_ht: array<f32, MAX_PAIRS>;
    var nonfinite = false;
    var needs_qp = false;
    var speculation_failed = false;
    // Set at each of the loop's exits: a loop that ends otherwise was cut short by the driver
    // (lavapipe stops every loop once an invocation group has run 65535 iterations in all, and
    // the counter is never reset, so a cut anywhere also cuts this loop): FLAG_TRUNCATED.
    var finished = false;

    for (var k = 0u; k <= P.steps; k = k + 1u) {
        // Pair terms at x_k, then the constraints of step k.
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            if (p >= m) { break; }
            let t = pair_terms(x[pair_i(p)], x[pair_j(p)], P.d_safe2);
            out.min_r2 = min(out.min_r2, t.r2);
            out.max_r2 = max(out.max_r2, t.r2);
            h[p] = t.h;
            let con = build_constraint(t, P);
            if (!SPECULATE) {
                a_vec[p] = con.a;
                qp.c[p] = con.c;
            }
            qp.b[p] = con.b;
            needs_qp = needs_qp || qp.b[p] > 0.0 || !(t.r2 > 0.0);
        }
        if (k == P.steps) {
            finished = true;
            break;
        }
        if (SPECULATE && needs_qp) {
            speculation_failed = true;
            finished = true;
            break;
        }
        for (var i = 0u; i < MAX_AGENTS; i = i + 1u) {
            if (i >= n) { break; }
            qp.unom[i] = nominal_control(x[i], goals[i], P.kp, P.v_max);
        }
        var u: array<vec3<f32>, MAX_AGENTS>;
        if (!SPECULATE) {
            let sol = qp_solve(qp);
            u = sol.u;
            if (!sol.ok) {
                out.solver_failures = out.solver_failures + 1u;
            }
        }
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            if (p >= m) { break; }
            var ht = h[p];
            if (!SPECULATE) {
                ht = h[p] + P.psi * dot(a_vec[p], u[pair_i(p)] - u[pair_j(p)]);
            }
            htilde_extremes(&out, &prev_ht, k, p, ht);
        }
        var noise = stream_noise_step(stream, k, n, dim, P.w_bar);
        if (!state_update(&x, &u, &noise, n, P.dt)) {
            nonfinite = true;
            finished = true;
            break;
        }
    }

    var violated = nonfinite;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            if (p >= m) { break; }
        violated = violated || out.hmin[p] < 0.0;
    }
    out.flags = select(0u, FLAG_VIOLATED, violated)
        | select(0u, FLAG_COLLIDED, out.min_r2 < P.d_safe2)
        | select(0u, FLAG_NONFINITE, nonfinite)
        | select(0u, FLAG_NEEDS_QP, speculation_failed)
        | select(0u, FLAG_TRUNCATED, !finished);
    return out;
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn rollout(@builtin(global_invocation_id) gid: vec3<u32>) {
    // A 2-D grid when one dimension of workgroups is not enough; row_stride = invocations a row.
    let i = gid.x + gid.y * params.row_stride;
    if (i >= params.count) {
        return;
    }
    var offset = i;
    if (params.indexed != 0u) {
        offset = indices[i];
    }
    let lo = params.base_lo + offset;
    let hi = params.base_hi + select(0u, 1u, lo < offset);
    summaries[i] = run_rollout(lo, hi);
}

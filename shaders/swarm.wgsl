// The swarm rollout kernel (N > 3): one invocation per rollout, the horizon cut into dispatches
// of steps params.step_begin .. step_end with the rollout's state kept in `states` between them
// (docs/design.md §2.2). A driver that limits the loop iterations of a dispatch (lavapipe: 65 535
// in all) then runs any horizon; where no limit is found the engine sends the whole horizon in
// one dispatch. CPU twin: src/dynamics/mod.rs (`simulate`), in f64 with the exact dual QP.
// Needs step.wgsl, noise_swarm.wgsl and qp_swarm.wgsl; the module is built for one N
// (MAX_AGENTS = N, MAX_PAIRS = M) and the STATE_* offsets of the generated header, and its loops
// `for (var v = 0u; v < B; v = v + 1u)` with B = MAX_PAIRS, MAX_AGENTS or a literal are written
// out by the module builder (src/backend/gpu/layout.rs, `unroll_loops`): every array index is
// then a constant. Such a loop must not `break` or `continue` (the builder refuses it).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> summaries: array<Summary>;
// The starts and goals the host drew (src/rng.rs, `sample_initial_into`, the cpu backend's own
// draw), INIT_WORDS a rollout: status (RUNNING or INIT_FAILED), x₀ (3N), goals (3N).
@group(0) @binding(2) var<storage, read> inits: array<u32>;
// Between dispatches, STATE_WORDS a rollout: status, x_k (3N), the previous h̃ (M) and the
// QP's warm start λ (M).
@group(0) @binding(3) var<storage, read_write> states: array<u32>;

const RUNNING: u32 = 0u;
const INIT_FAILED: u32 = 1u;
const ENDED: u32 = 2u;

fn init_vec(k: u32) -> vec3<f32> {
    return vec3<f32>(bitcast<f32>(inits[k]), bitcast<f32>(inits[k + 1u]), bitcast<f32>(inits[k + 2u]));
}

fn state_vec(k: u32) -> vec3<f32> {
    return vec3<f32>(bitcast<f32>(states[k]), bitcast<f32>(states[k + 1u]), bitcast<f32>(states[k + 2u]));
}

fn store_vec(k: u32, v: vec3<f32>) {
    states[k] = bitcast<u32>(v.x);
    states[k + 1u] = bitcast<u32>(v.y);
    states[k + 2u] = bitcast<u32>(v.z);
}

// The flags of an ended rollout, added to those set on the way (FLAG_TRUNCATED).
fn finish(out: ptr<function, Summary>, nonfinite: bool, d_safe2: f32) {
    var violated = nonfinite;
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        violated = violated || (*out).hmin[p] < 0.0;
    }
    (*out).flags = (*out).flags
        | select(0u, FLAG_VIOLATED, violated)
        | select(0u, FLAG_COLLIDED, (*out).min_r2 < d_safe2)
        | select(0u, FLAG_NONFINITE, nonfinite);
}

// The summary between the buffer and the invocation field by field: a copy of the whole record
// is expanded by the driver into one copy per element, and those of the 2M + 6 words made the
// module's build on lavapipe grow steeply with N (27 s at N = 14, 97 s at N = 20, against 13 s
// and 33 s field by field).
fn summary_load(out: ptr<function, Summary>, i: u32) {
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        (*out).hmin[p] = summaries[i].hmin[p];
        (*out).hmax[p] = summaries[i].hmax[p];
    }
    (*out).min_r2 = summaries[i].min_r2;
    (*out).h0_min = summaries[i].h0_min;
    (*out).max_r2 = summaries[i].max_r2;
    (*out).max_step_change = summaries[i].max_step_change;
    (*out).solver_failures = summaries[i].solver_failures;
    (*out).flags = summaries[i].flags;
}

fn summary_store(out: ptr<function, Summary>, i: u32) {
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        summaries[i].hmin[p] = (*out).hmin[p];
        summaries[i].hmax[p] = (*out).hmax[p];
    }
    summaries[i].min_r2 = (*out).min_r2;
    summaries[i].h0_min = (*out).h0_min;
    summaries[i].max_r2 = (*out).max_r2;
    summaries[i].max_step_change = (*out).max_step_change;
    summaries[i].solver_failures = (*out).solver_failures;
    summaries[i].flags = (*out).flags;
}

// False once the driver has begun to cut this invocation group's loops (a limit counted over
// all its loops, which then stop at their next iteration): a loop of n iterations, n known at
// run time only, that ran fewer. Checked at the exits that are not the step loop's own, whose
// next iteration the cut stops anyway.
fn loops_whole(n: u32) -> bool {
    var ran = 0u;
    for (var t = 0u; t < n; t = t + 1u) {
        ran = ran + 1u;
    }
    return ran == n;
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn swarm_steps(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row_stride;
    if (i >= params.count) {
        return;
    }
    let P = params;
    let n = AGENTS;
    let s0 = i * STATE_WORDS;
    let b0 = i * INIT_WORDS;
    var out: Summary;
    var x: array<vec3<f32>, MAX_AGENTS>;
    var goals: array<vec3<f32>, MAX_AGENTS>;
    var prev_ht: array<f32, MAX_PAIRS>;
    if (P.step_begin == 0u) {
        fresh_summary(&out);
        if (inits[b0] != RUNNING) {
            out.flags = FLAG_INIT_FAILED | FLAG_VIOLATED;
            states[s0] = ENDED;
            summary_store(&out, i);
            return;
        }
        for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
            x[a] = init_vec(b0 + 1u + 3u * a);
        }
        qp_new_rollout();
    } else {
        if (states[s0] != RUNNING) {
            return;
        }
        summary_load(&out, i);
        for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
            x[a] = state_vec(s0 + STATE_X + 3u * a);
        }
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            prev_ht[p] = bitcast<f32>(states[s0 + STATE_PREV + p]);
            qp_lambda[p] = bitcast<f32>(states[s0 + STATE_LAMBDA + p]);
            qp_lambda_prev[p] = bitcast<f32>(states[s0 + STATE_LAMBDA_PREV + p]);
        }
    }
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        goals[a] = init_vec(b0 + 1u + 3u * MAX_AGENTS + 3u * a);
    }

    let lo = P.base_lo + i;
    let hi = P.base_hi + select(0u, 1u, lo < i);
    let stream = Stream(vec2<u32>(P.seed_lo, P.seed_hi), vec2<u32>(lo, hi));
    var qp: Qp;
    var u: array<vec3<f32>, MAX_AGENTS>;
    var noise: array<vec3<f32>, MAX_AGENTS>;
    var a_vec: array<vec3<f32>, MAX_PAIRS>;
    var h: array<f32, MAX_PAIRS>;
    var nonfinite = false;
    var failed = false;
    var last = false;
    // Set at each of the loop's exits; a loop that ends otherwise was cut by the driver.
    var finished = false;
    var k = P.step_begin;
    loop {
        if (k == P.step_end) {
            finished = true;
            break;
        }
        var ij = PAIR_FIRST;
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            let t = pair_terms(x[ij.x], x[ij.y], P.d_safe2);
            ij = pair_next(ij);
            out.min_r2 = min(out.min_r2, t.r2);
            out.max_r2 = max(out.max_r2, t.r2);
            h[p] = t.h;
            let con = build_constraint(t, P);
            a_vec[p] = con.a;
            qp.c[p] = con.c;
            qp.b[p] = con.b;
        }
        if (k == P.steps) {
            last = true;
            finished = true;
            break;
        }
        for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
            qp.unom[a] = nominal_control(x[a], goals[a], P.kp, P.v_max);
        }
        if (!qp_solve(&qp, &u)) {
            // The backend re-runs this rollout in f64 (src/backend/gpu/mod.rs): nothing more
            // of it is needed here, and its lanes stop holding up their invocation group.
            out.solver_failures = out.solver_failures + 1u;
            failed = true;
            finished = loops_whole(P.agents);
            break;
        }
        ij = PAIR_FIRST;
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            let ht = h[p] + P.psi * dot(a_vec[p], u[ij.x] - u[ij.y]);
            ij = pair_next(ij);
            htilde_extremes(&out, &prev_ht, k, p, ht);
        }
        noise = stream_noise_step(stream, k, n, DIM, P.w_bar);
        if (!state_update(&x, &u, &noise, n, P.dt)) {
            nonfinite = true;
            finished = loops_whole(P.agents);
            break;
        }
        k = k + 1u;
    }
    if (!finished) {
        // Cut by the driver (a plan made for another limit): its numbers are wrong, so the
        // backend re-runs it in f64, as a failed solve.
        out.flags = out.flags | FLAG_TRUNCATED;
        out.solver_failures = out.solver_failures + 1u;
    }
    if (last || nonfinite || failed || !finished) {
        finish(&out, nonfinite, P.d_safe2);
        states[s0] = ENDED;
    } else {
        states[s0] = RUNNING;
        for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
            store_vec(s0 + STATE_X + 3u * a, x[a]);
        }
        for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
            states[s0 + STATE_PREV + p] = bitcast<u32>(prev_ht[p]);
            states[s0 + STATE_LAMBDA + p] = bitcast<u32>(qp_lambda[p]);
            states[s0 + STATE_LAMBDA_PREV + p] = bitcast<u32>(qp_lambda_prev[p]);
        }
    }
    summary_store(&out, i);
}

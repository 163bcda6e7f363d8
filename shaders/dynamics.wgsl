// The rollout kernel: one invocation per rollout, the whole horizon in registers (docs/design.md §1–3).
// CPU twins: src/dynamics/mod.rs (`simulate`) and lanes.rs, which run the same loop in f64.
// Layouts mirrored by `GpuParams` and `GpuSummary` in src/backend/gpu/layout.rs.

struct Params {
    agents: u32,
    dim: u32,
    steps: u32,
    count: u32,
    base_lo: u32,
    base_hi: u32,
    seed_lo: u32,
    seed_hi: u32,
    nominal: u32,
    init: u32,
    noise_form: u32,
    row_stride: u32,
    dt: f32,
    d_safe2: f32,
    w_bar: f32,
    psi: f32,
    alpha: f32,
    eps2: f32,
    rho: f32,
    kp: f32,
    v_max: f32,
    box_lo: f32,
    box_hi: f32,
    radius: f32,
    min_separation: f32,
    indexed: u32,
    _pad1: u32,
    _pad2: u32,
}

struct Summary {
    hmin: array<f32, MAX_PAIRS>,
    hmax: array<f32, MAX_PAIRS>,
    min_r2: f32,
    h0_min: f32,
    max_r2: f32,
    max_step_change: f32,
    solver_failures: u32,
    flags: u32,
}


// Specialisation constants, set per scenario when the engine builds the pipeline (engine.rs;
// the params fields of the same names carry the same values): loops over agents, pairs and
// dimensions then have constant bounds that the driver's compiler unrolls, keeping the
// per-rollout arrays in registers, and the branches on the scenario's choices fold away.
override AGENTS: u32 = 2u;
override DIM: u32 = 2u;
override NOMINAL: u32 = 0u;
override INIT: u32 = 0u;
override NOISE_FORM: u32 = 0u;
// The zero-nominal fast kernel: u = 0 and h̃ = h while every b_ij ≤ 0, without A_ij or the QP;
// a rollout that meets a step with some b_ij > 0 stops and is flagged FLAG_NEEDS_QP.
override SPECULATE: bool = false;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> summaries: array<Summary>;
// With params.indexed, invocation i runs rollout base + indices[i] (the re-run of the rollouts
// that the fast kernel flagged); otherwise rollout base + i.
@group(0) @binding(2) var<storage, read> indices: array<u32>;

fn is_finite3(v: vec3<f32>) -> bool {
    let e = bitcast<vec3<u32>>(v) & vec3<u32>(0x7f800000u);
    return all(e != vec3<u32>(0x7f800000u));
}

// One step of the closed loop, in pieces named as their twins in src/dynamics/ (mod.rs for
// the scalar loop, lanes.rs for the lane loop): pair_terms, build_constraint, nominal_control,
// the QP (qp.wgsl), htilde_extremes, state_update.

struct PairTerms {
    d: vec3<f32>,
    r2: f32,
    h: f32,
}

// d = x_i − x_j, r² = ‖d‖², h = r² − d_s².
fn pair_terms(xi: vec3<f32>, xj: vec3<f32>, d_safe2: f32) -> PairTerms {
    let d = xi - xj;
    let r2 = dot(d, d);
    return PairTerms(d, r2, r2 - d_safe2);
}

struct Constraint {
    a: vec3<f32>,
    c: vec3<f32>,
    b: f32,
}

// A_ij = d / sqrt(r² + ε²) · exp(−r²), c_ij = 2d + aψA_ij, b_ij = −a h_ij + ρ·4 w̄ r. Where only b
// is used (the fast kernel), the compiler drops the rest.
fn build_constraint(t: PairTerms, P: Params) -> Constraint {
    let s_a = exp(-t.r2) / sqrt(t.r2 + P.eps2);
    return Constraint(s_a * t.d, (2.0 + P.alpha * P.psi * s_a) * t.d, -P.alpha * t.h + P.rho * 4.0 * P.w_bar * sqrt(t.r2));
}

// h̃ of pair p at step k into the rollout's extremes.
fn htilde_extremes(out: ptr<function, Summary>, prev_ht: ptr<function, array<f32, MAX_PAIRS>>, k: u32, p: u32, ht: f32) {
    (*out).hmin[p] = min((*out).hmin[p], ht);
    (*out).hmax[p] = max((*out).hmax[p], ht);
    if (k == 0u) {
        (*out).h0_min = min((*out).h0_min, ht);
    } else {
        (*out).max_step_change = max((*out).max_step_change, abs(ht - (*prev_ht)[p]));
    }
    (*prev_ht)[p] = ht;
}

// x_{k+1} = x_k + Δt (u + w) (or Δt u + w) with the step's noise; false if a number is not finite.
fn state_update(x: ptr<function, array<vec3<f32>, MAX_AGENTS>>, u: array<vec3<f32>, MAX_AGENTS>, noise: array<vec3<f32>, MAX_AGENTS>, n: u32, dt: f32) -> bool {
    var finite = true;
    for (var i = 0u; i < MAX_AGENTS; i = i + 1u) {
        if (i >= n) { break; }
        let w = noise[i];
        if (NOISE_FORM == NOISE_VELOCITY) {
            (*x)[i] = (*x)[i] + dt * (u[i] + w);
        } else {
            (*x)[i] = (*x)[i] + dt * u[i] + w;
        }
        finite = finite && is_finite3((*x)[i]) && is_finite3(u[i]);
    }
    return finite;
}

fn nominal_control(x: vec3<f32>, goal: vec3<f32>, kp: f32, v_max: f32) -> vec3<f32> {
    if (NOMINAL != NOMINAL_GOAL) {
        return vec3<f32>(0.0);
    }
    var u = kp * (goal - x);
    let n = length(u);
    if (n > v_max) {
        u = u * (v_max / n);
    }
    return u;
}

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
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        out.hmin[p] = BIG;
        out.hmax[p] = -BIG;
    }
    out.min_r2 = BIG;
    out.h0_min = BIG;
    out.max_r2 = 0.0;
    out.max_step_change = 0.0;
    out.solver_failures = 0u;
    out.flags = 0u;
    if (!init.ok) {
        out.flags = FLAG_INIT_FAILED | FLAG_VIOLATED | select(0u, FLAG_TRUNCATED, init.truncated);
        return out;
    }

    var x = init.positions;
    let goals = init.goals;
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
        let noise = stream_noise_step(stream, k, n, dim, P.w_bar);
        if (!state_update(&x, u, noise, n, P.dt)) {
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

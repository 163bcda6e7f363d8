// The pieces of one closed-loop step, shared by the rollout kernels (dynamics.wgsl for N ≤ 3,
// swarm.wgsl beyond), and the records they fill. CPU twins: src/dynamics/ (mod.rs, lanes.rs).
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
    // The swarm kernel's dispatch runs steps step_begin .. step_end (swarm.wgsl).
    step_begin: u32,
    step_end: u32,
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

fn is_finite3(v: vec3<f32>) -> bool {
    let e = bitcast<vec3<u32>>(v) & vec3<u32>(0x7f800000u);
    return all(e != vec3<u32>(0x7f800000u));
}

// One step of the closed loop, in pieces named as their twins in src/dynamics/: pair_terms and
// build_constraint (lanes.rs, which both cpu loops run), nominal_control, the QP (qp.wgsl, or
// qp_swarm.wgsl beyond N = 3), htilde_extremes, state_update (mod.rs and lanes.rs).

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
fn state_update(
    x: ptr<function, array<vec3<f32>, MAX_AGENTS>>,
    u: ptr<function, array<vec3<f32>, MAX_AGENTS>>,
    noise: ptr<function, array<vec3<f32>, MAX_AGENTS>>,
    n: u32,
    dt: f32,
) -> bool {
    var finite = true;
    for (var i = 0u; i < MAX_AGENTS; i = i + 1u) {
        if (i < n) {
            let w = (*noise)[i];
            let ui = (*u)[i];
            if (NOISE_FORM == NOISE_VELOCITY) {
                (*x)[i] = (*x)[i] + dt * (ui + w);
            } else {
                (*x)[i] = (*x)[i] + dt * ui + w;
            }
            finite = finite && is_finite3((*x)[i]) && is_finite3(ui);
        }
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

// A rollout's record before its first step: every extreme at its neutral value (written in
// place rather than returned: see summary_load in swarm.wgsl).
fn fresh_summary(out: ptr<function, Summary>) {
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        (*out).hmin[p] = BIG;
        (*out).hmax[p] = -BIG;
    }
    (*out).min_r2 = BIG;
    (*out).h0_min = BIG;
    (*out).max_r2 = 0.0;
    (*out).max_step_change = 0.0;
    (*out).solver_failures = 0u;
    (*out).flags = 0u;
}

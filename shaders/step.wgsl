// What the two rollout kernels (closed.wgsl for N ≤ 3, general.wgsl for any N) share: their
// bindings and records, the pieces of one closed-loop step, and the protocol of a dispatch. CPU
// twins: src/dynamics/ (mod.rs, lanes.rs). Layouts mirrored by `GpuParams` and `GpuSummary` in
// src/backend/gpu/layout.rs; INIT_WORDS, STATE_WORDS and the STATE_* offsets come from the
// generated header.
//
// A dispatch runs steps params.step_begin .. step_end of every rollout of the batch, the
// rollout's state kept in `states` between dispatches, so that no dispatch runs long whatever
// the horizon (src/backend/gpu/engine.rs). Each exit of the step loop is marked; a loop that
// ends otherwise was cut by the driver (lavapipe stops an invocation group's loops after 65 535
// iterations a dispatch) and the record is flagged FLAG_TRUNCATED, to be re-run in f64 on the
// cpu.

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
    noise_form: u32,
    row_stride: u32,
    // This dispatch runs steps step_begin .. step_end.
    step_begin: u32,
    step_end: u32,
    dt: f32,
    d_safe2: f32,
    w_bar: f32,
    psi: f32,
    alpha: f32,
    eps2: f32,
    rho: f32,
    kp: f32,
    v_max: f32,
    // A scene's walls' class-K gain a_w.
    wall_alpha: f32,
    _pad1: f32,
}

struct Summary {
    hmin: array<f32, MAX_BARRIERS>,
    hmax: array<f32, MAX_BARRIERS>,
    min_r2: f32,
    h0_min: f32,
    max_r2: f32,
    max_step_change: f32,
    // A scene's least h over every barrier (its collision test) and over its obstacles and walls
    // (the clearance); BIG in the paper model's kernels.
    min_h: f32,
    min_clearance: f32,
    solver_failures: u32,
    flags: u32,
}


// Specialisation constants, set per scenario when the engine builds the pipeline (engine.rs;
// the params fields of the same names carry the same values): loops over agents, pairs and
// dimensions then have constant bounds, and the branches on the scenario's choices fold away.
override AGENTS: u32 = 2u;
override DIM: u32 = 2u;
override NOMINAL: u32 = 0u;
override NOISE_FORM: u32 = 0u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> summaries: array<Summary>;
// The starts and goals the host drew (src/rng.rs, `sample_initial_into`, or a scene's draw: the
// cpu backend's own, so that every backend has the same starts and the same init failures),
// INIT_WORDS a rollout: status (RUNNING or INIT_FAILED), x₀ (3 MAX_AGENTS), goals
// (3 MAX_AGENTS); before them, INIT_BASE words of a scene's table (`scene_row`).
@group(0) @binding(2) var<storage, read> inits: array<u32>;
// Between dispatches, STATE_WORDS a rollout: status, x_k (3 MAX_AGENTS), the previous h̃
// (MAX_BARRIERS), and what the kernel's QP keeps (general.wgsl: its warm start).
@group(0) @binding(3) var<storage, read_write> states: array<u32>;

const RUNNING: u32 = 0u;
const INIT_FAILED: u32 = 1u;
const ENDED: u32 = 2u;

fn is_finite3(v: vec3<f32>) -> bool {
    let e = bitcast<vec3<u32>>(v) & vec3<u32>(0x7f800000u);
    return all(e != vec3<u32>(0x7f800000u));
}

// One step of the closed loop, in pieces named as their twins in src/dynamics/: pair_terms and
// build_constraint (lanes.rs, which both cpu loops run), nominal_control, the QP (qp_closed.wgsl
// or qp_general.wgsl), htilde_extremes, state_update (mod.rs and lanes.rs).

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

// A_ij = d / sqrt(r² + ε²) · exp(−r²), c_ij = 2d + aψA_ij, b_ij = −α(h_ij) + ρ·m w̄ r, m = 4 for a
// pair and 2 for an obstacle (a partner that does not move). Where only b is used (the fast
// kernel), the compiler drops the rest.
fn build_constraint(t: PairTerms, P: Params) -> Constraint {
    return ball_constraint(t, P, 4.0);
}

fn ball_constraint(t: PairTerms, P: Params, m: f32) -> Constraint {
    let s_a = exp(-t.r2) / sqrt(t.r2 + P.eps2);
    return Constraint(s_a * t.d, (2.0 + P.alpha * P.psi * s_a) * t.d, -class_k(P.alpha, t.h) + P.rho * m * P.w_bar * sqrt(t.r2));
}

// α(h) with gain a: a h, or a h³ for a scene's cubic class-K.
fn class_k(a: f32, h: f32) -> f32 {
    if (CUBIC) {
        return a * h * h * h;
    }
    return a * h;
}

// Row p of a scene's table (src/backend/gpu/layout.rs, `scene_table`).
fn scene_row(p: u32) -> vec4<f32> {
    let k = 4u * p;
    return vec4<f32>(bitcast<f32>(inits[k]), bitcast<f32>(inits[k + 1u]), bitcast<f32>(inits[k + 2u]), bitcast<f32>(inits[k + 3u]));
}

// h̃ of pair p at step k into the rollout's extremes.
fn htilde_extremes(out: ptr<function, Summary>, prev_ht: ptr<function, array<f32, MAX_BARRIERS>>, k: u32, p: u32, ht: f32) {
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
// place rather than returned: see summary_load).
fn fresh_summary(out: ptr<function, Summary>) {
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        (*out).hmin[p] = BIG;
        (*out).hmax[p] = -BIG;
    }
    (*out).min_r2 = BIG;
    (*out).h0_min = BIG;
    (*out).max_r2 = 0.0;
    (*out).max_step_change = 0.0;
    (*out).min_h = BIG;
    (*out).min_clearance = BIG;
    (*out).solver_failures = 0u;
    (*out).flags = 0u;
}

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

// The summary between the buffer and the invocation field by field: a copy of the whole record
// is expanded by the driver into one copy per element, which made the build of a large-N module
// grow steeply with N.
fn summary_load(out: ptr<function, Summary>, i: u32) {
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        (*out).hmin[p] = summaries[i].hmin[p];
        (*out).hmax[p] = summaries[i].hmax[p];
    }
    (*out).min_r2 = summaries[i].min_r2;
    (*out).h0_min = summaries[i].h0_min;
    (*out).max_r2 = summaries[i].max_r2;
    (*out).max_step_change = summaries[i].max_step_change;
    (*out).min_h = summaries[i].min_h;
    (*out).min_clearance = summaries[i].min_clearance;
    (*out).solver_failures = summaries[i].solver_failures;
    (*out).flags = summaries[i].flags;
}

fn summary_store(out: ptr<function, Summary>, i: u32) {
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        summaries[i].hmin[p] = (*out).hmin[p];
        summaries[i].hmax[p] = (*out).hmax[p];
    }
    summaries[i].min_r2 = (*out).min_r2;
    summaries[i].h0_min = (*out).h0_min;
    summaries[i].max_r2 = (*out).max_r2;
    summaries[i].max_step_change = (*out).max_step_change;
    summaries[i].min_h = (*out).min_h;
    summaries[i].min_clearance = (*out).min_clearance;
    summaries[i].solver_failures = (*out).solver_failures;
    summaries[i].flags = (*out).flags;
}

// The Philox stream of rollout params.base + i.
fn rollout_stream(i: u32) -> Stream {
    let lo = params.base_lo + i;
    let hi = params.base_hi + select(0u, 1u, lo < i);
    return Stream(vec2<u32>(params.seed_lo, params.seed_hi), vec2<u32>(lo, hi));
}

// Starts rollout i (the first dispatch) or takes it up where the last dispatch left it: its
// record, x and the previous h̃. False when nothing is left to run (no start was drawn, or the
// rollout ended in an earlier dispatch).
fn rollout_begin(
    out: ptr<function, Summary>,
    x: ptr<function, array<vec3<f32>, MAX_AGENTS>>,
    prev_ht: ptr<function, array<f32, MAX_BARRIERS>>,
    i: u32,
) -> bool {
    let s0 = i * STATE_WORDS;
    let b0 = INIT_BASE + i * INIT_WORDS;
    if (params.step_begin == 0u) {
        fresh_summary(out);
        if (inits[b0] != RUNNING) {
            (*out).flags = FLAG_INIT_FAILED | FLAG_VIOLATED;
            states[s0] = ENDED;
            summary_store(out, i);
            return false;
        }
        for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
            (*x)[a] = init_vec(b0 + 1u + 3u * a);
        }
        return true;
    }
    if (states[s0] != RUNNING) {
        return false;
    }
    summary_load(out, i);
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        (*x)[a] = state_vec(s0 + STATE_X + 3u * a);
    }
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        (*prev_ht)[p] = bitcast<f32>(states[s0 + STATE_PREV + p]);
    }
    return true;
}

// The goals of rollout i.
fn rollout_goals(goals: ptr<function, array<vec3<f32>, MAX_AGENTS>>, i: u32) {
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        (*goals)[a] = init_vec(INIT_BASE + i * INIT_WORDS + 1u + 3u * MAX_AGENTS + 3u * a);
    }
}

// How the step loop of a dispatch ended.
struct Exit {
    // The horizon's last step was reached.
    last: bool,
    nonfinite: bool,
    // A QP failed its check (the rollout is re-run in f64 on the cpu: nothing more is needed).
    failed: bool,
    // Set at each of the loop's exits.
    finished: bool,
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

// Ends rollout i's part of the dispatch: its flags if it ended, its state kept for the next
// dispatch if not (true then: the caller keeps its QP's part), and its record.
fn rollout_end(
    out: ptr<function, Summary>,
    x: ptr<function, array<vec3<f32>, MAX_AGENTS>>,
    prev_ht: ptr<function, array<f32, MAX_BARRIERS>>,
    i: u32,
    exit: Exit,
) -> bool {
    let s0 = i * STATE_WORDS;
    let goes_on = exit.finished && !exit.last && !exit.nonfinite && !exit.failed;
    if (!exit.finished) {
        (*out).flags = (*out).flags | FLAG_TRUNCATED;
    }
    if (goes_on) {
        states[s0] = RUNNING;
        for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
            store_vec(s0 + STATE_X + 3u * a, (*x)[a]);
        }
        for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
            states[s0 + STATE_PREV + p] = bitcast<u32>((*prev_ht)[p]);
        }
    } else {
        var violated = exit.nonfinite;
        for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
            violated = violated || (*out).hmin[p] < 0.0;
        }
        (*out).flags = (*out).flags
            | select(0u, FLAG_VIOLATED, violated)
            | select(0u, FLAG_COLLIDED, select((*out).min_r2 < params.d_safe2, (*out).min_h < 0.0, SCENE))
            | select(0u, FLAG_NONFINITE, exit.nonfinite);
        states[s0] = ENDED;
    }
    summary_store(out, i);
    return goes_on;
}

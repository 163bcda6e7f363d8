// Test entry points: run the shader twins of Philox and the QP on inputs from the host, so the
// tests compare them with src/rng.rs and src/qp/closed.rs on the adapter itself.

struct KatCase {
    ctr: vec4<u32>,
    key: vec2<u32>,
    _pad: vec2<u32>,
}

@group(0) @binding(0) var<storage, read> kat_in: array<KatCase>;
@group(0) @binding(1) var<storage, read_write> kat_out: array<vec4<u32>>;

@compute @workgroup_size(WORKGROUP_SIZE)
fn philox_kat(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= arrayLength(&kat_in)) {
        return;
    }
    kat_out[i] = philox4x32_10(kat_in[i].ctr, kat_in[i].key);
}

// One QP instance: N agents, u_nom and the pair constraints (c as vec4 for a 16-byte stride).
struct QpCase {
    n: u32,
    m: u32,
    _pad0: u32,
    _pad1: u32,
    unom: array<vec4<f32>, MAX_AGENTS>,
    c: array<vec4<f32>, MAX_PAIRS>,
    b: vec4<f32>,
}

struct QpAnswer {
    u: array<vec4<f32>, MAX_AGENTS>,
    ok: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(2) var<storage, read> qp_in: array<QpCase>;
@group(0) @binding(3) var<storage, read_write> qp_out: array<QpAnswer>;

@compute @workgroup_size(WORKGROUP_SIZE)
fn qp_batch(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= arrayLength(&qp_in)) {
        return;
    }
    let case_ = qp_in[i];
    var q: Qp;
    q.n = case_.n;
    q.m = case_.m;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        q.unom[a] = case_.unom[a].xyz;
    }
    for (var p = 0u; p < MAX_PAIRS; p = p + 1u) {
        q.c[p] = case_.c[p].xyz;
        q.b[p] = case_.b[p];
    }
    let r = qp_solve(q);
    var ans: QpAnswer;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        ans.u[a] = vec4<f32>(r.u[a], 0.0);
    }
    ans.ok = select(0u, 1u, r.ok);
    qp_out[i] = ans;
}

// The noise acceptance test on integer lane values m (xyz; w unused).
@group(0) @binding(4) var<storage, read> ball_in: array<vec4<i32>>;
@group(0) @binding(5) var<storage, read_write> ball_out: array<u32>;

@compute @workgroup_size(WORKGROUP_SIZE)
fn ball_check(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= arrayLength(&ball_in)) {
        return;
    }
    ball_out[i] = select(0u, 1u, inside_unit_ball(ball_in[i].xyz));
}

// How many iterations of a loop of `loop_in[i]` the driver runs (lavapipe stops at 65 535 an
// invocation group): `psicert adapters --check` reports the limit.
@group(0) @binding(6) var<storage, read> loop_in: array<u32>;
@group(0) @binding(7) var<storage, read_write> loop_out: array<u32>;

@compute @workgroup_size(WORKGROUP_SIZE)
fn loop_probe(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= arrayLength(&loop_in)) {
        return;
    }
    var n = 0u;
    for (var k = 0u; k < loop_in[i]; k = k + 1u) {
        n = n + 1u;
    }
    loop_out[i] = n;
}

// A test entry point over qp_general.wgsl: one QP instance an invocation, given as words by the
// host (src/backend/gpu/checks.rs, `qp_general_batch`), so that the tests hold the shader's solve
// to its CPU twin, `DualQp<f32>` of src/qp/dual.rs, on the adapter itself. Appended to the
// general module of one N and n.
//
// A case: û (MAX_AGENTS vec4), c (MAX_BARRIERS vec4), b (MAX_BARRIERS), the warm set's length and its
// QP_NV entries. An answer: u (MAX_AGENTS vec4), ok, the active set's length and its QP_NV
// entries.

@group(0) @binding(4) var<storage, read> gq_in: array<u32>;
@group(0) @binding(5) var<storage, read_write> gq_out: array<u32>;

const GQ_IN: u32 = 4u * MAX_AGENTS + 5u * MAX_BARRIERS + 1u + QP_NV;
const GQ_OUT: u32 = 4u * MAX_AGENTS + 2u + QP_NV;

@compute @workgroup_size(WORKGROUP_SIZE)
fn qp_general_batch(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= arrayLength(&gq_in) / GQ_IN) {
        return;
    }
    let b0 = i * GQ_IN;
    var q: Qp;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        let k = b0 + 4u * a;
        q.unom[a] = vec3<f32>(bitcast<f32>(gq_in[k]), bitcast<f32>(gq_in[k + 1u]), bitcast<f32>(gq_in[k + 2u]));
    }
    for (var p = 0u; p < MAX_BARRIERS; p = p + 1u) {
        let k = b0 + 4u * MAX_AGENTS + 4u * p;
        q.c[p] = vec3<f32>(bitcast<f32>(gq_in[k]), bitcast<f32>(gq_in[k + 1u]), bitcast<f32>(gq_in[k + 2u]));
        q.b[p] = bitcast<f32>(gq_in[b0 + 4u * MAX_AGENTS + 4u * MAX_BARRIERS + p]);
    }
    let w0 = b0 + 4u * MAX_AGENTS + 5u * MAX_BARRIERS;
    qp_warm_len = gq_in[w0];
    for (var t = 0u; t < qp_warm_len; t = t + 1u) {
        qp_warm[t] = gq_in[w0 + 1u + t];
    }
    var u: array<vec3<f32>, MAX_AGENTS>;
    gi_q = 0u;
    let ok = qp_solve(&q, &u);
    let o0 = i * GQ_OUT;
    for (var a = 0u; a < MAX_AGENTS; a = a + 1u) {
        gq_out[o0 + 4u * a] = bitcast<u32>(u[a].x);
        gq_out[o0 + 4u * a + 1u] = bitcast<u32>(u[a].y);
        gq_out[o0 + 4u * a + 2u] = bitcast<u32>(u[a].z);
        gq_out[o0 + 4u * a + 3u] = 0u;
    }
    gq_out[o0 + 4u * MAX_AGENTS] = select(0u, 1u, ok);
    gq_out[o0 + 4u * MAX_AGENTS + 1u] = gi_q;
    for (var t = 0u; t < gi_q; t = t + 1u) {
        gq_out[o0 + 4u * MAX_AGENTS + 2u + t] = gi_act[t];
    }
}

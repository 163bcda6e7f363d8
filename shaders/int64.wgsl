// The integer kernels of rng.wgsl on devices with SHADER_INT64 (lavapipe and NVIDIA have it);
// int32.wgsl is the same arithmetic without 64-bit integers. Same results, bit for bit.

// Philox4x32-10 with its four words held in 64-bit lanes, the same trick as src/rng.rs: one
// 32×32→64 multiply gives both halves of the product, and the upper halves of the words are
// left unmasked because only their low 32 bits reach a product or the output (a compiler sees
// the masks and keeps one multiply per product: 1.2× the kernel on lavapipe).
fn philox4x32_10(ctr: vec4<u32>, key: vec2<u32>) -> vec4<u32> {
    let low = 0xFFFFFFFFlu;
    var c0 = u64(ctr.x);
    var c1 = u64(ctr.y);
    var c2 = u64(ctr.z);
    var c3 = u64(ctr.w);
    var k = key;
    for (var r = 0u; r < 10u; r = r + 1u) {
        if (r > 0u) {
            k = k + vec2<u32>(PHILOX_W0, PHILOX_W1);
        }
        let p0 = u64(PHILOX_M0) * (c0 & low);
        let p1 = u64(PHILOX_M1) * (c2 & low);
        c0 = (p1 >> 32u) ^ c1 ^ u64(k.x);
        c1 = p1;
        c2 = (p0 >> 32u) ^ c3 ^ u64(k.y);
        c3 = p0;
    }
    return vec4<u32>(u32(c0), u32(c1), u32(c2), u32(c3));
}

// Σ m_d² ≤ 2⁴⁶ decided exactly (CPU twin: inside_unit_ball): |m_d| < 2²³, so the sum fits in
// 48 bits. Exact every time, no f32 pre-test: drivers that run both sides of a branch
// (lavapipe) would pay for both.
fn inside_unit_ball(m: vec3<i32>) -> bool {
    let a = vec3<u32>(abs(m));
    let s = u64(a.x) * u64(a.x) + u64(a.y) * u64(a.y) + u64(a.z) * u64(a.z);
    return s <= (u64(BALL_RADIUS2_HI) << 32u) + u64(BALL_RADIUS2_LO);
}

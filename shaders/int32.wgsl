// The integer kernels of rng.wgsl without 64-bit integers (any device); int64.wgsl is the same
// arithmetic with them. Same results, bit for bit.

// The 64-bit product a·b as (hi, lo) from four 16×16-bit products.
fn mulhilo(a: u32, b: u32) -> vec2<u32> {
    let a_lo = a & 0xffffu;
    let a_hi = a >> 16u;
    let b_lo = b & 0xffffu;
    let b_hi = b >> 16u;
    let ll = a_lo * b_lo;
    let lh = a_lo * b_hi;
    let hl = a_hi * b_lo;
    let hh = a_hi * b_hi;
    let mid = (ll >> 16u) + (lh & 0xffffu) + (hl & 0xffffu);
    let hi = hh + (lh >> 16u) + (hl >> 16u) + (mid >> 16u);
    return vec2<u32>(hi, a * b);
}

// Philox4x32-10 (CPU twin: philox4x32_10 in src/rng.rs).
fn philox4x32_10(ctr: vec4<u32>, key: vec2<u32>) -> vec4<u32> {
    var c = ctr;
    var k = key;
    for (var r = 0u; r < 10u; r = r + 1u) {
        if (r > 0u) {
            k = k + vec2<u32>(PHILOX_W0, PHILOX_W1);
        }
        let p0 = mulhilo(PHILOX_M0, c.x);
        let p1 = mulhilo(PHILOX_M1, c.z);
        c = vec4<u32>(p1.x ^ c.y ^ k.x, p1.y, p0.x ^ c.w ^ k.y, p0.y);
    }
    return c;
}

// Σ m_d² ≤ 2⁴⁶ decided exactly (CPU twin: inside_unit_ball). In f32 the sum is within a
// relative 2⁻²¹ of the truth, so only a sum that close to 2⁴⁶ (one draw in ~10⁶) needs the
// exact test in (hi, lo) words.
fn inside_unit_ball(m: vec3<i32>) -> bool {
    let v = vec3<f32>(m);
    let s = dot(v, v);
    if (s < BALL_RADIUS2_F32 * (1.0 - 1.0e-5)) {
        return true;
    }
    if (s > BALL_RADIUS2_F32 * (1.0 + 1.0e-5)) {
        return false;
    }
    return inside_unit_ball_exact(m);
}

fn inside_unit_ball_exact(m: vec3<i32>) -> bool {
    var hi = 0u;
    var lo = 0u;
    for (var d = 0u; d < 3u; d = d + 1u) {
        let a = u32(abs(m[d]));
        let sq = mulhilo(a, a);
        let new_lo = lo + sq.y;
        hi = hi + sq.x + select(0u, 1u, new_lo < lo);
        lo = new_lo;
    }
    return hi < BALL_RADIUS2_HI || (hi == BALL_RADIUS2_HI && lo <= BALL_RADIUS2_LO);
}

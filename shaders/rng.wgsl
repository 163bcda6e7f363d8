// The noise stream of docs/design.md §4 (the starts are drawn on the host, src/rng.rs). CPU twin:
// src/rng.rs (bit-identical). Needs from the generated header: the Philox constants and TAG_NOISE;
// and philox4x32_10 and inside_unit_ball from int64.wgsl or int32.wgsl. The noise of a step is
// in noise.wgsl (N ≤ 3) or noise_general.wgsl (any N), from `noise_draw` here.


// The stream of one rollout: key from the seed, counter words 0-1 from the rollout index.
struct Stream {
    key: vec2<u32>,
    p: vec2<u32>,
}

// Attempt `a` of agent `agent`'s noise at `step` (CPU twin: Stream::noise): a point of the cube
// [−1, 1)^dim on the 2⁻²³ grid, and whether it lies in the unit ball (the exact test).
struct NoiseDraw {
    v: vec3<f32>,
    inside: bool,
}

fn noise_draw(s: Stream, step: u32, agent: u32, a: u32, dim: u32) -> NoiseDraw {
    let r = philox4x32_10(vec4<u32>(s.p.x, s.p.y, step, TAG_NOISE | (agent << 16u) | a), s.key);
    var m = vec3<i32>(i32(r.x >> 8u) - 0x800000, i32(r.y >> 8u) - 0x800000, i32(r.z >> 8u) - 0x800000);
    if (dim < 3u) {
        m.z = 0;
    }
    return NoiseDraw(vec3<f32>(m) * (1.0 / 8388608.0), inside_unit_ball(m));
}

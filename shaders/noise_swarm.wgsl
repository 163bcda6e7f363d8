// The noise of one step for the swarm kernel (N > 3), into an array (docs/design.md §4). CPU
// twin: Stream::noise in src/rng.rs (bit for bit); the same walk through the draws as
// noise.wgsl, which keeps three agents in registers instead.
// Needs: MAX_AGENTS, MAX_NOISE_ATTEMPTS, TAG_NOISE, Stream (rng.wgsl), philox4x32_10 and
// inside_unit_ball (int64.wgsl or int32.wgsl).

fn stream_noise_step(s: Stream, step: u32, agents: u32, dim: u32, w_bar: f32) -> array<vec3<f32>, MAX_AGENTS> {
    var w: array<vec3<f32>, MAX_AGENTS>;
    var agent = 0u;
    var a = 0u;
    loop {
        let r = philox4x32_10(vec4<u32>(s.p.x, s.p.y, step, TAG_NOISE | (agent << 16u) | a), s.key);
        var m = vec3<i32>(i32(r.x >> 8u) - 0x800000, i32(r.y >> 8u) - 0x800000, i32(r.z >> 8u) - 0x800000);
        if (dim < 3u) {
            m.z = 0;
        }
        let v = vec3<f32>(m) * (1.0 / 8388608.0);
        let inside = inside_unit_ball(m);
        if (inside || a + 1u == MAX_NOISE_ATTEMPTS) {
            // Every attempt rejected: the last candidate scaled onto the sphere.
            w[agent] = select(w_bar, w_bar / sqrt(dot(v, v)), !inside) * v;
            agent = agent + 1u;
            a = 0u;
        } else {
            a = a + 1u;
        }
        if (agent >= agents) {
            break;
        }
    }
    return w;
}

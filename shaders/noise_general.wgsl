// The noise of one step for the general kernel (any N), into an array (docs/design.md §4). CPU
// twin: Stream::noise in src/rng.rs (bit for bit); the same walk through the draws as
// noise.wgsl, which keeps three agents in registers instead.
// Needs: MAX_AGENTS, MAX_NOISE_ATTEMPTS, Stream and noise_draw (rng.wgsl).

fn stream_noise_step(s: Stream, step: u32, agents: u32, dim: u32, w_bar: f32) -> array<vec3<f32>, MAX_AGENTS> {
    var w: array<vec3<f32>, MAX_AGENTS>;
    var agent = 0u;
    var a = 0u;
    loop {
        let draw = noise_draw(s, step, agent, a, dim);
        let v = draw.v;
        let inside = draw.inside;
        if (inside || a + 1u == MAX_NOISE_ATTEMPTS) {
            // Every attempt rejected: the last candidate scaled onto the sphere.
            let wa = select(w_bar, w_bar / sqrt(dot(v, v)), !inside) * v;
            for (var b = 0u; b < MAX_AGENTS; b = b + 1u) {
                if (agent == b) {
                    w[b] = wa;
                }
            }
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

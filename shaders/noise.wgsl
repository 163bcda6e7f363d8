// The noise of one step for the N ≤ 3 kernel, in registers (docs/design.md §4). CPU twin:
// Stream::noise in src/rng.rs (bit for bit); the any-N twin is noise_general.wgsl.
// Needs: MAX_AGENTS = 3, MAX_NOISE_ATTEMPTS, Stream and noise_draw (rng.wgsl).

// The noise of agents 0 … agents − 1 at `step` (CPU twin: Stream::noise, per agent; bit for
// bit): uniform in the ball of radius w_bar by rejection, at most MAX_NOISE_ATTEMPTS attempts,
// the last candidate scaled onto the sphere if every one is rejected.
// One loop walks through the draws of all agents, every Philox call either a retry or the
// next agent's first attempt, so invocations that run in lockstep (SIMD lanes, warps) wait for
// the unluckiest lane's total over the agents rather than its unluckiest draw per agent. The
// results are kept in three variables, not an indexed array (dynamic indexing is slow).
fn stream_noise_step(s: Stream, step: u32, agents: u32, dim: u32, w_bar: f32) -> array<vec3<f32>, MAX_AGENTS> {
    var w0 = vec3<f32>(0.0);
    var w1 = vec3<f32>(0.0);
    var w2 = vec3<f32>(0.0);
    var agent = 0u;
    var a = 0u;
    var sphere = 0u;
    loop {
        let draw = noise_draw(s, step, agent, a, dim);
        let v = draw.v;
        let inside = draw.inside;
        let done = inside || a + 1u == MAX_NOISE_ATTEMPTS;
        if (done && agent == 0u) {
            w0 = v;
        }
        if (done && agent == 1u) {
            w1 = v;
        }
        if (done && agent == 2u) {
            w2 = v;
        }
        if (done && !inside) {
            sphere = sphere | (1u << agent);
        }
        if (done) {
            agent = agent + 1u;
            a = 0u;
        } else {
            a = a + 1u;
        }
        // The test at the end, not the start (every step draws at least one agent): a loop
        // runs its body once more, masked, after its last lane has left, on drivers that
        // execute both sides of branches (lavapipe), so a test at the start costs a whole
        // Philox pass a step.
        if (agent >= agents) {
            break;
        }
    }
    let v = array<vec3<f32>, MAX_AGENTS>(w0, w1, w2);
    var w: array<vec3<f32>, MAX_AGENTS>;
    for (var i = 0u; i < MAX_AGENTS; i = i + 1u) {
        w[i] = select(w_bar, w_bar / sqrt(dot(v[i], v[i])), (sphere & (1u << i)) != 0u) * v[i];
    }
    return w;
}

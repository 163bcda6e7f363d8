// The random streams and samplers of docs/design.md §4. CPU twin: src/rng.rs (bit-identical).
// Needs from the generated header: MAX_AGENTS, MAX_INIT_ATTEMPTS, the Philox constants, the
// TAG_* words and the INIT_* codes; and philox4x32_10 and inside_unit_ball from int64.wgsl or
// int32.wgsl. The noise of a step is in noise.wgsl (N ≤ 3) or noise_swarm.wgsl (any N), from
// `noise_draw` here.


// Uniform in [0, 1) from the top 24 bits: exact in f32.
fn u01(x: u32) -> f32 {
    return f32(x >> 8u) * (1.0 / 16777216.0);
}

// The stream of one rollout: key from the seed, counter words 0-1 from the rollout index.
struct Stream {
    key: vec2<u32>,
    p: vec2<u32>,
}

fn stream_uniforms(s: Stream, word2: u32, word3: u32) -> vec4<f32> {
    let r = philox4x32_10(vec4<u32>(s.p.x, s.p.y, word2, word3), s.key);
    return vec4<f32>(u01(r.x), u01(r.y), u01(r.z), u01(r.w));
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

struct InitialConfig {
    positions: array<vec3<f32>, MAX_AGENTS>,
    goals: array<vec3<f32>, MAX_AGENTS>,
    ok: bool,
    // Not ok, and the attempts loop ended before MAX_INIT_ATTEMPTS: cut short by the driver.
    truncated: bool,
}

// A point of the circle (dim 2) or sphere (dim 3) of radius r (CPU twin: sphere_point).
fn sphere_point(lanes: vec4<f32>, dim: u32, r: f32) -> vec3<f32> {
    let tau = 6.28318530717958647692;
    if (dim == 2u) {
        let phi = tau * lanes.x;
        return vec3<f32>(r * cos(phi), r * sin(phi), 0.0);
    }
    let z = 2.0 * lanes.x - 1.0;
    let phi = tau * lanes.y;
    let s = sqrt(max(1.0 - z * z, 0.0));
    return vec3<f32>(r * s * cos(phi), r * s * sin(phi), r * z);
}

fn dist2(a: vec3<f32>, b: vec3<f32>) -> f32 {
    let d = a - b;
    return d.x * d.x + d.y * d.y + d.z * d.z;
}

// The initial configuration (CPU twin: sample_initial): redrawn whole at each attempt; box
// goals must be separated too, circle goals are the antipodes.
fn sample_initial(s: Stream, agents: u32, dim: u32, init: u32, lo: f32, hi: f32, radius: f32, min_sep: f32) -> InitialConfig {
    var cfg: InitialConfig;
    let min_sep2 = min_sep * min_sep;
    var tried = 0u;
    for (var attempt = 0u; attempt < MAX_INIT_ATTEMPTS; attempt = attempt + 1u) {
        tried = tried + 1u;
        for (var i = 0u; i < agents; i = i + 1u) {
            let lanes = stream_uniforms(s, attempt, TAG_POSITION | i);
            if (init == INIT_BOX) {
                let g = stream_uniforms(s, attempt, TAG_GOAL | i);
                var x = vec3<f32>(0.0);
                var y = vec3<f32>(0.0);
                for (var d = 0u; d < dim; d = d + 1u) {
                    x[d] = lo + (hi - lo) * lanes[d];
                    y[d] = lo + (hi - lo) * g[d];
                }
                cfg.positions[i] = x;
                cfg.goals[i] = y;
            } else {
                cfg.positions[i] = sphere_point(lanes, dim, radius);
                cfg.goals[i] = -cfg.positions[i];
            }
        }
        var ok = true;
        for (var i = 0u; i < agents; i = i + 1u) {
            for (var j = i + 1u; j < agents; j = j + 1u) {
                ok = ok && dist2(cfg.positions[i], cfg.positions[j]) >= min_sep2;
                if (init == INIT_BOX) {
                    ok = ok && dist2(cfg.goals[i], cfg.goals[j]) >= min_sep2;
                }
            }
        }
        if (ok) {
            cfg.ok = true;
            return cfg;
        }
    }
    cfg.ok = false;
    cfg.truncated = tried < MAX_INIT_ATTEMPTS;
    return cfg;
}

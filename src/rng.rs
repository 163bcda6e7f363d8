//! Philox4x32-10 and the samplers of docs/design.md §4.
//!
//! Every random number of a rollout is a pure function of `(seed, rollout index, purpose)`, so a
//! rollout is the same on every backend, thread count, batch size and shard layout. All sampling
//! arithmetic is f32 so that the WGSL twins (`shaders/rng.wgsl`, with Philox in `int64.wgsl` or
//! `int32.wgsl`) reproduce it bit for bit.

/// Philox4x32 multipliers and Weyl key increments (Salmon et al., SC'11; Random123).
pub(crate) const M0: u32 = 0xD251_1F53;
pub(crate) const M1: u32 = 0xCD9E_8D57;
pub(crate) const W0: u32 = 0x9E37_79B9;
pub(crate) const W1: u32 = 0xBB67_AE85;

/// Most attempts at a valid initial configuration (docs/design.md §4).
pub const MAX_INIT_ATTEMPTS: u32 = 1000;
/// Most rejection-sampling attempts for one noise vector (docs/design.md §4).
pub const MAX_NOISE_ATTEMPTS: u32 = 64;

/// Random123's known-answer vectors for Philox4x32-10 (counter, key, expected output), also in
/// tests/fixtures/philox4x32_10_kat.txt; `psicert adapters --check` runs them on each adapter.
#[cfg_attr(not(any(test, feature = "gpu")), allow(dead_code))]
pub const KAT_VECTORS: [([u32; 4], [u32; 2], [u32; 4]); 3] = [
    ([0, 0, 0, 0], [0, 0], [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]),
    ([u32::MAX; 4], [u32::MAX; 2], [0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd]),
    (
        [0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344],
        [0xa4093822, 0x299f31d0],
        [0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1],
    ),
];

/// Purpose tags in the top bits of counter word 3 (docs/design.md §4).
pub(crate) const TAG_POSITION: u32 = 0 << 28;
pub(crate) const TAG_GOAL: u32 = 1 << 28;
pub(crate) const TAG_NOISE: u32 = 2 << 28;
pub(crate) const TAG_JITTER: u32 = 3 << 28;
/// The unit ball in the integer units of a noise candidate: Σ m_d² ≤ 2⁴⁶ (|m_d| < 2²³).
pub(crate) const BALL_RADIUS2: i64 = 1 << 46;

/// Philox4x32 with `rounds` rounds (any count, for the known-answer tests): the lane version on
/// one lane, so there is one implementation of the rounds.
#[inline(always)]
pub fn philox4x32(rounds: u32, ctr: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let r = philox4x32_lanes::<1>(rounds, &[ctr[0]], &[ctr[1]], ctr[2], &[ctr[3]], key);
    [r[0][0], r[1][0], r[2][0], r[3][0]]
}

/// The generator psicert uses everywhere: Philox4x32 with 10 rounds.
#[inline(always)]
pub fn philox4x32_10(ctr: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    philox4x32(10, ctr, key)
}

/// Uniform in [0, 1) from the top 24 bits: exact in f32 (docs/design.md §4).
#[inline]
pub fn u01(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// The random stream of one rollout: key from the seed, counter words 0–1 from the rollout index.
#[derive(Clone, Copy, Debug)]
pub struct Stream {
    key: [u32; 2],
    p: [u32; 2],
}

impl Stream {
    /// The stream of rollout `rollout` under `seed`.
    pub fn new(seed: u64, rollout: u64) -> Self {
        Self { key: [seed as u32, (seed >> 32) as u32], p: [rollout as u32, (rollout >> 32) as u32] }
    }

    /// Four uniforms in [0, 1) for counter words 2 and 3.
    #[inline]
    pub fn uniforms(&self, word2: u32, word3: u32) -> [f32; 4] {
        let r = philox4x32_10([self.p[0], self.p[1], word2, word3], self.key);
        [u01(r[0]), u01(r[1]), u01(r[2]), u01(r[3])]
    }

    /// Lanes for the initial position of agent `i` at attempt `attempt`.
    #[inline]
    pub fn position_lanes(&self, attempt: u32, agent: u32) -> [f32; 4] {
        self.uniforms(attempt, TAG_POSITION | agent)
    }

    /// Lanes for the goal of agent `i` at attempt `attempt` (box init).
    #[inline]
    pub fn goal_lanes(&self, attempt: u32, agent: u32) -> [f32; 4] {
        self.uniforms(attempt, TAG_GOAL | agent)
    }

    /// Noise of agent `agent` at step `step`: a uniform point in the unit ball of R^dim by
    /// rejection (docs/design.md §4), scaled by `w_bar`. After `MAX_NOISE_ATTEMPTS` rejections (probability
    /// below 1e-20) the last candidate is scaled onto the unit sphere, so the bound ‖w‖ ≤ w̄ holds.
    pub fn noise(&self, step: u32, agent: u32, dim: usize, w_bar: f32) -> [f32; 3] {
        self.ball(step, TAG_NOISE, agent, dim, w_bar)
    }

    /// The jitter of listed agent `agent`'s start at configuration attempt `attempt`: a uniform
    /// point in the ball of radius `s`, drawn as the noise is with word2 = the attempt and tag 3.
    pub fn jitter(&self, attempt: u32, agent: u32, dim: usize, s: f32) -> [f32; 3] {
        self.ball(attempt, TAG_JITTER, agent, dim, s)
    }

    /// A uniform point in the ball of radius `w_bar` by rejection, on counter words
    /// (word2, tag | agent << 16 | rejection attempt).
    fn ball(&self, word2: u32, tag: u32, agent: u32, dim: usize, w_bar: f32) -> [f32; 3] {
        let mut v = [0.0f32; 3];
        for a in 0..MAX_NOISE_ATTEMPTS {
            let r = philox4x32_10([self.p[0], self.p[1], word2, tag | (agent << 16) | a], self.key);
            let mut m = [0i32; 3];
            for d in 0..dim {
                m[d] = ball_coordinate(r[d]);
                v[d] = m[d] as f32 * (1.0 / 8_388_608.0);
            }
            if inside_unit_ball(&m) {
                return [w_bar * v[0], w_bar * v[1], w_bar * v[2]];
            }
        }
        let s = w_bar / (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [s * v[0], s * v[1], s * v[2]]
    }
}

/// Philox4x32 with `rounds` rounds (Salmon et al., SC'11; a round is two 32×32→64 products and
/// a Feistel-like mix) on `L` counters at once, words 0, 1 and 3 per lane and word 2 shared; the
/// loops over lanes compile to SIMD where the caller enables vector features, and the round loop
/// unrolls where `rounds` is a constant. Words are carried in u64 lanes whose upper halves are
/// don't-care (a 32×32→64 multiply, vpmuludq, reads only the low halves; XOR never moves bits
/// down), so a round is two multiplies, two shifts, four XORs.
#[inline(always)]
pub fn philox4x32_lanes<const L: usize>(
    rounds: u32,
    c0: &[u32; L],
    c1: &[u32; L],
    word2: u32,
    word3: &[u32; L],
    key: [u32; 2],
) -> [[u32; L]; 4] {
    const LOW: u64 = 0xFFFF_FFFF;
    let mut c = [[0u64; L], [0u64; L], [u64::from(word2); L], [0u64; L]];
    for l in 0..L {
        (c[0][l], c[1][l], c[3][l]) = (u64::from(c0[l]), u64::from(c1[l]), u64::from(word3[l]));
    }
    let mut k = key;
    for r in 0..rounds {
        if r > 0 {
            k = [k[0].wrapping_add(W0), k[1].wrapping_add(W1)];
        }
        let (k0, k1) = (u64::from(k[0]), u64::from(k[1]));
        let mut n = [[0u64; L]; 4];
        for l in 0..L {
            let p0 = u64::from(M0) * (c[0][l] & LOW);
            let p1 = u64::from(M1) * (c[2][l] & LOW);
            n[0][l] = (p1 >> 32) ^ c[1][l] ^ k0;
            n[1][l] = p1;
            n[2][l] = (p0 >> 32) ^ c[3][l] ^ k1;
            n[3][l] = p0;
        }
        c = n;
    }
    let mut out = [[0u32; L]; 4];
    for w in 0..4 {
        for l in 0..L {
            out[w][l] = c[w][l] as u32;
        }
    }
    out
}

/// The streams of `L` rollouts side by side (one lane each), for the lane-batched cpu loop.
#[derive(Clone, Copy, Debug)]
pub struct Streams<const L: usize> {
    key: [u32; 2],
    p0: [u32; L],
    p1: [u32; L],
}

impl<const L: usize> Streams<L> {
    /// The streams of `rollouts`, one per lane.
    pub fn new(seed: u64, rollouts: &[u64; L]) -> Self {
        Self {
            key: [seed as u32, (seed >> 32) as u32],
            p0: rollouts.map(|p| p as u32),
            p1: rollouts.map(|p| (p >> 32) as u32),
        }
    }

    /// `Stream::noise` of every agent of every lane at `step`, component d of agent i in lane l
    /// at `[i][d][l]`, bit for bit. Attempt 0 is drawn for all lanes at once; the draws that
    /// were rejected (a fifth in 2-D) are then packed into full vectors of retries, each with its
    /// own attempt number, rather than re-drawing every lane until the unluckiest one accepts.
    /// The ball test is exact in f64 (integers below 2⁵³), like `inside_unit_ball`.
    #[inline(always)]
    pub fn noise_all<const A: usize, const D: usize>(&self, step: u32, w_bar: f32) -> [[[f32; L]; D]; A] {
        debug_assert!(A * L <= 96 && L <= 256 && A <= 256);
        let mut out = [[[0.0f32; L]; D]; A];
        // Rejected draws waiting for a retry (`pack_retry`).
        let mut queue = [0u32; 96];
        let mut queued = 0;
        for i in 0..A {
            let word3 = [TAG_NOISE | ((i as u32) << 16); L];
            let r = philox4x32_lanes(10, &self.p0, &self.p1, step, &word3, self.key);
            let (v, inside) = ball_candidates::<L, D>(&r, w_bar);
            out[i] = v;
            let mut rejected = 0u32;
            for l in 0..L {
                rejected |= u32::from(!inside[l]) << l;
            }
            while rejected != 0 {
                let l = rejected.trailing_zeros();
                rejected &= rejected - 1;
                queue[queued] = pack_retry(1, i as u32, l);
                queued += 1;
            }
        }
        while queued > 0 {
            // One vector of retries from the end of the queue.
            let n = queued.min(L);
            queued -= n;
            let mut batch = [0u32; L];
            batch[..n].copy_from_slice(&queue[queued..queued + n]);
            let mut c0 = [0u32; L];
            let mut c1 = [0u32; L];
            let mut word3 = [0u32; L];
            for s in 0..n {
                let (a, i, l) = unpack_retry(batch[s]);
                c0[s] = self.p0[l];
                c1[s] = self.p1[l];
                word3[s] = TAG_NOISE | (i << 16) | a;
            }
            let r = philox4x32_lanes(10, &c0, &c1, step, &word3, self.key);
            let (v, inside) = ball_candidates::<L, D>(&r, w_bar);
            for s in 0..n {
                let (a, i, l) = unpack_retry(batch[s]);
                if inside[s] {
                    for d in 0..D {
                        out[i as usize][d][l] = v[d][s];
                    }
                } else if a + 1 < MAX_NOISE_ATTEMPTS {
                    queue[queued] = pack_retry(a + 1, i, l as u32);
                    queued += 1;
                } else {
                    // Past MAX_NOISE_ATTEMPTS (probability below 1e-20): the scalar rule.
                    let w = Stream { key: self.key, p: [self.p0[l], self.p1[l]] }.noise(step, i, D, w_bar);
                    for d in 0..D {
                        out[i as usize][d][l] = w[d];
                    }
                }
            }
        }
        out
    }
}

/// A queued noise retry: attempt, agent and lane in one u32.
#[inline(always)]
fn pack_retry(attempt: u32, agent: u32, lane: u32) -> u32 {
    attempt << 16 | agent << 8 | lane
}

#[inline(always)]
fn unpack_retry(e: u32) -> (u32, u32, usize) {
    (e >> 16, (e >> 8) & 0xFF, (e & 0xFF) as usize)
}

/// w̄ v for each lane's candidate v (lanes 0 … D−1 of its Philox output) and whether v lies in
/// the unit ball.
#[inline(always)]
fn ball_candidates<const L: usize, const D: usize>(r: &[[u32; L]; 4], w_bar: f32) -> ([[f32; L]; D], [bool; L]) {
    let mut norm2 = [0.0f64; L];
    let mut v = [[0.0f32; L]; D];
    for d in 0..D {
        for l in 0..L {
            let m = ball_coordinate(r[d][l]);
            norm2[l] += f64::from(m) * f64::from(m);
            v[d][l] = w_bar * (m as f32 * (1.0 / 8_388_608.0));
        }
    }
    let mut inside = [false; L];
    for l in 0..L {
        inside[l] = norm2[l] <= (1u64 << 46) as f64;
    }
    (v, inside)
}

/// v = 2 u01(x) − 1 is exactly m / 2²³ with m = (x >> 8) − 2²³: the integer behind a noise lane.
#[inline]
pub fn ball_coordinate(x: u32) -> i32 {
    (x >> 8) as i32 - (1 << 23)
}

/// ‖v‖² ≤ 1 decided exactly (Σ m_d² ≤ 2⁴⁶) rather than in rounded f32 arithmetic, so that no
/// compiler's fused multiply-add can flip an acceptance between CPU and GPU.
#[inline]
pub fn inside_unit_ball(m: &[i32; 3]) -> bool {
    m.iter().map(|&x| i64::from(x) * i64::from(x)).sum::<i64>() <= BALL_RADIUS2
}

/// How initial positions (and goals) are drawn (docs/design.md §3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InitShape {
    /// Uniform in [lo, hi]^dim; goals likewise, independently.
    Box {
        /// Lower corner (every coordinate).
        lo: f32,
        /// Upper corner.
        hi: f32,
    },
    /// Uniform on the circle (dim 2) or sphere (dim 3) of this radius; goal = −start.
    Circle {
        /// R.
        radius: f32,
    },
}

/// A sampled initial configuration, in f32 exactly as drawn.
#[cfg(test)]
#[derive(Clone, Debug, PartialEq)]
pub struct InitialConfig {
    /// Starts per agent.
    pub positions: Vec<[f32; 3]>,
    /// Goals per agent.
    pub goals: Vec<[f32; 3]>,
    /// False when no valid configuration was found within `MAX_INIT_ATTEMPTS`.
    pub ok: bool,
}

fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// A point of the circle (dim 2) or sphere (dim 3) of radius `r` from uniform lanes (docs/design.md §4).
pub fn sphere_point(lanes: [f32; 4], dim: usize, r: f32) -> [f32; 3] {
    let tau = std::f32::consts::TAU;
    if dim == 2 {
        let phi = tau * lanes[0];
        [r * phi.cos(), r * phi.sin(), 0.0]
    } else {
        let z = 2.0 * lanes[0] - 1.0;
        let phi = tau * lanes[1];
        let s = (1.0 - z * z).max(0.0).sqrt();
        [r * s * phi.cos(), r * s * phi.sin(), r * z]
    }
}

/// Draws the initial configuration of one rollout (docs/design.md §4). The whole configuration is redrawn
/// at each attempt. Box init requires both the starts and the goals to be `min_separation` apart
/// (agents parked on one goal would fight over it); circle goals are the antipodes of the starts,
/// so they are separated whenever the starts are.
#[cfg(test)]
pub fn sample_initial(
    stream: &Stream,
    agents: usize,
    dim: usize,
    shape: InitShape,
    min_separation: f32,
) -> InitialConfig {
    let mut positions = vec![[0.0f32; 3]; agents];
    let mut goals = vec![[0.0f32; 3]; agents];
    let ok = sample_initial_into(stream, dim, shape, min_separation, &mut positions, &mut goals);
    InitialConfig { positions, goals, ok }
}

/// `sample_initial` into caller-owned slices (one entry per agent); false when no valid
/// configuration was found within `MAX_INIT_ATTEMPTS`.
pub fn sample_initial_into(
    stream: &Stream,
    dim: usize,
    shape: InitShape,
    min_separation: f32,
    positions: &mut [[f32; 3]],
    goals: &mut [[f32; 3]],
) -> bool {
    sample_initial_fitting(stream, dim, shape, min_separation, &|_, _| true, positions, goals)
}

/// `sample_initial_into`, an attempt also abandoned where agent i's start does not `fit` (a
/// scene's obstacles and walls).
pub fn sample_initial_fitting(
    stream: &Stream,
    dim: usize,
    shape: InitShape,
    min_separation: f32,
    fits: &impl Fn(usize, &[f32; 3]) -> bool,
    positions: &mut [[f32; 3]],
    goals: &mut [[f32; 3]],
) -> bool {
    let min_sep2 = min_separation * min_separation;
    let box_goals = matches!(shape, InitShape::Box { .. });
    // An attempt is abandoned at the first agent too close to an earlier one: the attempt
    // accepted, and so every coordinate, is the one the whole-configuration rule accepts, for a
    // fraction of the draws when most attempts fail (a large swarm on its circle).
    'attempt: for attempt in 0..MAX_INIT_ATTEMPTS {
        for i in 0..positions.len() {
            let lanes = stream.position_lanes(attempt, i as u32);
            match shape {
                InitShape::Box { lo, hi } => {
                    let g = stream.goal_lanes(attempt, i as u32);
                    for d in 0..dim {
                        positions[i][d] = lo + (hi - lo) * lanes[d];
                        goals[i][d] = lo + (hi - lo) * g[d];
                    }
                }
                InitShape::Circle { radius } => {
                    positions[i] = sphere_point(lanes, dim, radius);
                    goals[i] = [-positions[i][0], -positions[i][1], -positions[i][2]];
                }
            }
            let close = |pts: &[[f32; 3]]| (0..i).any(|j| dist2(&pts[i], &pts[j]) < min_sep2);
            if close(positions) || (box_goals && close(goals)) || !fits(i, &positions[i]) {
                continue 'attempt;
            }
        }
        return true;
    }
    false
}

#[cfg(test)]
mod known_answers;

#[cfg(test)]
mod tests {
    use super::*;

    fn separated(points: &[[f32; 3]], min_sep2: f32) -> bool {
        (0..points.len()).all(|i| (i + 1..points.len()).all(|j| dist2(&points[i], &points[j]) >= min_sep2))
    }

    /// The rule of docs/design.md §4 as written: draw the whole configuration, then check it.
    fn whole_configuration(s: &Stream, agents: usize, dim: usize, shape: InitShape, sep: f32) -> Option<InitialConfig> {
        for attempt in 0..MAX_INIT_ATTEMPTS {
            let mut c = InitialConfig { positions: vec![[0.0; 3]; agents], goals: vec![[0.0; 3]; agents], ok: true };
            for i in 0..agents {
                let lanes = s.position_lanes(attempt, i as u32);
                match shape {
                    InitShape::Box { lo, hi } => {
                        let g = s.goal_lanes(attempt, i as u32);
                        for d in 0..dim {
                            c.positions[i][d] = lo + (hi - lo) * lanes[d];
                            c.goals[i][d] = lo + (hi - lo) * g[d];
                        }
                    }
                    InitShape::Circle { radius } => {
                        c.positions[i] = sphere_point(lanes, dim, radius);
                        c.goals[i] = c.positions[i].map(|x| -x);
                    }
                }
            }
            let goals_ok = matches!(shape, InitShape::Circle { .. }) || separated(&c.goals, sep * sep);
            if separated(&c.positions, sep * sep) && goals_ok {
                return Some(c);
            }
        }
        None
    }

    /// The swarm preset's radius (docs/design.md §7) at N = 32: one draw succeeds with the
    /// chance it was chosen for (exactly so on the circle; at least so on the sphere, whose
    /// estimate is conservative), and no rollout of 20 000 fails to find its start.
    #[test]
    fn swarm_starts_are_found() {
        const ROLLOUTS: u64 = 20_000;
        for dim in [2, 3] {
            let r = crate::scenario::swarm_radius(32, dim, 1.0) as f32;
            let (mut first, mut failed) = (0u32, 0u32);
            for p in 0..ROLLOUTS {
                let s = Stream::new(5, p);
                let pts: Vec<[f32; 3]> = (0..32).map(|i| sphere_point(s.position_lanes(0, i), dim, r)).collect();
                first += u32::from(separated(&pts, 1.0));
                let mut pos = [[0.0f32; 3]; 32];
                let mut goals = [[0.0f32; 3]; 32];
                failed += u32::from(!sample_initial_into(
                    &s,
                    dim,
                    InitShape::Circle { radius: r },
                    1.0,
                    &mut pos,
                    &mut goals,
                ));
            }
            let rate = f64::from(first) / ROLLOUTS as f64;
            // 0.02 ± 4.5 standard errors (σ ≈ 0.001) on the circle; within [0.02, 0.2] on the sphere.
            let ok = if dim == 2 { (rate - 0.02).abs() < 0.0045 } else { (0.0155..0.2).contains(&rate) };
            assert!(ok, "dim {dim}: one draw succeeds at rate {rate}");
            assert_eq!(failed, 0, "dim {dim}: {failed} of {ROLLOUTS} rollouts found no start");
        }
    }

    /// The sampler's early exit changes nothing: the same attempt, the same coordinates, the
    /// same failures, at the swarm's radii and in a crowded box.
    #[test]
    fn early_exit_is_the_whole_configuration_rule() {
        for (agents, dim) in [(3, 2), (8, 2), (8, 3), (32, 2), (32, 3)] {
            let r = crate::scenario::swarm_radius(agents, dim, 1.0) as f32;
            let side = if dim == 2 { 1.6 * agents as f32 } else { 0.9 * agents as f32 };
            let shapes = [
                InitShape::Circle { radius: r },
                InitShape::Circle { radius: 0.8 * r },
                InitShape::Box { lo: 0.0, hi: side },
            ];
            for (k, shape) in shapes.into_iter().enumerate() {
                let mut failed = 0;
                for p in 0..200 {
                    let s = Stream::new(9, p);
                    let got = sample_initial(&s, agents, dim, shape, 1.0);
                    match whole_configuration(&s, agents, dim, shape, 1.0) {
                        Some(want) => assert_eq!(got, want, "N={agents} dim={dim} {shape:?} rollout {p}"),
                        None => {
                            assert!(!got.ok, "N={agents} dim={dim} {shape:?} rollout {p}");
                            failed += 1;
                        }
                    }
                }
                // The swarm's own radius must give configurations (0.8 R may be impossible).
                assert!(k != 0 || failed < 20, "N={agents} dim={dim} {shape:?}: {failed} of 200 draws failed");
            }
        }
    }

    #[test]
    fn u01_is_in_unit_interval() {
        assert_eq!(u01(0), 0.0);
        assert!(u01(u32::MAX) < 1.0);
        assert_eq!(u01(u32::MAX), 16_777_215.0 / 16_777_216.0);
    }

    #[test]
    fn lane_noise_is_scalar_noise() {
        let idx: [u64; 8] = [0, 1, 2, 3, 1 << 32, (1 << 33) + 5, u64::MAX, 12_345_678_901];
        let lanes = Streams::new(0xDEAD_BEEF_0042, &idx);
        for k in 0..300 {
            let w2 = lanes.noise_all::<3, 2>(k, 0.05);
            let w3 = lanes.noise_all::<3, 3>(k, 0.3);
            let w2_two = lanes.noise_all::<2, 2>(k, 0.05);
            for agent in 0..3 {
                for (l, &p) in idx.iter().enumerate() {
                    let s = Stream::new(0xDEAD_BEEF_0042, p);
                    let (a, b) = (s.noise(k, agent, 2, 0.05), s.noise(k, agent, 3, 0.3));
                    let i = agent as usize;
                    assert_eq!([w2[i][0][l], w2[i][1][l], 0.0], a);
                    assert_eq!([w3[i][0][l], w3[i][1][l], w3[i][2][l]], b);
                    if i < 2 {
                        assert_eq!([w2_two[i][0][l], w2_two[i][1][l], 0.0], a);
                    }
                }
            }
        }
    }

    #[test]
    fn lane_philox_gives_the_known_answers() {
        // Independent values (Random123's vectors), in every lane of a batch of four.
        for (ctr, key, expected) in KAT_VECTORS {
            let r = philox4x32_lanes(10, &[ctr[0]; 4], &[ctr[1]; 4], ctr[2], &[ctr[3]; 4], key);
            for l in 0..4 {
                assert_eq!([r[0][l], r[1][l], r[2][l], r[3][l]], expected, "lane {l}");
            }
        }
    }

    #[test]
    fn noise_is_within_the_ball() {
        let s = Stream::new(7, 11);
        for k in 0..200 {
            for dim in [2, 3] {
                let w = s.noise(k, 1, dim, 0.05);
                let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
                assert!(n <= 0.05 * (1.0 + 1e-6), "‖w‖ = {n}");
            }
        }
    }
}

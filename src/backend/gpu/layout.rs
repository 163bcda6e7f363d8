//! One source of truth for what the WGSL sees: the buffer layouts (mirrored `#[repr(C)]`
//! structs with compile-time size checks; a naga test compares them with the WGSL structs) and
//! the constants, which reach WGSL through a generated header or as `override` constants.

use crate::dynamics::RolloutSummary;
use crate::qp::closed::{CLOSED_FORM_AGENTS, CLOSED_FORM_PAIRS};
use crate::rng::MAX_NOISE_ATTEMPTS;
use crate::scenario::{ClassK, NoiseForm, Nominal, Scenario};
use bytemuck::{Pod, Zeroable};

/// `Summary.flags` bits.
pub const FLAG_VIOLATED: u32 = 1;
pub const FLAG_COLLIDED: u32 = 2;
pub const FLAG_NONFINITE: u32 = 4;
pub const FLAG_INIT_FAILED: u32 = 8;
/// A loop of the kernel ended before its exit: the driver cut it (lavapipe stops every loop of
/// an invocation group after 65535 iterations a dispatch). The summary is wrong, and the
/// backend re-runs the rollout in f64 on the cpu.
pub const FLAG_TRUNCATED: u32 = 32;

/// f32 tolerances of the in-shader QP (the f64 twin uses 1e-12): relative Gram determinant
/// below which an active set counts as singular, and relative round-off allowed on a
/// constraint or a multiplier sign.
pub const QP_SINGULAR_F32: f32 = 1e-5;
pub const QP_FEAS_TOL_F32: f32 = 1e-5;
/// Below this relative determinant an f32 solve gets one step of iterative refinement.
pub const QP_REFINE_BELOW_F32: f32 = 1e-2;

/// Stand-in for ±∞ in the shader (WGSL has no infinity literal); mapped back on readback.
const BIG: f32 = 3.0e38;

/// Mirrors `struct Params` of shaders/step.wgsl (a uniform: 16-byte multiple).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable, PartialEq)]
pub struct GpuParams {
    pub agents: u32,
    pub dim: u32,
    pub steps: u32,
    pub count: u32,
    pub base_lo: u32,
    pub base_hi: u32,
    pub seed_lo: u32,
    pub seed_hi: u32,
    pub nominal: u32,
    pub noise_form: u32,
    pub row_stride: u32,
    /// This dispatch runs steps `step_begin .. step_end` (shaders/step.wgsl).
    pub step_begin: u32,
    pub step_end: u32,
    pub dt: f32,
    pub d_safe2: f32,
    pub w_bar: f32,
    pub psi: f32,
    pub alpha: f32,
    pub eps2: f32,
    pub rho: f32,
    pub kp: f32,
    pub v_max: f32,
    /// A scene's walls' class-K gain a_w (0 without a scene).
    pub wall_alpha: f32,
    pub _pad1: f32,
}
const _: () = assert!(std::mem::size_of::<GpuParams>() == 96);

/// Mirrors `struct Summary` of shaders/step.wgsl in the closed-form kernel: one per rollout. The
/// general kernel's Summary is the same struct with MAX_BARRIERS = B (its barriers: M pairs, then
/// a scene's one-agent barriers): hmin[B], hmax[B], then the fields of [`GpuTail`] (see
/// [`Form::record_words`]).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable, PartialEq)]
pub struct GpuSummary {
    pub hmin: [f32; CLOSED_FORM_PAIRS],
    pub hmax: [f32; CLOSED_FORM_PAIRS],
    pub min_r2: f32,
    pub h0_min: f32,
    pub max_r2: f32,
    pub max_step_change: f32,
    pub min_h: f32,
    pub min_clearance: f32,
    pub solver_failures: u32,
    pub flags: u32,
}
const _: () = assert!(std::mem::size_of::<GpuSummary>() == 56);

/// Mirrors the fields of `struct Summary` after its two barrier arrays, in either kernel. A
/// scene's kernel keeps the least h over every barrier (its collision test: radii differ by
/// pair) and over the obstacles and walls (the clearance); the paper model's leave them at BIG.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable, PartialEq)]
pub struct GpuTail {
    pub min_r2: f32,
    pub h0_min: f32,
    pub max_r2: f32,
    pub max_step_change: f32,
    pub min_h: f32,
    pub min_clearance: f32,
    pub solver_failures: u32,
    pub flags: u32,
}
const _: () = assert!(std::mem::size_of::<GpuTail>() == 32);
const _: () = assert!(std::mem::offset_of!(GpuSummary, min_r2) == 2 * 4 * CLOSED_FORM_PAIRS);
const TAIL_WORDS: usize = std::mem::size_of::<GpuTail>() / 4;

/// What of a scene a general module is built for: the kinds and counts of its barriers and
/// its class-K function. The scene's numbers (radii, centres, walls) are not in the module but
/// in the table before the starts (`scene_table`), so that a sweep over them reuses it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct SceneShape {
    /// Whether the scenario has a scene at all (the paper model's module has none of its code).
    pub on: bool,
    pub obstacles: usize,
    /// Walled axes (two barriers an agent each).
    pub walled_axes: usize,
    pub cubic: bool,
}

impl SceneShape {
    /// The shape of `sc`'s scene (the default, off, for the paper model).
    pub fn of(sc: &Scenario) -> Self {
        if !sc.has_scene() {
            return SceneShape::default();
        }
        SceneShape {
            on: true,
            obstacles: sc.obstacle.len(),
            walled_axes: sc.arena.axes().count(),
            cubic: sc.class_k == ClassK::Cubic,
        }
    }

    /// One-agent barriers an agent has: one per obstacle, two per walled axis.
    pub fn per_agent(self) -> usize {
        self.obstacles + 2 * self.walled_axes
    }
}

/// Which rollout kernel runs a scenario, and the sizes of its records.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Form {
    /// shaders/closed.wgsl: N ≤ 3, pairs only, the QP in closed form; one module for every such
    /// scenario (MAX_AGENTS = MAX_BARRIERS = 3, AGENTS an override).
    Closed,
    /// shaders/general.wgsl: the dual active-set QP, one module per N, n and scene shape.
    General { agents: usize, dim: usize, scene: SceneShape },
}

impl Form {
    /// The kernel for `sc`: the closed form where it applies (every pair constraint, N ≤ 3,
    /// no scene), the general method otherwise.
    pub fn of(sc: &Scenario) -> Self {
        if sc.closed_form() {
            Form::Closed
        } else {
            Form::General { agents: sc.agents, dim: sc.dim, scene: SceneShape::of(sc) }
        }
    }

    /// The general module of the paper model (no scene) for N agents in `dim`.
    #[cfg(test)]
    pub fn general(agents: usize, dim: usize) -> Self {
        Form::General { agents, dim, scene: SceneShape::default() }
    }

    /// The scene the module is built for (off for the closed form).
    pub fn scene(self) -> SceneShape {
        match self {
            Form::Closed => SceneShape::default(),
            Form::General { scene, .. } => scene,
        }
    }

    /// Agent slots of the module's arrays (MAX_AGENTS).
    pub fn agent_slots(self) -> usize {
        match self {
            Form::Closed => CLOSED_FORM_AGENTS,
            Form::General { agents, .. } => agents,
        }
    }

    /// Pair slots of the module's arrays (MAX_PAIRS).
    pub fn pair_slots(self) -> usize {
        match self {
            Form::Closed => CLOSED_FORM_PAIRS,
            Form::General { agents, .. } => crate::scenario::pair_count(agents),
        }
    }

    /// Barrier slots of the module's arrays (MAX_BARRIERS): the pairs, then a scene's one-agent
    /// barriers in report order (`Scenario::barrier_list`).
    pub fn barrier_slots(self) -> usize {
        self.pair_slots() + self.agent_slots() * self.scene().per_agent()
    }

    /// 32-bit words of one rollout's `Summary`: 14 in the closed form, 2B + 8 in the general
    /// kernel (2 000 words at N = 32 without a scene).
    pub fn record_words(self) -> usize {
        2 * self.barrier_slots() + TAIL_WORDS
    }

    /// 32-bit words of a rollout's start (status, x₀, goals: shaders/step.wgsl, `inits`).
    pub fn init_words(self) -> usize {
        1 + 6 * self.agent_slots()
    }

    /// 32-bit words of the scene table before the starts (`scene_table`): four a barrier in a
    /// scene's module, none in the paper model's.
    pub fn table_words(self) -> usize {
        if self.scene().on {
            4 * self.barrier_slots()
        } else {
            0
        }
    }

    /// 32-bit words of a rollout's state between dispatches (status, x_k, the previous h̃, and
    /// in the general kernel its QP's warm start: a length and nN constraints).
    pub fn state_words(self) -> usize {
        let base = 1 + 3 * self.agent_slots() + self.barrier_slots();
        match self {
            Form::Closed => base,
            Form::General { agents, dim, .. } => base + 1 + agents * dim,
        }
    }

    /// The module's source, with 64-bit integer arithmetic where `int64` (a device with
    /// SHADER_INT64).
    pub fn module(self, int64: bool) -> String {
        match self {
            Form::Closed => {
                // The loops that load and store a rollout's state written out here too: a driver
                // that cut one after the step loop's marked exit would leave a state torn.
                let step = unroll_loops(STEP_WGSL, self);
                [&header_for(self), integer_kernels(int64), RNG_WGSL, NOISE_WGSL, QP_CLOSED_WGSL, &step, CLOSED_WGSL]
                    .join("\n")
            }
            Form::General { .. } => {
                let source = [
                    header_for(self).as_str(),
                    integer_kernels(int64),
                    RNG_WGSL,
                    NOISE_GENERAL_WGSL,
                    QP_GENERAL_WGSL,
                    STEP_WGSL,
                    GENERAL_WGSL,
                ]
                .join("\n");
                unroll_loops(&source, self)
            }
        }
    }
}

/// The rollout kernels' specialisation constants (`override`s of shaders/step.wgsl), in the
/// order of `GpuParams::shape`.
pub const SHAPE_OVERRIDES: [&str; 4] = ["AGENTS", "DIM", "NOMINAL", "NOISE_FORM"];

impl GpuParams {
    /// The values of `SHAPE_OVERRIDES` for these parameters.
    pub fn shape(&self) -> [u32; 4] {
        [self.agents, self.dim, self.nominal, self.noise_form]
    }

    /// The parameters of `sc` in f32, for rollouts `base .. base + count`.
    pub fn new(sc: &Scenario, base: u64, count: u32, row_stride: u32) -> Self {
        GpuParams {
            agents: sc.agents as u32,
            dim: sc.dim as u32,
            steps: sc.steps as u32,
            count,
            base_lo: base as u32,
            base_hi: (base >> 32) as u32,
            seed_lo: sc.seed as u32,
            seed_hi: (sc.seed >> 32) as u32,
            nominal: nominal_code(sc.nominal),
            noise_form: noise_code(sc.noise_form),
            row_stride,
            step_begin: 0,
            step_end: 0,
            dt: sc.dt as f32,
            d_safe2: (sc.d_safe * sc.d_safe) as f32,
            w_bar: sc.w_bar as f32,
            psi: sc.psi as f32,
            alpha: sc.alpha as f32,
            eps2: (sc.epsilon * sc.epsilon) as f32,
            rho: if sc.robust_margin { 1.0 } else { 0.0 },
            kp: sc.kp as f32,
            v_max: sc.v_max as f32,
            wall_alpha: if sc.has_scene() { sc.wall_alpha() as f32 } else { 0.0 },
            _pad1: 0.0,
        }
    }
}

/// The scene table the kernel of a scene reads before the starts (`INIT_BASE` words), a row
/// of four f32 a barrier in report order: a pair (0, 0, 0, (r_i + r_j)²); agent i and obstacle
/// o (c_o, (r_i + ρ_o)²); agent i and a wall (n, w) with h = n·x_i + w, n the axis' unit vector
/// (inward), so that its constraint is n·u_i ≥ b. Empty without a scene.
pub fn scene_table(sc: &Scenario) -> Vec<u32> {
    use crate::dynamics::scene::{Geometry, Term};
    if !sc.has_scene() {
        return Vec::new();
    }
    let geometry = Geometry::of(sc);
    let mut out = Vec::with_capacity(4 * sc.barriers());
    for term in geometry.resolved() {
        let row: [f64; 4] = match *term {
            Term::Pair { reach, .. } => [0.0, 0.0, 0.0, reach * reach],
            Term::Obstacle { center, reach, .. } => [center.x, center.y, center.z, reach * reach],
            Term::Wall { k, bound, r, high, .. } => {
                // h = bound − r − x_k (high) or x_k − bound − r: h = n·x + w.
                let mut row = [0.0; 4];
                (row[k], row[3]) = if high { (-1.0, bound - r) } else { (1.0, -(bound + r)) };
                row
            }
        };
        out.extend(row.map(|v| (v as f32).to_bits()));
    }
    out
}

fn widen(v: f32) -> f64 {
    if v >= BIG {
        f64::INFINITY
    } else if v <= -BIG {
        f64::NEG_INFINITY
    } else {
        f64::from(v)
    }
}

/// The backend-independent record of rollout `index` from its `Summary` words
/// (`Form::record_words` of them) in a kernel with `slots` barrier slots, of which the
/// scenario's `pairs` (`Scenario::barriers`) are used.
pub fn decode(words: &[u32], slots: usize, pairs: usize, index: u64) -> RolloutSummary {
    let f = |k: usize| widen(f32::from_bits(words[k]));
    let item = |p: usize| crate::dynamics::PairExtremes { hmin: f(p), hmax: f(slots + p) };
    let tail: GpuTail = bytemuck::pod_read_unaligned(bytemuck::cast_slice(&words[2 * slots..2 * slots + TAIL_WORDS]));
    RolloutSummary {
        index,
        pairs: crate::dynamics::Pairs::from_fn(pairs, item),
        violated: tail.flags & FLAG_VIOLATED != 0,
        collided: tail.flags & FLAG_COLLIDED != 0,
        min_distance: widen(tail.min_r2).sqrt(),
        min_clearance: widen(tail.min_clearance),
        solver_failures: tail.solver_failures,
        nonfinite: tail.flags & FLAG_NONFINITE != 0,
        init_failed: tail.flags & FLAG_INIT_FAILED != 0,
        h0_min: widen(tail.h0_min),
        max_r2: widen(tail.max_r2),
        max_step_change: widen(tail.max_step_change),
        rerun_f64: false,
    }
}

/// The `flags` of a `Summary` record.
pub fn record_flags(record: &[u32]) -> u32 {
    record[record.len() - 1]
}

/// The WGSL codes of the scenario's choices (the `NOMINAL` and `NOISE_FORM` overrides and the
/// params fields of the same names).
pub fn nominal_code(n: Nominal) -> u32 {
    match n {
        Nominal::Goal => 0,
        Nominal::Zero => 1,
    }
}

/// See [`nominal_code`].
pub fn noise_code(n: NoiseForm) -> u32 {
    match n {
        NoiseForm::Velocity => 0,
        NoiseForm::Displacement => 1,
    }
}

/// The shaders' pair order, from the one pair table. For the closed form `pair_i` and `pair_j`,
/// the agents of pair p, two bits an agent packed in a constant (a shift is cheap where an
/// indexed array is not). The general kernel's loops walk the pairs in order from `PAIR_FIRST`
/// with `pair_next` (src/dynamics/mod.rs `next_pair`): a constant table indexed by a loop
/// counter is copied into memory at every lookup by the SPIR-V translation.
fn pair_functions(form: Form) -> String {
    let Form::General { agents, .. } = form else {
        let table = crate::dynamics::pair_table::<CLOSED_FORM_PAIRS>(CLOSED_FORM_AGENTS);
        let pack =
            |f: fn(&(usize, usize)) -> usize| table.iter().enumerate().map(|(p, q)| f(q) << (2 * p)).sum::<usize>();
        return format!(
            "fn pair_i(p: u32) -> u32 {{ return ({}u >> (2u * p)) & 3u; }}\n\
             fn pair_j(p: u32) -> u32 {{ return ({}u >> (2u * p)) & 3u; }}\n",
            pack(|q| q.0),
            pack(|q| q.1)
        );
    };
    let first = crate::dynamics::pair_list(agents)[0];
    let head = format!("const PAIR_FIRST = vec2<u32>({}u, {}u);\n", first.0, first.1);
    let scene = form.scene();
    if !scene.on {
        return head
            + &format!(
                "fn pair_next(ij: vec2<u32>) -> vec2<u32> {{ \
                 return select(vec2<u32>(ij.x, ij.y + 1u), vec2<u32>(ij.x + 1u, ij.x + 2u), ij.y + 1u == {agents}u); }}\n\
                 fn bar_j(ij: vec2<u32>) -> u32 {{ return ij.y; }}\n\
                 fn bar_two(ij: vec2<u32>) -> bool {{ return true; }}\n\
                 fn bar_obstacle(ij: vec2<u32>) -> bool {{ return false; }}\n"
            );
    }
    // A scene's walk goes on past the pairs: barrier (i, j) is pair (i, j) for j < N, agent i
    // and obstacle j − N for N ≤ j < N + O, agent i and wall j − N − O after; the order of
    // `Scenario::barrier_list` (obstacles agent-major, then walls agent-major).
    let (n, o, w) = (agents, scene.obstacles, 2 * scene.walled_axes);
    let first_single = if o > 0 { format!("vec2<u32>(0u, {n}u)") } else { format!("vec2<u32>(0u, {}u)", n + o) };
    head + &format!(
        "fn pair_next(ij: vec2<u32>) -> vec2<u32> {{\n\
         \x20   if (ij.y < {n}u) {{\n\
         \x20       if (ij.y + 1u < {n}u) {{ return vec2<u32>(ij.x, ij.y + 1u); }}\n\
         \x20       if (ij.x + 2u < {n}u) {{ return vec2<u32>(ij.x + 1u, ij.x + 2u); }}\n\
         \x20       return {first_single};\n\
         \x20   }}\n\
         \x20   if (ij.y < {no}u) {{\n\
         \x20       if (ij.y + 1u < {no}u) {{ return vec2<u32>(ij.x, ij.y + 1u); }}\n\
         \x20       if (ij.x + 1u < {n}u) {{ return vec2<u32>(ij.x + 1u, {n}u); }}\n\
         \x20       return vec2<u32>(0u, {no}u);\n\
         \x20   }}\n\
         \x20   if (ij.y + 1u < {now}u) {{ return vec2<u32>(ij.x, ij.y + 1u); }}\n\
         \x20   return vec2<u32>(ij.x + 1u, {no}u);\n\
         }}\n\
         // The agent on the other side of barrier ij: j for a pair, i for an obstacle or a wall.\n\
         fn bar_j(ij: vec2<u32>) -> u32 {{ return select(ij.x, ij.y, ij.y < {n}u); }}\n\
         // Whether barrier ij is a pair (two agents' controls in its constraint).\n\
         fn bar_two(ij: vec2<u32>) -> bool {{ return ij.y < {n}u; }}\n\
         // Whether barrier ij is an obstacle's (else a pair's or a wall's).\n\
         fn bar_obstacle(ij: vec2<u32>) -> bool {{ return ij.y >= {n}u && ij.y < {no}u; }}\n",
        no = n + o,
        now = n + o + w,
    )
}

/// The constants every shader module of the closed form starts with, generated from the Rust
/// ones.
pub fn header() -> String {
    header_for(Form::Closed)
}

/// The header of the module of `form`, with its MAX_AGENTS, MAX_PAIRS, MAX_BARRIERS, what of a
/// scene it has, and its record offsets.
pub fn header_for(form: Form) -> String {
    use crate::qp::dual::Real;
    use crate::rng::{BALL_RADIUS2, M0, M1, TAG_NOISE, W0, W1};
    let code = |c: u32| format!("{c}u");
    let (max_agents, max_pairs, max_barriers) = (form.agent_slots(), form.pair_slots(), form.barrier_slots());
    let (scene, cubic) = (form.scene().on, form.scene().cubic);
    format!(
        "// Generated by psicert (src/backend/gpu/layout.rs): do not edit.\n\
         const PHILOX_M0: u32 = {M0:#x}u;\n\
         const PHILOX_M1: u32 = {M1:#x}u;\n\
         const PHILOX_W0: u32 = {W0:#x}u;\n\
         const PHILOX_W1: u32 = {W1:#x}u;\n\
         const TAG_NOISE: u32 = {TAG_NOISE:#x}u;\n\
         const BALL_RADIUS2_F32: f32 = {BALL_RADIUS2}.0;\n\
         const BALL_RADIUS2_HI: u32 = {}u;\n\
         const BALL_RADIUS2_LO: u32 = {}u;\n\
         const BIG: f32 = {BIG:e};\n\
         const NOMINAL_GOAL: u32 = {};\n\
         const NOISE_VELOCITY: u32 = {};\n\
         {}\
         const MAX_AGENTS: u32 = {max_agents}u;\n\
         const MAX_PAIRS: u32 = {max_pairs}u;\n\
         const MAX_BARRIERS: u32 = {max_barriers}u;\n\
         const SCENE: bool = {scene};\n\
         const CUBIC: bool = {cubic};\n\
         const MAX_NOISE_ATTEMPTS: u32 = {MAX_NOISE_ATTEMPTS}u;\n\
         const FLAG_VIOLATED: u32 = {FLAG_VIOLATED}u;\n\
         const FLAG_COLLIDED: u32 = {FLAG_COLLIDED}u;\n\
         const FLAG_NONFINITE: u32 = {FLAG_NONFINITE}u;\n\
         const FLAG_INIT_FAILED: u32 = {FLAG_INIT_FAILED}u;\n\
         const FLAG_TRUNCATED: u32 = {FLAG_TRUNCATED}u;\n\
         const QP_SINGULAR: f32 = {QP_SINGULAR_F32:e};\n\
         const QP_FEAS_TOL: f32 = {QP_FEAS_TOL_F32:e};\n\
         const QP_REFINE_BELOW: f32 = {QP_REFINE_BELOW_F32:e};\n\
         const QP_GENERAL_TOL: f32 = {:e};\n\
         const QP_DUAL_VIOLATED: f32 = {:e};\n\
         const QP_DUAL_DEPENDENT: f32 = {:e};\n\
         const QP_DUAL_WARM_KEPT: f32 = {:e};\n\
         {}\
         override WORKGROUP_SIZE: u32;\n",
        BALL_RADIUS2 >> 32,
        BALL_RADIUS2 & 0xFFFF_FFFF,
        code(nominal_code(Nominal::Goal)),
        code(noise_code(NoiseForm::Velocity)),
        pair_functions(form),
        <f32 as Real>::KKT_TOLERANCE,
        <f32 as Real>::VIOLATED,
        <f32 as Real>::DEPENDENT,
        <f32 as Real>::WARM_KEPT,
        record_offsets(form),
    )
}

/// The sizes and offsets of a module's start and state records.
fn record_offsets(form: Form) -> String {
    let (n, m) = (form.agent_slots(), form.barrier_slots());
    let mut out = format!(
        "const INIT_BASE: u32 = {}u;\n\
         const INIT_WORDS: u32 = {}u;\n\
         const STATE_WORDS: u32 = {}u;\n\
         const STATE_X: u32 = 1u;\n\
         const STATE_PREV: u32 = {}u;\n",
        form.table_words(),
        form.init_words(),
        form.state_words(),
        1 + 3 * n,
    );
    if let Form::General { agents, dim, .. } = form {
        out.push_str(&format!("const STATE_WARM: u32 = {}u;\nconst QP_NV: u32 = {}u;\n", 1 + 3 * n + m, agents * dim));
    }
    out
}

pub const INT32_WGSL: &str = include_str!("../../../shaders/int32.wgsl");
pub const INT64_WGSL: &str = include_str!("../../../shaders/int64.wgsl");
pub const RNG_WGSL: &str = include_str!("../../../shaders/rng.wgsl");
pub const NOISE_WGSL: &str = include_str!("../../../shaders/noise.wgsl");
pub const NOISE_GENERAL_WGSL: &str = include_str!("../../../shaders/noise_general.wgsl");
pub const QP_CLOSED_WGSL: &str = include_str!("../../../shaders/qp_closed.wgsl");
pub const QP_GENERAL_WGSL: &str = include_str!("../../../shaders/qp_general.wgsl");
#[cfg(test)]
pub const QP_GENERAL_CHECK_WGSL: &str = include_str!("../../../shaders/qp_general_check.wgsl");
pub const STEP_WGSL: &str = include_str!("../../../shaders/step.wgsl");
pub const CLOSED_WGSL: &str = include_str!("../../../shaders/closed.wgsl");
pub const GENERAL_WGSL: &str = include_str!("../../../shaders/general.wgsl");
pub const CHECKS_WGSL: &str = include_str!("../../../shaders/checks.wgsl");

#[cfg(test)]
/// The general module of `agents` agents in `dim` with the test entry point over its QP
/// (shaders/qp_general_check.wgsl).
pub fn general_check_module(form: Form, int64: bool) -> String {
    form.module(int64) + "\n" + &unroll_loops(QP_GENERAL_CHECK_WGSL, form)
}

/// Every loop `for (var v = 0u; v < B; v = v + 1u) { … }` of `source` whose bound B is
/// MAX_BARRIERS, MAX_PAIRS, MAX_AGENTS (of `form`) or a literal, written out as one block `{ let v = ku; … }` for each k (inner loops
/// first). lavapipe keeps every array indexed at run time in per-lane scratch memory, each access
/// a loop over the lanes, and counts every loop iteration against its limit a dispatch; with the
/// indices constant the arrays become registers (docs/design.md §9).
pub(super) fn unroll_loops(source: &str, form: Form) -> String {
    // Without the comments (line comments only in shaders/), whose braces would count.
    let code: Vec<&str> = source.lines().map(|l| l.find("//").map_or(l, |c| &l[..c])).collect();
    unroll_in(&code.join("\n"), form)
}

fn unroll_in(source: &str, form: Form) -> String {
    let mut out = String::with_capacity(source.len());
    let mut rest = source;
    while let Some(at) = rest.find("for (var ") {
        let head = &rest[at..];
        let var: String = head["for (var ".len()..].chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        let Some((len, n)) = loop_bound(head, &var, form) else {
            out.push_str(&rest[..at + 1]);
            rest = &rest[at + 1..];
            continue;
        };
        // The body: up to the brace that closes the loop's.
        let body_start = at + len;
        let mut depth = 1;
        let end = rest[body_start..]
            .char_indices()
            .find(|&(_, ch)| {
                depth += i32::from(ch == '{') - i32::from(ch == '}');
                depth == 0
            })
            .map(|(k, _)| body_start + k)
            .expect("a loop of the shaders closes its brace");
        let body = unroll_in(&rest[body_start..end], form);
        // Written out, a `break` or `continue` would leave the loop around the copies instead.
        assert!(
            !body.contains("break") && !body.contains("continue"),
            "a loop over {var} that the general module writes out has a break or continue"
        );
        out.push_str(&rest[..at]);
        for k in 0..n {
            out.push_str(&format!("{{ let {var} = {k}u;{body}}}\n"));
        }
        rest = &rest[end + 1..];
    }
    out.push_str(rest);
    out
}

/// The length of the loop header at the start of `head` over `var` and its trip count, where the
/// loop is one that `unroll_loops` writes out.
fn loop_bound(head: &str, var: &str, form: Form) -> Option<(usize, usize)> {
    let start = format!("for (var {var} = 0u; {var} < ");
    let tail = head.strip_prefix(&start)?;
    let bound: String = tail.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
    let n = match bound.as_str() {
        "MAX_BARRIERS" => form.barrier_slots(),
        "MAX_PAIRS" => form.pair_slots(),
        "MAX_AGENTS" => form.agent_slots(),
        literal => literal.strip_suffix('u')?.parse().ok()?,
    };
    let header = format!("{start}{bound}; {var} = {var} + 1u) {{");
    head.starts_with(&header).then_some((header.len(), n))
}

/// Philox and the exact ball test, with or without 64-bit integers.
fn integer_kernels(int64: bool) -> &'static str {
    if int64 {
        INT64_WGSL
    } else {
        INT32_WGSL
    }
}

/// Test entry points (`philox_kat`, `qp_batch`, `ball_check`) over the same rng and QP code.
#[cfg(test)]
pub fn checks_module() -> String {
    checks_module_for(false)
}

/// The test entry points with the integer kernels `rollout_module_for(int64)` uses.
pub fn checks_module_for(int64: bool) -> String {
    [header().as_str(), integer_kernels(int64), RNG_WGSL, NOISE_WGSL, QP_CLOSED_WGSL, CHECKS_WGSL].join("\n")
}

/// Mirrors `struct KatCase` of shaders/checks.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable, PartialEq)]
pub struct GpuKatCase {
    pub ctr: [u32; 4],
    pub key: [u32; 2],
    pub _pad: [u32; 2],
}
const _: () = assert!(std::mem::size_of::<GpuKatCase>() == 32);

/// Mirrors `struct QpCase` of shaders/checks.wgsl (vectors padded to vec4).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable, PartialEq)]
pub struct GpuQpCase {
    pub n: u32,
    pub m: u32,
    pub _pad: [u32; 2],
    pub unom: [[f32; 4]; CLOSED_FORM_AGENTS],
    pub c: [[f32; 4]; CLOSED_FORM_PAIRS],
    pub b: [f32; 4],
}
const _: () = assert!(std::mem::size_of::<GpuQpCase>() == 128);

/// Mirrors `struct QpAnswer` of shaders/checks.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable, PartialEq)]
pub struct GpuQpAnswer {
    pub u: [[f32; 4]; CLOSED_FORM_AGENTS],
    pub ok: u32,
    pub _pad: [u32; 3],
}
const _: () = assert!(std::mem::size_of::<GpuQpAnswer>() == 64);

//! Every parameter of a run (docs/design.md §8), its default, its allowed range, and `validate()`;
//! `keys` declares the keys, `scene` the world beyond the paper's model (§13).
//!
//! One flat set of keys (and, for a scene, its tables) serves the TOML file, `--set key=value`,
//! and the config recorded in every output, so a certificate can be re-run from the config it
//! carries.

mod keys;
mod scene;

pub use keys::{Key, KEYS, SCENE_KEYS};
pub use scene::{AgentSpec, Arena, Barrier, Obstacle, AXIS_NAMES};

use keys::allowed;
use serde::{Serialize, Serializer};
use std::fmt;
use std::path::Path;

/// A rejected configuration: the message names the key, the value, and what is allowed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScenarioError {
    /// A key that is not one of `KEYS`.
    #[error("unknown key `{key}`; known keys: {known}")]
    UnknownKey {
        /// The key.
        key: String,
        /// Every known key.
        known: String,
    },
    /// A `[sweep]` table where no sweep reads it.
    #[error("the [sweep] table (the axes of a grid) is read by `psicert sweep` only")]
    SweepTable,
    /// A value outside its range.
    #[error("{key} = {value}: must be {allowed}")]
    OutOfRange {
        /// The key.
        key: String,
        /// The value as given.
        value: String,
        /// What is allowed.
        allowed: String,
    },
    /// A value of the wrong type.
    #[error("{key} = {value}: expected {expected}")]
    Type {
        /// The key.
        key: String,
        /// The value as given.
        value: String,
        /// The type expected.
        expected: String,
    },
    /// A preset name that does not exist.
    #[error("unknown preset `{0}`; presets: paper, crossing, swarm, robotarium")]
    UnknownPreset(String),
    /// A config file that cannot be read or parsed.
    #[error("config file {path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// An assignment (`key=value`) without `=`.
    #[error("{0}: expected key=value")]
    Assignment(String),
    /// Starts the sampler fails to draw for more than `score::MAX_INIT_FAILED_SHARE` of a batch
    /// (found while running: the configuration is possible, but rarely drawn).
    #[error(
        "init failed in {failed} of {rollouts} rollouts of one batch, more than {percent}%: the sampler found \
         no start with every pair min_separation = {separation} apart within its 1000 attempts; a smaller \
         min_separation, a larger {room} or fewer agents"
    )]
    Starts {
        /// Rollouts whose starts could not be drawn.
        failed: u64,
        /// Rollouts of the batch.
        rollouts: u64,
        /// The share allowed, in percent.
        percent: f64,
        /// min_separation.
        separation: Num,
        /// What holds the starts: the box or the radius.
        room: &'static str,
    },
}

/// A value given as text that does not parse (a flag's argument, an environment variable); the
/// message names it and the form expected.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{0}")]
pub struct ParseError(pub String);

/// How the disturbance enters the discrete dynamics (docs/design.md §1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseForm {
    /// x ← x + Δt (u + w): faithful to ẋ = u + w and to Theorem 2.
    Velocity,
    /// x ← x + Δt u + w.
    Displacement,
}

/// The nominal controller the safety filter corrects (docs/design.md §2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Nominal {
    /// u_nom,i = sat_vmax(k_p (g_i − x_i)).
    Goal,
    /// u_nom = 0: the paper's "minimises the instantaneous control effort".
    Zero,
}

/// How starts and goals are drawn (docs/design.md §3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Init {
    /// Uniform in a box; goals drawn likewise.
    Box,
    /// On a circle (sphere for n = 3); goals antipodal.
    Circle,
    /// Each agent's start and goal from the scene's `[[agent]]` list (a start moved by the
    /// jitter, if any).
    Listed,
    /// Uniform in the arena less each agent's radius (box_lo..box_hi on an axis without walls);
    /// goals likewise.
    Arena,
}

/// The class-K function α of the barrier constraints.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ClassK {
    /// α(s) = a s (the paper's).
    #[default]
    Linear,
    /// α(s) = a s³ (the Robotarium's barrier certificates).
    Cubic,
}

/// Which per-rollout outcome is the Bernoulli event X_p (docs/design.md §5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Event {
    /// X = 1\[Z < θ\], the paper's margin-aware event.
    Margin,
    /// X = 1[some h̃ < 0].
    Violation,
    /// X = 1[some ‖x_i − x_j‖ < d_s].
    Collision,
}

/// The per-pair normaliser H_ij of Z_p (docs/design.md §5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Normalizer {
    /// Max of hmax_ij over an independent calibration batch: keeps the X_p i.i.d.
    Calibrated,
    /// The paper's literal choice: max over the group's own rollouts.
    Group,
    /// The rollout's own hmax_ij.
    Rollout,
    /// A fixed value for every pair.
    Fixed(f64),
}

impl Serialize for Normalizer {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Normalizer::Calibrated => s.serialize_str("calibrated"),
            Normalizer::Group => s.serialize_str("group"),
            Normalizer::Rollout => s.serialize_str("rollout"),
            Normalizer::Fixed(v) => s.serialize_f64(*v),
        }
    }
}

impl fmt::Display for Normalizer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Normalizer::Calibrated => f.write_str("calibrated"),
            Normalizer::Group => f.write_str("group"),
            Normalizer::Rollout => f.write_str("rollout"),
            Normalizer::Fixed(v) => write!(f, "{}", Num(*v)),
        }
    }
}

/// A number as a message shows it: as given inside [1e-4, 1e6) (and 0), in scientific form
/// outside, where `{}` would print 1e-300 with 300 digits. Round-trips either way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Num(pub f64);

impl Num {
    /// `x` rounded up to four significant digits: a least value as a message states it.
    pub(crate) fn up(x: f64) -> Num {
        if !x.is_finite() || x <= 0.0 {
            return Num(x);
        }
        let m = 10f64.powi(3 - x.log10().floor() as i32);
        Num((x * m).ceil() / m)
    }
}

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.0;
        if v == 0.0 || !v.is_finite() || (1e-4..1e6).contains(&v.abs()) {
            write!(f, "{v}")
        } else {
            write!(f, "{v:e}")
        }
    }
}

/// The most agents a scenario may have (every pair a constraint: 496 pairs at 32).
pub const MAX_AGENTS: usize = 32;

/// The pairs of `agents` agents, N(N−1)/2: the one formula every count of pairs reads.
pub(crate) const fn pair_count(agents: usize) -> usize {
    agents * agents.saturating_sub(1) / 2
}

/// The pair after (i, j) in docs/design.md §8 order: (0,1), (0,2), …, (0,N−1), (1,2), …
pub(crate) const fn next_pair((i, j): (usize, usize), agents: usize) -> (usize, usize) {
    if j + 1 < agents {
        (i, j + 1)
    } else {
        (i + 1, i + 2)
    }
}

/// The pairs (i, j), i < j, in docs/design.md §8 order: the one pair list (barriers, the lane
/// loop's pairs through `dynamics::pair_table`, the shaders' tables, the CSV columns).
pub(crate) fn pair_list(agents: usize) -> Vec<(usize, usize)> {
    std::iter::successors(Some((0, 1)), |&p| Some(next_pair(p, agents))).take(pair_count(agents)).collect()
}

/// N of the `swarm` preset.
pub(crate) const SWARM_AGENTS: usize = 8;

/// The chance q that one draw of the swarm's starts is valid: a start costs 1/q = 50 draws on
/// average, and all of the sampler's `MAX_INIT_ATTEMPTS` = 1000 fail with probability
/// (1 − q)^1000 ≈ 2·10⁻⁹. (q = 0.007 would still keep failures under 10⁻³ at a ~15% smaller
/// radius, for three times the draws.)
const SWARM_DRAW_SUCCESS: f64 = 0.02;

/// The least radius at which N uniform points on a circle (dim 2) or sphere (dim 3) are all
/// `sep` apart with probability ≥ `SWARM_DRAW_SUCCESS` (docs/design.md §7). On the circle the
/// chance is exact: N uniform points have every gap ≥ a with probability (1 − N a / 2πR)^(N−1),
/// a = 2R asin(sep / 2R) the arc of a chord `sep`. On the sphere it is the Poisson estimate
/// exp(−M sep² / 4R²), M = N(N−1)/2 pairs, each close with probability sep²/4R² (the cap's
/// share of the sphere), raised by 10% for the dependence it ignores.
pub fn swarm_radius(agents: usize, dim: usize, sep: f64) -> f64 {
    let n = agents as f64;
    let ln_q = SWARM_DRAW_SUCCESS.ln();
    if dim == 3 {
        let pairs = n * (n - 1.0) / 2.0;
        return 1.1 * sep * (pairs / (4.0 * -ln_q)).sqrt().max(0.5);
    }
    let success = |r: f64| {
        let arc = 2.0 * r * (sep / (2.0 * r)).min(1.0).asin();
        let free = 1.0 - n * arc / (std::f64::consts::TAU * r);
        if free <= 0.0 {
            f64::NEG_INFINITY
        } else {
            (n - 1.0) * free.ln()
        }
    };
    // Bisection: the chance grows with R.
    let (mut lo, mut hi) = (sep / 2.0, sep * n * n);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if success(mid) >= ln_q {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}

/// Side of the `paper` preset's box: the mean distance of two uniform points in a square of side
/// L is ≈ 0.5214 L, so L = 13.4 puts the 2-agent mean minimum distance near the paper's ≈ 7
/// (Table II); with `nominal = "zero"` the agents barely move, so the minimum distance is close to
/// the initial one.
pub(crate) const PAPER_BOX_SIDE: f64 = 13.4;

/// A complete, validated-on-demand parameter set. Field names are the config keys.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scenario {
    /// N, the number of agents.
    pub agents: usize,
    /// n, the dimension of each agent's state.
    pub dim: usize,
    /// K, the horizon in steps.
    pub steps: usize,
    /// Δt.
    pub dt: f64,
    /// d_s in h = ‖x_i − x_j‖² − d_s².
    pub d_safe: f64,
    /// w̄, the disturbance bound.
    pub w_bar: f64,
    /// Where the disturbance enters the step.
    pub noise_form: NoiseForm,
    /// ψ, the weight of the propagation term.
    pub psi: f64,
    /// a, the slope of α(s) = a s.
    pub alpha: f64,
    /// ε of A_ij.
    pub epsilon: f64,
    /// Whether γ_ij = 4 w̄ r enters the constraint.
    pub robust_margin: bool,
    /// The nominal controller.
    pub nominal: Nominal,
    /// k_p of the goal controller.
    pub kp: f64,
    /// Saturation norm of the goal controller.
    pub v_max: f64,
    /// How starts and goals are drawn.
    pub init: Init,
    /// Lower corner of the box.
    pub box_lo: f64,
    /// Upper corner of the box.
    pub box_hi: f64,
    /// R of the circle or sphere.
    pub radius: f64,
    /// Least distance between any two starts (and box goals).
    pub min_separation: f64,
    /// The Philox key.
    pub seed: u64,
    /// G, the number of groups.
    pub groups: usize,
    /// P, rollouts per group.
    pub per_group: usize,
    /// θ of the margin event Z < θ.
    pub theta: f64,
    /// δ of every bound.
    pub delta: f64,
    /// Which outcome is X_p.
    pub event: Event,
    /// The normaliser H_ij of Z_p.
    pub normalizer: Normalizer,
    /// Size of the calibration batch.
    pub calibration_rollouts: usize,
    /// P_ref, size of the reference batch.
    pub reference_rollouts: usize,
    /// α(s) = a s or a s³ (the scene; linear unless set).
    #[serde(skip_serializing_if = "is_default")]
    pub class_k: ClassK,
    /// a_w, the walls' class-K gain (a unless set).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wall_gain: Option<f64>,
    /// s, the radius of the ball a listed start is moved within.
    #[serde(skip_serializing_if = "is_default")]
    pub jitter: f64,
    /// The arena's walls per axis.
    #[serde(skip_serializing_if = "Arena::is_empty")]
    pub arena: Arena,
    /// The listed agents (`init = "listed"`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub agent: Vec<AgentSpec>,
    /// The static ball obstacles.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub obstacle: Vec<Obstacle>,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

impl Default for Scenario {
    /// The defaults are the `paper` preset.
    fn default() -> Self {
        Scenario {
            agents: 2,
            dim: 2,
            steps: 50,
            dt: 0.1,
            d_safe: 1.0,
            w_bar: 0.03,
            noise_form: NoiseForm::Velocity,
            psi: 1.0,
            alpha: 1.0,
            epsilon: 1e-3,
            robust_margin: true,
            nominal: Nominal::Zero,
            kp: 1.0,
            v_max: 1.0,
            init: Init::Box,
            box_lo: 0.0,
            box_hi: PAPER_BOX_SIDE,
            radius: 2.0,
            min_separation: 1.0,
            seed: 1,
            groups: 100,
            per_group: 50,
            theta: 0.1,
            delta: 0.1,
            event: Event::Margin,
            normalizer: Normalizer::Calibrated,
            calibration_rollouts: 10_000,
            reference_rollouts: 100_000,
            class_k: ClassK::Linear,
            wall_gain: None,
            jitter: 0.0,
            arena: Arena::default(),
            agent: Vec::new(),
            obstacle: Vec::new(),
        }
    }
}

/// The TOML table of a config file, with the file's own errors (line, column, a key set twice).
pub fn read_config(path: &Path) -> Result<toml::Table, ScenarioError> {
    let file_err = |message: String| ScenarioError::File { path: path.display().to_string(), message };
    let text = std::fs::read_to_string(path).map_err(|e| file_err(e.to_string()))?;
    // The full message: line, column, the line itself, and what is wrong (a duplicate key
    // is named there too).
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let mut m = e.to_string().trim_end().to_string();
        if let Some(key) = e.span().and_then(|r| text.get(r)).filter(|_| e.message().starts_with("duplicate key")) {
            m.push_str(&format!(": `{key}` is set twice"));
        }
        file_err(m)
    })?;
    // A literal that underflows reads as 0.0, which TOML does not flag: found in the text.
    for (n, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        let Some((key, value)) = line.split_once('=') else { continue };
        let items = value.trim().trim_start_matches('[').trim_end_matches(']').split(',');
        if let Some(bad) = items.map(str::trim).find(|v| underflows(v)) {
            return Err(file_err(format!("line {}: {}", n + 1, underflow_err(key.trim(), bad))));
        }
    }
    Ok(table)
}

/// Whether a number literal is non-zero as written but 0 as an f64 (`1e-400`): such a value
/// would read as 0, which the user never wrote.
fn underflows(literal: &str) -> bool {
    let t = literal.trim().trim_start_matches(['+', '-']).replace('_', "");
    let mantissa = t.split(['e', 'E']).next().unwrap_or("");
    let nonzero = mantissa.bytes().any(|b| (b'1'..=b'9').contains(&b));
    nonzero && mantissa.bytes().all(|b| b.is_ascii_digit() || b == b'.') && t.parse::<f64>() == Ok(0.0)
}

/// The error for a value that underflows f64.
fn underflow_err(key: &str, literal: &str) -> ScenarioError {
    ScenarioError::OutOfRange {
        key: key.into(),
        value: literal.trim().into(),
        allowed: format!(
            "{} (the value underflows f64, whose smallest positive number is {:e})",
            allowed(key),
            f64::from_bits(1)
        ),
    }
}

/// Parses the right-hand side of `--set key=value`: a TOML value if it is one, else a bare string
/// (so `--set nominal=goal` works without quotes).
pub fn parse_cli_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match doc.parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(raw.into())),
        Err(_) => toml::Value::String(raw.into()),
    }
}

impl Scenario {
    /// A built-in preset (docs/design.md §7 and the README): `paper`, `crossing` or `swarm`.
    pub fn preset(name: &str) -> Result<Self, ScenarioError> {
        match name {
            "paper" => Ok(Scenario::default()),
            // Agents start on a circle and must reach the antipode: every path crosses the
            // centre, so the CBF is active and ψ changes the outcome. H ≈ 15 (the h of two
            // antipodal starts), so θ = 0.1 would flag every rollout (r < 1.58 is reached by
            // all); θ = 0.01 (r < 1.07) separates the close calls.
            "crossing" => {
                Ok(Scenario { nominal: Nominal::Goal, init: Init::Circle, theta: 0.01, ..Scenario::default() })
            }
            "swarm" => Ok(Scenario { agents: SWARM_AGENTS, ..Scenario::default() }.swarm()),
            "robotarium" => Ok(Scenario::robotarium()),
            other => Err(ScenarioError::UnknownPreset(other.into())),
        }
    }

    /// The `robotarium` preset (docs/design.md §13): the testbed's arena and barrier
    /// certificates — ψ = 0, no disturbance margin, cubic class-K with gain 100 for pairs and 40
    /// for the walls, safety distance 0.17 m between centres (radius 0.085 m a robot, the walls
    /// that far inside the edges), inputs saturated at 0.15 m/s before the filter — under a
    /// velocity disturbance of at most 0.01 m/s, ten robots driven from random starts to random
    /// goals over 300 steps of 0.033 s (the testbed's control period, 10 s).
    fn robotarium() -> Scenario {
        Scenario {
            agents: 10,
            steps: 300,
            dt: 0.033,
            d_safe: 0.17,
            w_bar: 0.01,
            psi: 0.0,
            alpha: 100.0,
            robust_margin: false,
            nominal: Nominal::Goal,
            kp: 1.0,
            v_max: 0.15,
            init: Init::Arena,
            min_separation: 0.2,
            event: Event::Collision,
            class_k: ClassK::Cubic,
            wall_gain: Some(40.0),
            arena: Arena { x: Some([-1.6, 1.6]), y: Some([-1.0, 1.0]), z: None },
            ..Scenario::default()
        }
    }

    /// The preset `name` with `edit` (a config file, `--set`s) applied over it. The swarm's
    /// geometry follows the edited agents, dim, min_separation, steps and dt: the preset is
    /// rebuilt for them and `edit` applied again, so a key the user sets always wins.
    pub fn preset_edited(
        name: &str,
        edit: &mut dyn FnMut(&mut Scenario) -> Result<(), ScenarioError>,
    ) -> Result<Self, ScenarioError> {
        let mut sc = Scenario::preset(name)?;
        edit(&mut sc)?;
        if name == "swarm" {
            sc = sc.swarm();
            edit(&mut sc)?;
        }
        Ok(sc)
    }

    /// The `swarm` preset for this scenario's agents, dim, min_separation, steps and dt (the
    /// circle swap of docs/design.md §7): starts uniform on a circle (a sphere for dim 3) of the
    /// radius `swarm_radius` gives, goals the antipodes, the goal controller at
    /// v_max = 2.5 R / (K Δt) — a straight crossing takes 80% of the horizon — and the
    /// collision event: with many pairs some pair always passes close, so the margin event of
    /// the crossing preset (θ = 0.01) flags nearly every rollout, while "no two agents closer
    /// than d_s" is the question a swarm is certified for.
    pub fn swarm(&self) -> Scenario {
        // Never below the crossing preset's R = 2 d: with few agents the swarm is that preset.
        let radius = swarm_radius(self.agents, self.dim, self.min_separation).max(2.0 * self.min_separation);
        Scenario {
            agents: self.agents,
            dim: self.dim,
            min_separation: self.min_separation,
            steps: self.steps,
            dt: self.dt,
            nominal: Nominal::Goal,
            init: Init::Circle,
            radius,
            v_max: 2.5 * radius / (self.steps as f64 * self.dt),
            theta: 0.01,
            event: Event::Collision,
            ..Scenario::default()
        }
    }

    /// Applies every key of a TOML table (a config file).
    pub fn apply_table(&mut self, table: &toml::Table) -> Result<(), ScenarioError> {
        if table.contains_key("sweep") {
            return Err(ScenarioError::SweepTable);
        }
        for (k, v) in table {
            if keys::TABLES.contains(&k.as_str()) {
                self.set_table(k, v)?;
            } else {
                self.set(k, v)?;
            }
        }
        Ok(())
    }

    /// Applies a config file on top of `self`.
    pub fn apply_file(&mut self, path: &Path) -> Result<(), ScenarioError> {
        self.apply_table(&read_config(path)?)
    }

    /// Applies `key=value` (the `--set` syntax).
    pub fn apply_assignment(&mut self, assignment: &str) -> Result<(), ScenarioError> {
        let (k, v) = assignment.split_once('=').ok_or_else(|| ScenarioError::Assignment(assignment.into()))?;
        if underflows(v) {
            return Err(underflow_err(k.trim(), v));
        }
        self.set(k.trim(), &parse_cli_value(v.trim()))
    }

    /// Number of agent pairs, N(N−1)/2.
    pub fn pairs(&self) -> usize {
        pair_count(self.agents)
    }

    /// Whether every step's QP has the closed form (every constraint a pair, N ≤ 3): the one
    /// rule by which each backend picks the closed form, and the dual method otherwise.
    pub fn closed_form(&self) -> bool {
        self.agents <= crate::qp::closed::CLOSED_FORM_AGENTS && !self.has_scene()
    }

    /// The scenario, validated: what the backends and the runs take.
    pub fn valid(self) -> Result<ValidScenario, ScenarioError> {
        ValidScenario::try_from(self)
    }

    /// Checks every key against its allowed range (`KEYS`), then the scenario as a whole: the
    /// f32 sampler's range, room for the starts, a held batch's memory.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.check_keys()?;
        self.check_scene()?;
        self.check_sampled_range()?;
        self.check_starts_fit()?;
        self.check_held()
    }

    /// Bytes one rollout's record takes while its batch is scored: the record and, beyond three
    /// pairs, its pairs on the heap.
    pub(crate) fn record_bytes(&self) -> u64 {
        let pairs = self.pairs() as u64;
        let heap = if pairs > INLINE_PAIRS as u64 { pairs * PAIR_BYTES } else { 0 };
        RECORD_BYTES + heap
    }

    /// The most rollouts of one batch that is held whole to be scored (a group; the reference
    /// batch under the group normaliser; Table II's rollouts): `HELD_BYTES` of records.
    pub fn most_held(&self) -> u64 {
        HELD_BYTES / self.record_bytes()
    }

    /// Refuses batches that are held whole beyond `most_held`, naming the key and the limit.
    fn check_held(&self) -> Result<(), ScenarioError> {
        let most = self.most_held();
        let mut held = vec![("per_group", self.per_group as u64)];
        if self.normalizer == Normalizer::Group {
            held.push(("reference_rollouts", self.reference_rollouts as u64));
        }
        for (key, n) in held {
            if n > most {
                return Err(ScenarioError::OutOfRange {
                    key: key.into(),
                    value: n.to_string(),
                    allowed: format!(
                        "at most {most} at N = {}: a batch scored together is held in memory ({} bytes a rollout, \
                         {} GiB in all); use more groups of fewer rollouts, psicert certify, or another normalizer",
                        self.agents,
                        self.record_bytes(),
                        HELD_BYTES >> 30
                    ),
                });
            }
        }
        Ok(())
    }

    /// The starts, goals and noise are drawn in f32 on every backend (docs/design.md §4): the keys
    /// they are drawn from must keep their squares (the sampler's distance test) inside f32's
    /// normal range, with room to spare.
    fn check_sampled_range(&self) -> Result<(), ScenarioError> {
        let (lo, hi) = F32_SAMPLED_RANGE;
        let mut keys = vec![("min_separation", self.min_separation), ("w_bar", self.w_bar)];
        match self.init {
            Init::Box => keys.extend([("box_lo", self.box_lo), ("box_hi", self.box_hi)]),
            Init::Circle => keys.push(("radius", self.radius)),
            Init::Listed => keys.push(("jitter", self.jitter)),
            Init::Arena => keys.extend([("box_lo", self.box_lo), ("box_hi", self.box_hi)]),
        }
        for (key, v) in keys {
            // A coordinate may be 0 or tiny; a length (a separation, the noise, a radius) is a
            // scale, and one below the range would vanish in f32.
            let scale = !matches!(key, "box_lo" | "box_hi");
            if v.abs() > hi || (scale && v != 0.0 && v.abs() < lo) {
                return Err(ScenarioError::OutOfRange {
                    key: key.into(),
                    value: Num(v).to_string(),
                    allowed: format!(
                        "{}{} in magnitude: starts, goals and noise are drawn in f32 on every backend",
                        if scale { format!("0 or {} to ", Num(lo)) } else { "at most ".into() },
                        Num(hi)
                    ),
                });
            }
        }
        Ok(())
    }

    /// Refuses, before any work, starts that cannot exist: N points every pair at least
    /// `min_separation` = s apart (and N box goals likewise) in the box, or on the circle or
    /// sphere (docs/design.md §3). Each test is a necessary condition, exact or proven: on the
    /// circle N ≤ π / asin(s/2R) (equal spacing attains it); on the sphere the caps of angular
    /// radius asin(s/2R) are disjoint, so N(1 − cos)/2 ≤ 1; in the square Oler's inequality
    /// N ≤ (2/√3)(L/s)² + 2L/s + 1; in the cube the balls of radius s/2 lie disjoint in the cube
    /// grown by s/2, so N (π/6) s³ ≤ (L + s)³, and s ≤ L√3. Each is taken with a relative slack of
    /// 1e-9, so that round-off never refuses a possible configuration; a possible one the sampler
    /// still cannot draw is caught by the share of failed inits (`score::MAX_INIT_FAILED_SHARE`).
    fn check_starts_fit(&self) -> Result<(), ScenarioError> {
        let (n, s) = (self.agents as f64, self.min_separation);
        let slack = 1.0 + 1e-9;
        let refuse = |key: &str, value: f64, allowed: String| {
            Err(ScenarioError::OutOfRange { key: key.into(), value: Num(value).to_string(), allowed })
        };
        match (self.init, self.dim) {
            // Listed starts are checked as given (`check_scene`); the arena's room is the share
            // of failed draws' to judge.
            (Init::Listed | Init::Arena, _) => {}
            (Init::Circle, dim) => {
                // The least radius with room for N points s apart.
                let least = if dim == 2 {
                    s / (2.0 * (std::f64::consts::PI / n).sin())
                } else {
                    let c = 1.0 - 2.0 / n;
                    s / (2.0 * (1.0 - c * c).sqrt())
                };
                if self.radius * slack < least {
                    let shape = if dim == 2 { "circle" } else { "sphere" };
                    return refuse(
                        "radius",
                        self.radius,
                        format!(
                            "≥ {} for {} starts on a {shape}, every pair min_separation = {} apart (no such starts \
                             exist below it); a larger radius, a smaller min_separation or fewer agents",
                            Num::up(least),
                            self.agents,
                            Num(s)
                        ),
                    );
                }
            }
            (Init::Box, dim) => {
                let l = self.box_hi - self.box_lo;
                let x = l / s;
                let fit = if dim == 2 {
                    (2.0 / 3f64.sqrt()) * x * x + 2.0 * x + 1.0
                } else if x * 3f64.sqrt() * slack < 1.0 {
                    1.0
                } else {
                    (x + 1.0).powi(3) / (std::f64::consts::PI / 6.0)
                };
                if fit * slack < n {
                    return refuse(
                        "min_separation",
                        s,
                        format!(
                            "small enough for {} starts (and goals) every pair this far apart in the box [{}, {}]^{dim}: \
                             at most {} fit there; a smaller min_separation, a wider box_lo..box_hi or fewer agents",
                            self.agents,
                            Num(self.box_lo),
                            Num(self.box_hi),
                            fit.floor().max(1.0)
                        ),
                    );
                }
            }
        }
        Ok(())
    }
}

/// A scenario that passed `Scenario::validate`: what the backends and the runs take, so that a
/// scenario is validated once, where it is made, and nothing downstream can be handed one that
/// was not (it reads as a `Scenario` and cannot be changed).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(transparent)]
pub struct ValidScenario(Scenario);

impl ValidScenario {
    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.0
    }

    /// The scenario, to change and validate again.
    pub fn into_inner(self) -> Scenario {
        self.0
    }
}

impl std::ops::Deref for ValidScenario {
    type Target = Scenario;

    fn deref(&self) -> &Scenario {
        &self.0
    }
}

impl TryFrom<Scenario> for ValidScenario {
    type Error = ScenarioError;

    fn try_from(sc: Scenario) -> Result<Self, ScenarioError> {
        sc.validate()?;
        Ok(ValidScenario(sc))
    }
}

/// The memory model of a held batch (`record_bytes`), asserted at compile time against the
/// record's own types (`dynamics`): a record's bytes, the bytes of one pair's extremes on the
/// heap, and the pairs a record holds in place.
pub(crate) const RECORD_BYTES: u64 = 120;
pub(crate) const PAIR_BYTES: u64 = 16;
pub(crate) const INLINE_PAIRS: usize = 3;

/// The memory a batch held whole to be scored may take (`Scenario::most_held`): 2 GiB.
pub(crate) const HELD_BYTES: u64 = 2 << 30;

/// The magnitudes the f32 sampler is given (docs/design.md §4): their squares stay within f32's
/// normal range (1.2e-38 … 3.4e38) with a factor of 100 to spare for the sums of a distance.
pub const F32_SAMPLED_RANGE: (f64, f64) = (1e-18, 1e18);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_is_documented_and_settable() {
        let value = serde_json::to_value(Scenario::default()).unwrap();
        let fields = value.as_object().unwrap();
        assert_eq!(fields.len(), KEYS.len());
        for doc in KEYS {
            assert!(fields.contains_key(doc.key), "{} is documented but not a field", doc.key);
        }
    }

    /// The pairs' collision thresholds: d_s² without listed radii; with them, the least and the
    /// largest sum of two radii, squared, against a brute-force search over every pair.
    #[test]
    fn pair_reach_spans_every_pair() {
        let sc = Scenario { agents: 5, d_safe: 0.4, ..Scenario::default() };
        assert_eq!(sc.pair_reach2(), (0.4 * 0.4, 0.4 * 0.4));
        for radii in [[0.2, 0.5, 0.3, 0.5, 0.1], [0.3; 5], [0.9, 0.1, 0.1, 0.2, 0.9]] {
            let mut sc = sc.clone();
            sc.agent = radii
                .iter()
                .map(|&r| AgentSpec { start: vec![0.0, 0.0], goal: vec![0.0, 0.0], radius: Some(r) })
                .collect();
            let sums: Vec<f64> = pair_list(5).into_iter().map(|(i, j)| (radii[i] + radii[j]).powi(2)).collect();
            let lo = sums.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = sums.iter().copied().fold(0.0, f64::max);
            assert_eq!(sc.pair_reach2(), (lo, hi), "{radii:?}");
        }
    }

    /// Every key, whatever its kind, refuses a value of the wrong type and (numbers) a non-finite
    /// or negative one, with a message that names it; every key set to its own value changes
    /// nothing.
    #[test]
    fn every_key_refuses_by_name() {
        for k in KEYS {
            let mut sc = Scenario::default();
            let e = sc.set(k.key, &toml::Value::Array(vec![])).unwrap_err().to_string();
            assert!(e.starts_with(&format!("{} = []: expected", k.key)), "{e}");
            let own: toml::Table = format!("{} = {}", k.key, k.value(&sc)).parse().unwrap();
            sc.apply_table(&own).unwrap();
            assert_eq!(sc, Scenario::default(), "{}", k.key);
            for bad in ["nan", "-1e300", "-1"] {
                let mut sc = Scenario::default();
                let v: toml::Value = format!("v = {bad}").parse::<toml::Table>().unwrap().remove("v").unwrap();
                let e = match sc.set(k.key, &v) {
                    Err(e) => e.to_string(),
                    // A coordinate may be −1; NaN is refused by every key.
                    Ok(()) => match sc.validate() {
                        Ok(()) => {
                            assert!(bad != "nan" && k.key == "box_lo", "{}={bad} accepted", k.key);
                            continue;
                        }
                        Err(e) => e.to_string(),
                    },
                };
                // A derived check may name the key it compares against (box_hi > box_lo).
                assert!(e.starts_with(&format!("{} = ", k.key)) || k.key == "box_lo", "{}={bad}: {e}", k.key);
            }
        }
    }

    #[test]
    fn toml_round_trip() {
        let mut s = Scenario::preset("crossing").unwrap();
        s.normalizer = Normalizer::Fixed(2.5);
        s.seed = 12345;
        let mut back = Scenario::default();
        back.apply_table(&s.to_toml().parse().unwrap()).unwrap();
        assert_eq!(back, s);
    }
}

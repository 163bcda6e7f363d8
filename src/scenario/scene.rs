//! The scene (docs/design.md §13): per-agent radii and listed starts, static ball obstacles,
//! arena walls per axis, the class-K function and the walls' gain, the jitter of listed starts.
//! Every barrier a scene adds is treated as a pair is: a constraint of the QP, an h̃ in the
//! rollout's report, a normaliser, a place in the events. A scenario with none of them is the
//! paper's model, bit for bit (its config and outputs do not mention the scene).

use super::keys::{as_f64, out_of_range, type_err};
use super::{ClassK, Num, Scenario, ScenarioError};
use serde::Serialize;

/// A listed agent: its start, goal and radius.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AgentSpec {
    /// x_0 (`dim` coordinates).
    pub start: Vec<f64>,
    /// Its goal.
    pub goal: Vec<f64>,
    /// r_i; d_s / 2 when not given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
}

/// A static ball obstacle.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Obstacle {
    /// c_o (`dim` coordinates).
    pub center: Vec<f64>,
    /// ρ_o.
    pub radius: f64,
}

/// The arena: per axis (x, y, z) the interval the agents must stay in, or none.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Arena {
    /// [lo, hi] of x.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x: Option<[f64; 2]>,
    /// [lo, hi] of y.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y: Option<[f64; 2]>,
    /// [lo, hi] of z.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub z: Option<[f64; 2]>,
}

/// The names of the axes, as configs, columns and messages write them.
pub const AXIS_NAMES: [&str; 3] = ["x", "y", "z"];

impl Arena {
    /// The walled axes, in order: (axis, lo, hi).
    pub fn axes(&self) -> impl Iterator<Item = (usize, f64, f64)> + '_ {
        [self.x, self.y, self.z].into_iter().enumerate().filter_map(|(k, w)| w.map(|[lo, hi]| (k, lo, hi)))
    }

    /// Whether no axis is walled.
    pub fn is_empty(&self) -> bool {
        self.axes().next().is_none()
    }
}

/// One barrier of a scene, in report order: pairs, then agent–obstacle (agent-major), then walls
/// (agent, axis, low before high).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Barrier {
    /// Agents i < j.
    Pair(usize, usize),
    /// Agent i and obstacle o.
    Obstacle(usize, usize),
    /// Agent i and the low (`false`) or high (`true`) wall of an axis.
    Wall(usize, usize, bool),
}

impl Barrier {
    /// The barrier's name in reports: `0-1`, `0-o1` (obstacle 1, counted from 1), `0-x-lo`.
    pub fn name(&self) -> String {
        match *self {
            Barrier::Pair(i, j) => format!("{i}-{j}"),
            Barrier::Obstacle(i, o) => format!("{i}-o{}", o + 1),
            Barrier::Wall(i, k, high) => format!("{i}-{}-{}", AXIS_NAMES[k], if high { "hi" } else { "lo" }),
        }
    }
}

impl Scenario {
    /// Whether the scenario has a scene beyond the paper's model: radii, obstacles, walls,
    /// listed agents, a cubic class-K, a wall gain or a jitter.
    pub fn has_scene(&self) -> bool {
        self.class_k != ClassK::Linear
            || self.wall_gain.is_some()
            || self.jitter != 0.0
            || !self.agent.is_empty()
            || !self.obstacle.is_empty()
            || !self.arena.is_empty()
            || matches!(self.init, super::Init::Listed | super::Init::Arena)
    }

    /// r_i: the listed radius, else d_s / 2.
    pub fn radius_of(&self, i: usize) -> f64 {
        self.agent.get(i).and_then(|a| a.radius).unwrap_or(0.5 * self.d_safe)
    }

    /// The least and largest (r_i + r_j)² over the pairs: a pair collides below its own; d_s²
    /// for both without listed radii.
    pub fn pair_reach2(&self) -> (f64, f64) {
        if self.agent.iter().all(|a| a.radius.is_none()) {
            let d2 = self.d_safe * self.d_safe;
            return (d2, d2);
        }
        // The two least and the two largest radii, in one pass.
        let (mut small, mut large) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for r in (0..self.agents).map(|i| self.radius_of(i)) {
            if r < small[1] {
                small = if r < small[0] { [r, small[0]] } else { [small[0], r] };
            }
            if r > large[1] {
                large = if r > large[0] { [r, large[0]] } else { [large[0], r] };
            }
        }
        let (lo, hi) = (small[0] + small[1], large[0] + large[1]);
        (lo * lo, hi * hi)
    }

    /// The walls' class-K gain a_w (a unless set).
    pub fn wall_alpha(&self) -> f64 {
        self.wall_gain.unwrap_or(self.alpha)
    }

    /// Every barrier in report order (docs/design.md §13).
    pub fn barrier_list(&self) -> Vec<Barrier> {
        let n = self.agents;
        let mut out: Vec<Barrier> = super::pair_list(n).into_iter().map(|(i, j)| Barrier::Pair(i, j)).collect();
        for i in 0..n {
            out.extend((0..self.obstacle.len()).map(|o| Barrier::Obstacle(i, o)));
        }
        for i in 0..n {
            for (k, _, _) in self.arena.axes() {
                out.extend([Barrier::Wall(i, k, false), Barrier::Wall(i, k, true)]);
            }
        }
        out
    }

    /// Barriers a rollout reports: the pairs, N per obstacle, 2N per walled axis.
    pub fn barriers(&self) -> usize {
        self.pairs() + self.agents * (self.obstacle.len() + 2 * self.arena.axes().count())
    }

    /// Applies a scene table of a config file (`[arena]`, `[[agent]]`, `[[obstacle]]`).
    pub(super) fn set_table(&mut self, key: &str, v: &toml::Value) -> Result<(), ScenarioError> {
        let bad = |what: &str, v: &toml::Value, expected: &str| type_err(what, v, expected);
        let point = |what: String, v: Option<&toml::Value>| -> Result<Vec<f64>, ScenarioError> {
            let v = v.ok_or_else(|| ScenarioError::Type {
                key: what.clone(),
                value: "nothing".into(),
                expected: "a list of coordinates".into(),
            })?;
            let arr = v.as_array().ok_or_else(|| bad(&what, v, "a list of coordinates, e.g. [0.5, -1.0]"))?;
            arr.iter().map(|x| as_f64(&what, x)).collect()
        };
        let entries = |v: &toml::Value| -> Result<Vec<toml::Table>, ScenarioError> {
            let arr = v.as_array().ok_or_else(|| bad(key, v, &format!("[[{key}]] tables")))?;
            arr.iter().map(|t| t.as_table().cloned().ok_or_else(|| bad(key, v, &format!("[[{key}]] tables")))).collect()
        };
        let unknown = |what: String, t: &toml::Table, known: &[&str]| -> Result<(), ScenarioError> {
            match t.keys().find(|k| !known.contains(&k.as_str())) {
                Some(k) => Err(ScenarioError::UnknownKey { key: format!("{what}.{k}"), known: known.join(", ") }),
                None => Ok(()),
            }
        };
        match key {
            "arena" => {
                let t = v.as_table().ok_or_else(|| bad(key, v, "an [arena] table of x, y, z = [lo, hi]"))?;
                unknown("arena".into(), t, &AXIS_NAMES)?;
                let mut arena = Arena::default();
                for (k, slot) in [("x", &mut arena.x), ("y", &mut arena.y), ("z", &mut arena.z)] {
                    if let Some(w) = t.get(k) {
                        let what = format!("arena.{k}");
                        let p = point(what.clone(), Some(w))?;
                        let [lo, hi] = p[..] else { return Err(bad(&what, w, "[lo, hi]")) };
                        *slot = Some([lo, hi]);
                    }
                }
                self.arena = arena;
            }
            "agent" => {
                self.agent = entries(v)?
                    .iter()
                    .enumerate()
                    .map(|(n, t)| {
                        let what = format!("agent {}", n + 1);
                        unknown(what.clone(), t, &["start", "goal", "radius"])?;
                        let start = point(format!("{what}'s start"), t.get("start"))?;
                        let goal = match t.get("goal") {
                            Some(g) => point(format!("{what}'s goal"), Some(g))?,
                            None => start.clone(),
                        };
                        let radius = t.get("radius").map(|r| as_f64(&format!("{what}'s radius"), r)).transpose()?;
                        Ok(AgentSpec { start, goal, radius })
                    })
                    .collect::<Result<_, ScenarioError>>()?;
            }
            _ => {
                self.obstacle = entries(v)?
                    .iter()
                    .enumerate()
                    .map(|(n, t)| {
                        let what = format!("obstacle {}", n + 1);
                        unknown(what.clone(), t, &["center", "radius"])?;
                        let center = point(format!("{what}'s center"), t.get("center"))?;
                        let radius = match t.get("radius") {
                            Some(r) => as_f64(&format!("{what}'s radius"), r)?,
                            None => {
                                return Err(ScenarioError::Type {
                                    key: format!("{what}'s radius"),
                                    value: "nothing".into(),
                                    expected: "a number > 0".into(),
                                })
                            }
                        };
                        Ok(Obstacle { center, radius })
                    })
                    .collect::<Result<_, ScenarioError>>()?;
            }
        }
        Ok(())
    }

    /// The scene's tables as TOML, after the keys (none without a scene).
    pub(super) fn scene_toml(&self) -> String {
        let list = |v: &[f64]| {
            format!("[{}]", v.iter().map(|x| toml::Value::Float(*x).to_string()).collect::<Vec<_>>().join(", "))
        };
        let mut out = String::new();
        if !self.arena.is_empty() {
            out.push_str("\n[arena]\n");
            for (k, lo, hi) in self.arena.axes() {
                out.push_str(&format!("{} = {}\n", AXIS_NAMES[k], list(&[lo, hi])));
            }
        }
        for a in &self.agent {
            out.push_str(&format!("\n[[agent]]\nstart = {}\ngoal = {}\n", list(&a.start), list(&a.goal)));
            if let Some(r) = a.radius {
                out.push_str(&format!("radius = {}\n", toml::Value::Float(r)));
            }
        }
        for o in &self.obstacle {
            out.push_str(&format!(
                "\n[[obstacle]]\ncenter = {}\nradius = {}\n",
                list(&o.center),
                toml::Value::Float(o.radius)
            ));
        }
        out
    }

    /// The scene's checks, each naming the entry: lists of the right length and dimension,
    /// radii > 0, an arena's lower bound below its upper, listed starts apart, outside every
    /// obstacle and inside the walls.
    pub(super) fn check_scene(&self) -> Result<(), ScenarioError> {
        // Magnitudes as the other lengths take them (`F32_SAMPLED_RANGE`): a coordinate, a radius
        // or a bound of 1e300 would overflow the squares of a step.
        let most = super::F32_SAMPLED_RANGE.1;
        let finite = |what: &str, v: &[f64]| match v.iter().find(|x| !(x.is_finite() && x.abs() <= most)) {
            Some(x) => {
                Err(out_of_range(what, Num(*x), format!("finite coordinates of magnitude at most {}", Num(most))))
            }
            None => Ok(()),
        };
        let dim_of = |what: &str, v: &[f64]| {
            if v.len() != self.dim {
                return Err(out_of_range(
                    what,
                    format!("{} coordinates", v.len()),
                    format!("{} (dim = {})", self.dim, self.dim),
                ));
            }
            finite(what, v)
        };
        for (k, lo, hi) in self.arena.axes() {
            let what = format!("arena.{}", AXIS_NAMES[k]);
            if k >= self.dim {
                return Err(out_of_range(
                    &what,
                    format!("[{}, {}]", Num(lo), Num(hi)),
                    format!("an axis of dim = {}", self.dim),
                ));
            }
            finite(&what, &[lo, hi])?;
            if lo >= hi {
                return Err(out_of_range(&what, format!("[{}, {}]", Num(lo), Num(hi)), "[lo, hi] with lo < hi"));
            }
        }
        let radius = |what: String, r: f64| {
            if r.is_finite() && r > 0.0 && r <= most {
                Ok(())
            } else {
                Err(out_of_range(&what, Num(r), format!("> 0, at most {}", Num(most))))
            }
        };
        for (n, o) in self.obstacle.iter().enumerate() {
            dim_of(&format!("obstacle {}'s center", n + 1), &o.center)?;
            radius(format!("obstacle {}'s radius", n + 1), o.radius)?;
        }
        if self.init == super::Init::Listed && self.agent.len() != self.agents {
            return Err(out_of_range(
                "agent",
                format!("{} entries", self.agent.len()),
                format!("{} entries, one [[agent]] table a listed agent (agents = {})", self.agents, self.agents),
            ));
        }
        if self.init != super::Init::Listed && !self.agent.is_empty() {
            return Err(out_of_range(
                "agent",
                format!("{} entries", self.agent.len()),
                "none unless init = \"listed\"",
            ));
        }
        for (n, a) in self.agent.iter().enumerate() {
            dim_of(&format!("agent {}'s start", n + 1), &a.start)?;
            dim_of(&format!("agent {}'s goal", n + 1), &a.goal)?;
            if let Some(r) = a.radius {
                radius(format!("agent {}'s radius", n + 1), r)?;
            }
        }
        // Listed starts as given (before any jitter): apart, outside the obstacles, inside the walls.
        let show = |v: &[f64]| format!("[{}]", v.iter().map(|x| Num(*x).to_string()).collect::<Vec<_>>().join(", "));
        for (n, a) in self.agent.iter().enumerate() {
            let (what, ri) = (format!("agent {}'s start", n + 1), self.radius_of(n));
            for (m, b) in self.agent.iter().enumerate().take(n) {
                let (d, least) = (dist(&a.start, &b.start), self.min_separation.max(ri + self.radius_of(m)));
                if d < least {
                    let allowed = format!(
                        "at least {} from agent {}'s start (min_separation and the two radii), not {}",
                        Num(least),
                        m + 1,
                        Num(d)
                    );
                    return Err(out_of_range(&what, show(&a.start), allowed));
                }
            }
            for (o, ob) in self.obstacle.iter().enumerate() {
                if dist(&a.start, &ob.center) < ri + ob.radius {
                    let allowed = format!(
                        "outside obstacle {}: at least {} from its center {} (the two radii)",
                        o + 1,
                        Num(ri + ob.radius),
                        show(&ob.center)
                    );
                    return Err(out_of_range(&what, show(&a.start), allowed));
                }
            }
            for (k, lo, hi) in self.arena.axes() {
                if a.start[k] < lo + ri || a.start[k] > hi - ri {
                    let axis = AXIS_NAMES[k];
                    let allowed = format!(
                        "inside the arena: {axis} in [{}, {}] (the walls less its radius)",
                        Num(lo + ri),
                        Num(hi - ri)
                    );
                    return Err(out_of_range(&what, show(&a.start), allowed));
                }
            }
        }
        Ok(())
    }
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

//! The config keys, declared once: each key's name, kind, allowed range and meaning in `KEYS`,
//! which `Scenario::set` (TOML files and `--set`), `Scenario::validate`, `Scenario::to_toml`,
//! `psicert keys` and the guide's key table all read.

use super::{ClassK, Event, Init, NoiseForm, Nominal, Normalizer, Num, Scenario, ScenarioError, MAX_AGENTS};
use std::fmt;

/// One config key.
pub struct Key {
    /// The key as written in TOML and `--set`; also the field of `Scenario` it sets.
    pub key: &'static str,
    /// The allowed values, as `psicert keys` and the messages write them.
    pub allowed: &'static str,
    /// What it sets.
    pub meaning: &'static str,
    kind: Kind,
}

/// What a key holds, how it is read and checked.
enum Kind {
    /// An integer in `lo..=hi`.
    Count { get: fn(&Scenario) -> u64, set: fn(&mut Scenario, u64), lo: u64, hi: u64 },
    /// A real number with its range (`range`), then a check against other keys (`also`).
    Real { get: fn(&Scenario) -> f64, set: fn(&mut Scenario, f64), range: Range, also: Option<Cross> },
    /// `true` or `false`.
    Flag { set: fn(&mut Scenario, bool) },
    /// One of the named choices (`set` takes the index of the name).
    Choice { names: &'static [&'static str], set: fn(&mut Scenario, usize) },
    /// `normalizer`: a named choice or a number > 0.
    Normalizer,
}

/// A check of a key against others (the ranges that depend on another key).
type Cross = fn(&Scenario) -> Result<(), ScenarioError>;

/// The range of a real key.
#[derive(Clone, Copy)]
enum Range {
    /// Any finite number.
    Finite,
    /// Finite and > 0.
    Positive,
    /// Finite and ≥ 0.
    NonNegative,
    /// In the open interval (0, 1).
    OpenUnit,
}

macro_rules! count {
    ($f:ident, $lo:expr, $hi:expr) => {
        Kind::Count { get: |s| s.$f as u64, set: |s, v| s.$f = v as _, lo: $lo, hi: $hi }
    };
}
macro_rules! real {
    ($f:ident, $range:ident) => {
        Kind::Real { get: |s| s.$f, set: |s, v| s.$f = v, range: Range::$range, also: None }
    };
    ($f:ident, $range:ident, $also:expr) => {
        Kind::Real { get: |s| s.$f, set: |s, v| s.$f = v, range: Range::$range, also: Some($also) }
    };
}
macro_rules! choice {
    ($f:ident, [$($name:literal => $value:expr),+]) => {
        Kind::Choice { names: &[$($name),+], set: |s, i| s.$f = [$($value),+][i] }
    };
}

const fn key(key: &'static str, kind: Kind, allowed: &'static str, meaning: &'static str) -> Key {
    Key { key, allowed, meaning, kind }
}

/// Every key, in docs/design.md §8 order: the order of `to_toml`, `psicert keys` and the guide.
pub const KEYS: &[Key] = &[
    key("agents", count!(agents, 2, MAX_AGENTS as u64), "integer 2..=32", "number of agents N"),
    key("dim", count!(dim, 2, 3), "2 or 3", "state dimension n of each agent"),
    key("steps", count!(steps, 1, 1_000_000), "integer 1..=1000000", "horizon K (steps of dt)"),
    key("dt", real!(dt, Positive, |s| at_most("dt", s.dt, 10.0, "0 < dt ≤ 10")), "0 < dt ≤ 10", "step Δt"),
    key("d_safe", real!(d_safe, Positive), "> 0", "safety distance d_s in h = ‖x_i − x_j‖² − d_s²"),
    key("w_bar", real!(w_bar, NonNegative), "0 or 1e-18 ≤ w_bar ≤ 1e18", "disturbance bound ‖w_i‖ ≤ w̄"),
    key(
        "noise_form",
        choice!(noise_form, ["velocity" => NoiseForm::Velocity, "displacement" => NoiseForm::Displacement]),
        "\"velocity\" | \"displacement\"",
        "x += Δt(u + w), or x += Δt u + w",
    ),
    key("psi", real!(psi, NonNegative), "≥ 0", "ψ, weight of the propagation term in h̃ (eq. 2)"),
    key(
        "alpha",
        // With a·Δt ≤ 1 the discrete closed loop keeps h ≥ 0 (design.md, "Choices"), so Theorem 1
        // holds step by step and not only in continuous time.
        // (A cubic α binds only where h is small, a·Δt·h² ≪ 1: no bound on a.)
        real!(alpha, Positive, |s| {
            if s.class_k == ClassK::Linear && s.alpha * s.dt > 1.0 + 1e-12 {
                return Err(out_of_range("alpha", Num(s.alpha), format!("0 < alpha ≤ 1/dt = {}", Num(1.0 / s.dt))));
            }
            Ok(())
        }),
        "0 < alpha ≤ 1/dt (linear class_k)",
        "slope a of the linear class-K α(s) = a s",
    ),
    key("epsilon", real!(epsilon, Positive), "> 0", "ε in A_ij = d / sqrt(r² + ε²) · exp(−r²) (eq. 3)"),
    key(
        "robust_margin",
        Kind::Flag { set: |s, v| s.robust_margin = v },
        "true | false",
        "add the disturbance margin γ_ij = 4 w̄ r (eq. 8)",
    ),
    key(
        "nominal",
        choice!(nominal, ["goal" => Nominal::Goal, "zero" => Nominal::Zero]),
        "\"goal\" | \"zero\"",
        "nominal control: saturated P-control to the goal, or zero",
    ),
    key("kp", real!(kp, NonNegative), "≥ 0", "gain k_p of the goal controller"),
    key("v_max", real!(v_max, Positive), "> 0", "saturation norm of the goal controller"),
    key(
        "init",
        choice!(init, ["box" => Init::Box, "circle" => Init::Circle, "listed" => Init::Listed, "arena" => Init::Arena]),
        "\"box\" | \"circle\" | \"listed\" | \"arena\"",
        "initial configuration: uniform box, circle/sphere with antipodal goals, the [[agent]] list, or uniform in the arena",
    ),
    key("box_lo", real!(box_lo, Finite), "|box_lo| ≤ 1e18, < box_hi", "lower corner of the box (every coordinate)"),
    key(
        "box_hi",
        real!(box_hi, Finite, |s| {
            if s.box_hi <= s.box_lo {
                return Err(out_of_range("box_hi", Num(s.box_hi), format!("> box_lo = {}", Num(s.box_lo))));
            }
            Ok(())
        }),
        "|box_hi| ≤ 1e18, > box_lo",
        "upper corner of the box (every coordinate)",
    ),
    key(
        "radius",
        real!(radius, Positive),
        "1e-18 ≤ radius ≤ 1e18, room for the starts",
        "radius R of the circle (sphere for dim = 3)",
    ),
    key(
        "min_separation",
        real!(min_separation, Finite, |s| {
            if s.min_separation < s.d_safe {
                return Err(out_of_range(
                    "min_separation",
                    Num(s.min_separation),
                    format!("≥ d_safe = {} so that every rollout starts safe", Num(s.d_safe)),
                ));
            }
            Ok(())
        }),
        "≥ d_safe, ≤ 1e18, room for the starts",
        "every pair of starts (and of box goals) at least this far apart",
    ),
    key(
        "seed",
        count!(seed, 0, i64::MAX as u64),
        "integer 0..=2^63−1",
        "Philox key; the same seed gives the same numbers everywhere",
    ),
    key("groups", count!(groups, 1, 1_000_000_000), "integer 1..=10^9", "G, number of groups"),
    key(
        "per_group",
        count!(per_group, 2, 1_000_000_000),
        "integer 2..=10^9, a group's records within 2 GiB",
        "P, rollouts per group",
    ),
    key("theta", real!(theta, OpenUnit), "0 < theta < 1", "threshold θ of the margin event Z < θ"),
    key("delta", real!(delta, OpenUnit), "0 < delta < 1", "confidence parameter δ of every bound"),
    key(
        "event",
        choice!(event, ["margin" => Event::Margin, "violation" => Event::Violation, "collision" => Event::Collision]),
        "\"margin\" | \"violation\" | \"collision\"",
        "which outcome is the event X_p",
    ),
    key(
        "normalizer",
        Kind::Normalizer,
        "\"calibrated\" | \"group\" | \"rollout\" | number > 0",
        "per-pair normaliser H_ij of Z_p",
    ),
    key(
        "calibration_rollouts",
        count!(calibration_rollouts, 1, 1_000_000_000),
        "integer 1..=10^9",
        "size of the calibration batch (normalizer = \"calibrated\")",
    ),
    key(
        "reference_rollouts",
        count!(reference_rollouts, 1, 10_000_000_000),
        "integer 1..=10^10",
        "P_ref, size of the reference batch that estimates p_ref",
    ),
];

/// The scene's keys (docs/design.md §13): set, shown and written like the others, but only when
/// they differ from their defaults does the config mention them, so a scenario without a scene
/// records exactly the paper model's config. They are checked with the others (`check_keys`); the
/// scene's tables (`[arena]`, `[[agent]]`, `[[obstacle]]`) follow them in a config file.
pub const SCENE_KEYS: &[Key] = &[
    key(
        "class_k",
        choice!(class_k, ["linear" => ClassK::Linear, "cubic" => ClassK::Cubic]),
        "\"linear\" | \"cubic\"",
        "class-K function α(s) = a s, or a s³ (pairs, obstacles and walls)",
    ),
    key(
        "wall_gain",
        Kind::Real {
            get: |s| s.wall_gain.unwrap_or(1.0),
            set: |s, v| s.wall_gain = Some(v),
            range: Range::Positive,
            also: None,
        },
        "> 0 (default: alpha)",
        "a_w, the walls' class-K gain",
    ),
    key(
        "jitter",
        real!(jitter, NonNegative, |s| {
            if s.jitter > 0.0 && s.init != Init::Listed {
                return Err(out_of_range(
                    "jitter",
                    Num(s.jitter),
                    "0 unless init = \"listed\" (it moves listed starts)",
                ));
            }
            Ok(())
        }),
        "≥ 0, 0 unless init = \"listed\"",
        "radius of the ball each listed start is moved within",
    ),
];

/// A key checked early, right after the one named first: the swarm preset derives its radius
/// and v_max from min_separation, so a bad min_separation must be the error shown, not theirs.
const CHECKED_EARLY: (&str, &str) = ("d_safe", "min_separation");

/// The tables of a config file a scene reads (`[arena]`, `[[agent]]`, `[[obstacle]]`:
/// `Scenario::set_table`), beside the keys.
pub(super) const TABLES: [&str; 3] = ["arena", "agent", "obstacle"];

impl Key {
    /// The key of that name.
    pub fn named(name: &str) -> Option<&'static Key> {
        KEYS.iter().chain(SCENE_KEYS).find(|k| k.key == name)
    }

    /// The key's value in `sc`, as TOML writes it (strings quoted); a scene key at its default
    /// is not recorded, and shows as its default.
    pub fn value(&self, sc: &Scenario) -> String {
        self.rendered(&serde_json::to_value(sc).expect("a scenario serialises"))
    }

    /// `value` from the scenario serialised once (`json`).
    fn rendered(&self, json: &serde_json::Value) -> String {
        match &json[self.key] {
            serde_json::Value::String(s) => format!("\"{s}\""),
            serde_json::Value::Null => match self.key {
                "class_k" => "\"linear\"".into(),
                "jitter" => "0.0".into(),
                _ => "alpha".into(),
            },
            other => other.to_string(),
        }
    }

    /// Sets the key in `sc` from a TOML value; a wrong type is an error naming the key, a range
    /// is `check`'s (some depend on other keys, set later).
    fn set(&self, sc: &mut Scenario, v: &toml::Value) -> Result<(), ScenarioError> {
        let key = self.key;
        match self.kind {
            Kind::Count { set, .. } => set(sc, as_count(key, v)?),
            Kind::Real { set, .. } => set(sc, as_f64(key, v)?),
            Kind::Flag { set } => set(sc, v.as_bool().ok_or_else(|| type_err(key, v, "true or false"))?),
            Kind::Choice { names, set } => set(sc, as_choice(key, v, names)?),
            Kind::Normalizer => {
                sc.normalizer = match v {
                    toml::Value::Float(_) | toml::Value::Integer(_) => Normalizer::Fixed(as_f64(key, v)?),
                    _ => {
                        let all = [Normalizer::Calibrated, Normalizer::Group, Normalizer::Rollout];
                        as_choice(key, v, &["calibrated", "group", "rollout"])
                            .map(|i| all[i])
                            .map_err(|_| type_err(key, v, "\"calibrated\", \"group\", \"rollout\" or a number > 0"))?
                    }
                }
            }
        }
        Ok(())
    }

    /// Checks the key's value in `sc` against its range.
    fn check(&self, sc: &Scenario) -> Result<(), ScenarioError> {
        let key = self.key;
        match self.kind {
            Kind::Count { get, lo, hi, .. } => {
                let v = get(sc);
                if !(lo..=hi).contains(&v) {
                    return Err(out_of_range(key, v, allowed(key)));
                }
            }
            Kind::Real { get, range, also, .. } => {
                check_real(key, get(sc), range)?;
                if let Some(also) = also {
                    also(sc)?;
                }
            }
            Kind::Normalizer => {
                if let Normalizer::Fixed(v) = sc.normalizer {
                    check_real(key, v, Range::Positive)?;
                }
            }
            Kind::Flag { .. } | Kind::Choice { .. } => {}
        }
        Ok(())
    }
}

impl Scenario {
    /// Sets one key from a TOML value; unknown keys and wrong types are errors. Ranges are
    /// checked by `validate()`, once every key is set, since some depend on others.
    pub fn set(&mut self, key: &str, v: &toml::Value) -> Result<(), ScenarioError> {
        match Key::named(key) {
            Some(k) => k.set(self, v),
            None if TABLES.contains(&key) => Err(ScenarioError::Type {
                key: key.into(),
                value: v.to_string(),
                expected: format!(
                    "a table of a config file ({}), not a value of --set",
                    if key == "arena" { "[arena]".to_string() } else { format!("[[{key}]]") }
                ),
            }),
            None => {
                let known: Vec<&str> = KEYS.iter().chain(SCENE_KEYS).map(|k| k.key).collect();
                Err(ScenarioError::UnknownKey { key: key.into(), known: known.join(", ") })
            }
        }
    }

    /// Every key against its range, in `KEYS` order (but for `CHECKED_EARLY`), then the scene's.
    pub(super) fn check_keys(&self) -> Result<(), ScenarioError> {
        let (after, early) = CHECKED_EARLY;
        for k in KEYS.iter().chain(SCENE_KEYS).filter(|k| k.key != early) {
            k.check(self)?;
            if k.key == after {
                Key::named(early).expect("a key").check(self)?;
            }
        }
        Ok(())
    }

    /// The config as TOML: every key in `KEYS` order, then the scene's keys that differ from
    /// their defaults and its tables (nothing more without a scene).
    pub fn to_toml(&self) -> String {
        let json = serde_json::to_value(self).expect("a scenario serialises");
        let scene = SCENE_KEYS.iter().filter(|k| !json[k.key].is_null());
        let mut out: String =
            KEYS.iter().chain(scene).map(|k| format!("{} = {}\n", k.key, k.rendered(&json))).collect();
        out.push_str(&self.scene_toml());
        out
    }

    /// Every key (`KEYS`, then `SCENE_KEYS`) with its value here, as `Key::value` writes it.
    pub fn key_values(&self) -> Vec<(&'static Key, String)> {
        let json = serde_json::to_value(self).expect("a scenario serialises");
        KEYS.iter().chain(SCENE_KEYS).map(|k| (k, k.rendered(&json))).collect()
    }
}

fn check_real(key: &str, v: f64, range: Range) -> Result<(), ScenarioError> {
    if let Range::OpenUnit = range {
        return if v.is_finite() && v > 0.0 && v < 1.0 {
            Ok(())
        } else {
            Err(out_of_range(key, Num(v), "in the open interval (0, 1)"))
        };
    }
    if !v.is_finite() {
        return Err(out_of_range(key, Num(v), "a finite number"));
    }
    match range {
        Range::Positive if v <= 0.0 => Err(out_of_range(key, Num(v), "> 0")),
        Range::NonNegative if v < 0.0 => Err(out_of_range(key, Num(v), "≥ 0")),
        _ => Ok(()),
    }
}

/// `v ≤ most`, else the key's range as `allowed` writes it.
fn at_most(key: &str, v: f64, most: f64, allowed: &str) -> Result<(), ScenarioError> {
    if v > most {
        return Err(out_of_range(key, Num(v), allowed));
    }
    Ok(())
}

pub(super) fn out_of_range(key: &str, value: impl fmt::Display, allowed: impl Into<String>) -> ScenarioError {
    ScenarioError::OutOfRange { key: key.into(), value: value.to_string(), allowed: allowed.into() }
}

/// Renders a TOML value for an error message, strings quoted as the user wrote them.
fn show(v: &toml::Value) -> String {
    v.to_string()
}

pub(super) fn type_err(key: &str, v: &toml::Value, expected: &str) -> ScenarioError {
    ScenarioError::Type { key: key.into(), value: show(v), expected: expected.into() }
}

/// The documented range of a key, for messages.
pub(super) fn allowed(key: &str) -> String {
    let a = Key::named(key).map_or("in range", |k| k.allowed);
    if let Some(range) = a.strip_prefix("integer ") {
        format!("an integer in {range}")
    } else {
        a.into()
    }
}

pub(super) fn as_f64(key: &str, v: &toml::Value) -> Result<f64, ScenarioError> {
    match v {
        toml::Value::Float(x) => Ok(*x),
        toml::Value::Integer(i) => Ok(*i as f64),
        // TOML refuses a literal beyond f64 (`--set w_bar=1e309` arrives as a string).
        toml::Value::String(t) if t.parse::<f64>().is_ok_and(f64::is_infinite) => Err(out_of_range(
            key,
            t,
            format!("{} (the value overflows f64, whose largest finite number is {:e})", allowed(key), f64::MAX),
        )),
        _ => Err(type_err(key, v, "a number")),
    }
}

fn as_count(key: &str, v: &toml::Value) -> Result<u64, ScenarioError> {
    match v {
        toml::Value::Integer(i) if *i >= 0 => Ok(*i as u64),
        toml::Value::Integer(_) => Err(out_of_range(key, show(v), allowed(key))),
        // Digits beyond TOML's 64-bit integers (`--set seed=9223372036854775808`).
        toml::Value::String(t)
            if !t.is_empty() && t.trim_start_matches(['+', '-']).bytes().all(|b| b.is_ascii_digit()) =>
        {
            Err(out_of_range(key, t, allowed(key)))
        }
        _ => Err(type_err(key, v, "an integer")),
    }
}

/// The index of the name `v` gives among `names`.
fn as_choice(key: &str, v: &toml::Value, names: &[&str]) -> Result<usize, ScenarioError> {
    let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
    let wrong = || type_err(key, v, &format!("one of {}", quoted.join(", ")));
    let s = v.as_str().ok_or_else(wrong)?;
    names.iter().position(|n| *n == s).ok_or_else(wrong)
}

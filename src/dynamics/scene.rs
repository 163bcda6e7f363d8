//! One step's barriers of a scene (docs/design.md §13): pairs with their radii, agent–obstacle
//! and wall barriers, each an h, an A (zero for a wall) and a QP constraint, with the class-K
//! function and the walls' gain of the scenario; and the draw of a scene's starts. A scenario
//! without a scene never comes here: its steps are `step_terms`', bit for bit the paper model's.

use super::exp::exp;
use super::widen;
use crate::qp::{PairConstraint, Vec3};
use crate::rng::{sample_initial_fitting, Stream, MAX_INIT_ATTEMPTS};
use crate::scenario::{Barrier, ClassK, Init, Scenario};

/// What a step of a scene's barriers gives besides the terms: the least and largest r² over the
/// pairs (distances, the plug-in σ²), the least h over every barrier (a collision when < 0) and
/// over the obstacles and walls alone (the clearance).
pub(crate) struct StepExtremes {
    pub(crate) pair_r2: (f64, f64),
    pub(crate) min_h: f64,
    pub(crate) clearance: f64,
}

/// A scene's point (`dim` coordinates) as a state vector.
fn point(v: &[f64]) -> Vec3 {
    Vec3::new(v[0], v.get(1).copied().unwrap_or(0.0), v.get(2).copied().unwrap_or(0.0))
}

/// One barrier resolved once a rollout, so that a step reads no table: its agents, what it
/// keeps them from (a partner, a centre, a bound) and the sum of radii or the radius.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Term {
    /// Agents i < j, their radii summed.
    Pair { i: usize, j: usize, reach: f64 },
    /// Agent i and a ball at `center`, the two radii summed.
    Obstacle { i: usize, center: Vec3, reach: f64 },
    /// Agent i and the wall `bound` of axis k, the agent's radius `r`; `high` for the upper wall.
    Wall { i: usize, k: usize, bound: f64, r: f64, high: bool },
}

/// A scene's barriers in report order, resolved (`Term`), with the constants of their terms.
pub(crate) struct Geometry {
    terms: Vec<Term>,
    eps2: f64,
    a: f64,
    a_psi: f64,
    a_w: f64,
    rho: f64,
    class_k: ClassK,
    w_bar: f64,
}

impl Geometry {
    /// The barriers of `sc` (`Scenario::barrier_list`), resolved.
    pub(crate) fn of(sc: &Scenario) -> Self {
        let terms = sc
            .barrier_list()
            .into_iter()
            .map(|b| match b {
                Barrier::Pair(i, j) => Term::Pair { i, j, reach: sc.radius_of(i) + sc.radius_of(j) },
                Barrier::Obstacle(i, o) => {
                    let ob = &sc.obstacle[o];
                    Term::Obstacle { i, center: point(&ob.center), reach: sc.radius_of(i) + ob.radius }
                }
                Barrier::Wall(i, k, high) => {
                    let (_, lo, hi) = sc.arena.axes().find(|w| w.0 == k).expect("a walled axis");
                    Term::Wall { i, k, bound: if high { hi } else { lo }, r: sc.radius_of(i), high }
                }
            })
            .collect::<Vec<_>>();
        debug_assert_eq!(terms.len(), sc.barriers(), "the barrier count's formula");
        Geometry {
            terms,
            eps2: sc.epsilon * sc.epsilon,
            a: sc.alpha,
            a_psi: sc.alpha * sc.psi,
            a_w: sc.wall_alpha(),
            rho: if sc.robust_margin { 1.0 } else { 0.0 },
            class_k: sc.class_k,
            w_bar: sc.w_bar,
        }
    }

    /// The barriers in report order, resolved (the gpu backend's scene table is made of them).
    pub(crate) fn resolved(&self) -> &[Term] {
        &self.terms
    }

    /// The constraints in report order (i, j set; j = i for an obstacle or a wall).
    pub(crate) fn constraints(&self) -> Vec<PairConstraint> {
        let ij = |t: &Term| match *t {
            Term::Pair { i, j, .. } => (i, j),
            Term::Obstacle { i, .. } | Term::Wall { i, .. } => (i, i),
        };
        self.terms.iter().map(ij).map(|(i, j)| PairConstraint { i, j, c: Vec3::ZERO, b: 0.0 }).collect()
    }

    /// α(h) with gain `a` under the scenario's class-K function.
    #[inline]
    fn alpha(&self, a: f64, h: f64) -> f64 {
        match self.class_k {
            ClassK::Linear => a * h,
            ClassK::Cubic => a * h * h * h,
        }
    }

    /// The terms of every barrier at state `x` (h into `h`, A into `a_vec`, c and b into `cons`).
    pub(crate) fn terms(
        &self,
        x: &[Vec3],
        cons: &mut [PairConstraint],
        a_vec: &mut [Vec3],
        h: &mut [f64],
    ) -> StepExtremes {
        let mut out = StepExtremes { pair_r2: (f64::INFINITY, 0.0), min_h: f64::INFINITY, clearance: f64::INFINITY };
        // A ball barrier (a pair, or an obstacle: eq. 3 with a still partner) at offset d, with
        // the margin's factor (4 w̄ r for a pair, 2 w̄ r for an obstacle).
        let ball = |d: Vec3, reach: f64, margin: f64| {
            let r2 = d.length_squared();
            let hv = r2 - reach * reach;
            let av = d * (exp(-r2) / (r2 + self.eps2).sqrt());
            let c = d * 2.0 + av * self.a_psi;
            (r2, hv, av, c, -self.alpha(self.a, hv) + self.rho * margin * self.w_bar * r2.sqrt())
        };
        for (p, t) in self.terms.iter().enumerate() {
            let (hv, av, c, bv) = match *t {
                Term::Pair { i, j, reach } => {
                    let (r2, hv, av, c, bv) = ball(x[i] - x[j], reach, 4.0);
                    out.pair_r2 = (out.pair_r2.0.min(r2), out.pair_r2.1.max(r2));
                    (hv, av, c, bv)
                }
                Term::Obstacle { i, center, reach } => {
                    let (_, hv, av, c, bv) = ball(x[i] - center, reach, 2.0);
                    out.clearance = out.clearance.min(hv);
                    (hv, av, c, bv)
                }
                Term::Wall { i, k, bound, r, high } => {
                    let (hv, sign) = if high { (bound - r - x[i][k], -1.0) } else { (x[i][k] - bound - r, 1.0) };
                    let mut c = Vec3::ZERO;
                    c[k] = sign;
                    out.clearance = out.clearance.min(hv);
                    (hv, Vec3::ZERO, c, -self.alpha(self.a_w, hv) + self.rho * self.w_bar)
                }
            };
            out.min_h = out.min_h.min(hv);
            h[p] = hv;
            a_vec[p] = av;
            cons[p].c = c;
            cons[p].b = bv;
        }
        out
    }
}

/// Whether start (or goal) i of `v` is far enough from the earlier ones: min_separation, and
/// never less than the two radii.
fn apart(sc: &Scenario, v: &[Vec3], i: usize) -> bool {
    (0..i).all(|j| (v[i] - v[j]).length() >= sc.min_separation.max(sc.radius_of(i) + sc.radius_of(j)))
}

/// Whether agent i at `p` clears every obstacle and stays inside its walls.
fn fits(sc: &Scenario, i: usize, p: Vec3) -> bool {
    let ri = sc.radius_of(i);
    sc.obstacle.iter().all(|o| (p - point(&o.center)).length() >= ri + o.radius)
        && sc.arena.axes().all(|(k, lo, hi)| p[k] >= lo + ri && p[k] <= hi - ri)
}

/// `init = "arena"`: starts and goals uniform in the arena less each radius (box_lo..box_hi on
/// an axis without walls), from the same Philox words as a box's, the whole configuration
/// redrawn while two starts or two goals are closer than min_separation or their radii, or a
/// start overlaps an obstacle.
fn draw_in_arena(sc: &Scenario, stream: &Stream, x: &mut [Vec3], goals: &mut [Vec3]) -> bool {
    let range = |i: usize, k: usize| match sc.arena.axes().find(|w| w.0 == k) {
        Some((_, lo, hi)) => (lo + sc.radius_of(i), hi - sc.radius_of(i)),
        None => (sc.box_lo, sc.box_hi),
    };
    'attempt: for attempt in 0..MAX_INIT_ATTEMPTS {
        for i in 0..x.len() {
            let (p, g) = (stream.position_lanes(attempt, i as u32), stream.goal_lanes(attempt, i as u32));
            for k in 0..sc.dim {
                let (lo, hi) = range(i, k);
                x[i][k] = lo + (hi - lo) * f64::from(p[k]);
                goals[i][k] = lo + (hi - lo) * f64::from(g[k]);
            }
            if !apart(sc, x, i) || !apart(sc, goals, i) || !fits(sc, i, x[i]) {
                continue 'attempt;
            }
        }
        return true;
    }
    false
}

/// The starts and goals of a scene's rollout into `x` and `goals`; false when no configuration
/// was found. Listed agents: each start moved by its jitter (none at s = 0), redrawn while any
/// pair is closer than min_separation or their radii, any agent overlaps an obstacle or leaves
/// its walls. A random init (box, circle) is drawn as without a scene, with the same rejection.
pub(crate) fn draw_starts(sc: &Scenario, stream: &Stream, x: &mut [Vec3], goals: &mut [Vec3]) -> bool {
    if sc.init == Init::Arena {
        return draw_in_arena(sc, stream, x, goals);
    }
    if sc.init != Init::Listed {
        let n = x.len();
        let (mut s32, mut g32) = (vec![[0.0f32; 3]; n], vec![[0.0f32; 3]; n]);
        let shape = super::init_shape(sc);
        let ok = sample_initial_fitting(
            stream,
            sc.dim,
            shape,
            sc.min_separation as f32,
            &|i, p| fits(sc, i, widen(p)),
            &mut s32,
            &mut g32,
        );
        for i in 0..n {
            x[i] = widen(&s32[i]);
            goals[i] = widen(&g32[i]);
        }
        return ok;
    }
    let attempts = if sc.jitter > 0.0 { MAX_INIT_ATTEMPTS } else { 1 };
    'attempt: for attempt in 0..attempts {
        for (i, a) in sc.agent.iter().enumerate() {
            let shift = if sc.jitter > 0.0 {
                widen(&stream.jitter(attempt, i as u32, sc.dim, sc.jitter as f32))
            } else {
                Vec3::ZERO
            };
            x[i] = point(&a.start) + shift;
            goals[i] = point(&a.goal);
            if !apart(sc, x, i) || !fits(sc, i, x[i]) {
                continue 'attempt;
            }
        }
        return true;
    }
    false
}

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

/// The constraints of the scene's barriers in report order (i, j set; j = i for an obstacle or
/// a wall).
pub(crate) fn barrier_constraints(sc: &Scenario) -> Vec<PairConstraint> {
    sc.barrier_list()
        .into_iter()
        .map(|b| {
            let (i, j) = match b {
                Barrier::Pair(i, j) => (i, j),
                Barrier::Obstacle(i, _) | Barrier::Wall(i, _, _) => (i, i),
            };
            PairConstraint { i, j, c: Vec3::ZERO, b: 0.0 }
        })
        .collect()
}

/// α(h) with gain `a` under the scenario's class-K function.
#[inline]
fn alpha(class_k: ClassK, a: f64, h: f64) -> f64 {
    match class_k {
        ClassK::Linear => a * h,
        ClassK::Cubic => a * h * h * h,
    }
}

/// The terms of every barrier at state `x` (h into `h`, A into `a_vec`, c and b into `cons`),
/// in `barriers` order.
pub(crate) fn scene_terms(
    sc: &Scenario,
    barriers: &[Barrier],
    x: &[Vec3],
    cons: &mut [PairConstraint],
    a_vec: &mut [Vec3],
    h: &mut [f64],
) -> StepExtremes {
    let rho = if sc.robust_margin { 1.0 } else { 0.0 };
    let (eps2, a, a_psi, a_w) = (sc.epsilon * sc.epsilon, sc.alpha, sc.alpha * sc.psi, sc.wall_alpha());
    let mut out = StepExtremes { pair_r2: (f64::INFINITY, 0.0), min_h: f64::INFINITY, clearance: f64::INFINITY };
    // A still partner at `p` of clearance `reach` (radii summed), and the margin's factor: the
    // pair's and the obstacle's terms, eq. 3 with the partner's velocity 0 for an obstacle.
    let ball = |d: Vec3, reach: f64, margin: f64| {
        let r2 = d.length_squared();
        let hv = r2 - reach * reach;
        let av = d * (exp(-r2) / (r2 + eps2).sqrt());
        let c = d * 2.0 + av * a_psi;
        (r2, hv, av, c, -alpha(sc.class_k, a, hv) + rho * margin * sc.w_bar * r2.sqrt())
    };
    for (p, b) in barriers.iter().enumerate() {
        let (hv, av, c, bv) = match *b {
            Barrier::Pair(i, j) => {
                let (r2, hv, av, c, bv) = ball(x[i] - x[j], sc.radius_of(i) + sc.radius_of(j), 4.0);
                out.pair_r2 = (out.pair_r2.0.min(r2), out.pair_r2.1.max(r2));
                (hv, av, c, bv)
            }
            Barrier::Obstacle(i, o) => {
                let ob = &sc.obstacle[o];
                let center = Vec3::new(ob.center[0], ob.center[1], ob.center.get(2).copied().unwrap_or(0.0));
                let (_, hv, av, c, bv) = ball(x[i] - center, sc.radius_of(i) + ob.radius, 2.0);
                out.clearance = out.clearance.min(hv);
                (hv, av, c, bv)
            }
            Barrier::Wall(i, k, high) => {
                let (lo, hi) = sc.arena.axes().find(|w| w.0 == k).map(|w| (w.1, w.2)).expect("a walled axis");
                let r = sc.radius_of(i);
                let (hv, sign) = if high { (hi - r - x[i][k], -1.0) } else { (x[i][k] - lo - r, 1.0) };
                let mut c = Vec3::ZERO;
                c[k] = sign;
                out.clearance = out.clearance.min(hv);
                (hv, Vec3::ZERO, c, -alpha(sc.class_k, a_w, hv) + rho * sc.w_bar)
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

/// `init = "arena"`: starts and goals uniform in the arena less each radius (box_lo..box_hi on
/// an axis without walls), from the same Philox words as a box's, the whole configuration
/// redrawn while two starts or two goals are closer than min_separation or their radii, or a
/// start overlaps an obstacle.
fn draw_in_arena(
    sc: &Scenario,
    stream: &Stream,
    fits: &dyn Fn(usize, Vec3) -> bool,
    x: &mut [Vec3],
    goals: &mut [Vec3],
) -> bool {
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
            let apart = |v: &[Vec3]| {
                (0..i).all(|j| (v[i] - v[j]).length() >= sc.min_separation.max(sc.radius_of(i) + sc.radius_of(j)))
            };
            if !apart(x) || !apart(goals) || !fits(i, x[i]) {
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
    let fits = |i: usize, p: Vec3| {
        let ri = sc.radius_of(i);
        sc.obstacle.iter().all(|o| {
            let c = Vec3::new(o.center[0], o.center[1], o.center.get(2).copied().unwrap_or(0.0));
            (p - c).length() >= ri + o.radius
        }) && sc.arena.axes().all(|(k, lo, hi)| p[k] >= lo + ri && p[k] <= hi - ri)
    };
    if sc.init == Init::Arena {
        return draw_in_arena(sc, stream, &fits, x, goals);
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
            &|i, p| fits(i, widen(p)),
            &mut s32,
            &mut g32,
        );
        for i in 0..n {
            x[i] = widen(&s32[i]);
            goals[i] = widen(&g32[i]);
        }
        return ok;
    }
    let point = |v: &[f64]| Vec3::new(v[0], v[1], v.get(2).copied().unwrap_or(0.0));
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
            let apart =
                (0..i).all(|j| (x[i] - x[j]).length() >= sc.min_separation.max(sc.radius_of(i) + sc.radius_of(j)));
            if !apart || !fits(i, x[i]) {
                continue 'attempt;
            }
        }
        return true;
    }
    false
}

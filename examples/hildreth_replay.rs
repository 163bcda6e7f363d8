//! How many sweeps the gpu backend's swarm QP needs, replayed on the cpu: each rollout of the
//! swarm preset runs with the exact f64 dual solver (the cpu backend's), and at every step the
//! kernel's method — Hildreth's coordinate ascent in f32, over-relaxed, warm-started from the
//! last two steps' multipliers extrapolated, ended by the f32 KKT check (shaders/qp_swarm.wgsl)
//! — solves the same QP beside it. Prints the mean sweeps a solve, the sweeps a step of a group
//! of 8 or 32 rollouts in lockstep (the slowest of the group each step), and the share of
//! rollouts with some solve over a few sweep caps (`--qp-sweeps`; 2 000 by default): the
//! rollouts the gpu backend hands to the cpu backend (docs/design.md §2.2).
//!
//! Run with `cargo run --release --example hildreth_replay -- AGENTS ROLLOUTS [OMEGA_LATE [BETA]]`
//! (BETA the warm start's extrapolation, `QP_EXTRAPOLATE_F32` by default; 0 starts from the last
//! step's multipliers alone).

use psicert::backend::gpu::{
    QP_EXTRAPOLATE_F32, QP_MAX_SWEEPS, QP_OMEGA_F32, QP_OMEGA_LATE_F32, QP_OMEGA_SWITCH, QP_SWARM_TOL_F32,
};
use psicert::qp::{DualQp, Qp, QpSolver, Vec3};
use psicert::scenario::Scenario;
use psicert::simulate;

type V = [f32; 3];

fn dot(a: V, b: V) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: V, b: V) -> V {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The exact solver drives the rollout; the f32 method is replayed beside it.
struct Replay {
    exact: DualQp,
    omega_late: f32,
    beta: f32,
    /// The multipliers of the last step and of the one before.
    lambda: Vec<f32>,
    prev: Vec<f32>,
    /// Sweeps of each solve of the current rollout (the cap + 1 when it never passed).
    sweeps: Vec<u32>,
}

impl Replay {
    /// The kernel's qp_solve, counting sweeps (0 on the fast path).
    fn hildreth(&mut self, qp: &Qp) -> u32 {
        let f = |x: &Vec3| [x.x as f32, x.y as f32, x.z as f32];
        let unom: Vec<V> = qp.u_nom.iter().map(f).collect();
        let cons: Vec<(V, f32, usize, usize)> =
            qp.constraints.iter().map(|c| (f(&c.c), c.b as f32, c.i, c.j)).collect();
        self.lambda.resize(cons.len(), 0.0);
        self.prev.resize(cons.len(), 0.0);
        if cons.iter().all(|&(c, b, i, j)| dot(c, sub(unom[i], unom[j])) >= b) {
            self.lambda.iter_mut().for_each(|l| *l = 0.0);
            self.prev.iter_mut().for_each(|l| *l = 0.0);
            return 0;
        }
        // The start, as the kernel's: the last two steps' multipliers extrapolated.
        for (l, prev) in self.lambda.iter_mut().zip(&mut self.prev) {
            let last = *l;
            *l = (last + self.beta * (last - *prev)).max(0.0);
            *prev = last;
        }
        let primal = |lambda: &[f32]| {
            let mut u = unom.clone();
            for (&l, &(c, _, i, j)) in lambda.iter().zip(&cons) {
                if l != 0.0 {
                    for e in 0..3 {
                        u[i][e] += l * c[e];
                        u[j][e] -= l * c[e];
                    }
                }
            }
            u
        };
        let kkt = |u: &[V], lambda: &[f32]| {
            cons.iter().zip(lambda).all(|(&(c, b, i, j), &l)| {
                let s = dot(c, sub(u[i], u[j])) - b;
                let len = |v: V| dot(v, v).sqrt();
                let tol = QP_SWARM_TOL_F32 * (1.0 + b.abs() + len(c) * (len(unom[i]) + len(unom[j])));
                s >= -tol && (l * 2.0 * dot(c, c)).min(s.abs()) <= tol
            })
        };
        // 1/G_pp and the movement test's bound on |Δλ|, once a solve.
        let g_inv: Vec<f32> =
            cons.iter().map(|&(c, ..)| 2.0 * dot(c, c)).map(|g| if g > 0.0 { 1.0 / g } else { 0.0 }).collect();
        let still: Vec<f32> =
            cons.iter().zip(&g_inv).map(|(&(_, b, ..), &gi)| QP_SWARM_TOL_F32 * (1.0 + b.abs()) * gi).collect();
        let mut u = primal(&self.lambda);
        for sweep in 0..QP_MAX_SWEEPS {
            let omega = if sweep >= QP_OMEGA_SWITCH { self.omega_late } else { QP_OMEGA_F32 };
            let mut moved = false;
            for (p, &(c, b, i, j)) in cons.iter().enumerate() {
                let s = dot(c, sub(u[i], u[j])) - b;
                let l = self.lambda[p];
                let d = (-l).max(-omega * s * g_inv[p]);
                self.lambda[p] = l + d;
                for e in 0..3 {
                    u[i][e] += d * c[e];
                    u[j][e] -= d * c[e];
                }
                moved |= d.abs() > still[p];
            }
            if !moved {
                u = primal(&self.lambda);
                if kkt(&u, &self.lambda) {
                    return sweep + 1;
                }
            }
        }
        QP_MAX_SWEEPS + 1
    }
}

impl QpSolver for Replay {
    fn new_rollout(&mut self) {
        self.exact.new_rollout();
        self.lambda.clear();
        self.prev.clear();
        self.sweeps.clear();
    }

    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        let n = self.hildreth(qp);
        self.sweeps.push(n);
        self.exact.solve(qp, u)
    }
}

fn main() {
    let arg = |k: usize, default: &str| std::env::args().nth(k).unwrap_or_else(|| default.to_string());
    let agents: usize = arg(1, "16").parse().expect("AGENTS: an integer 4..=32");
    let rollouts: u64 = arg(2, "200").parse().expect("ROLLOUTS: an integer");
    let omega_late: f32 = arg(3, &QP_OMEGA_LATE_F32.to_string()).parse().expect("OMEGA_LATE: a number");
    let beta: f32 = arg(4, &QP_EXTRAPOLATE_F32.to_string()).parse().expect("BETA: a number");
    let sc = Scenario { agents, ..Scenario::default() }.swarm();
    let mut r =
        Replay { exact: DualQp::default(), omega_late, beta, lambda: Vec::new(), prev: Vec::new(), sweeps: Vec::new() };
    let (mut worst, mut total, mut solves) = (Vec::new(), 0u64, 0u64);
    let mut each: Vec<Vec<u32>> = Vec::new();
    for index in 0..rollouts {
        simulate(&sc, index, &mut r, None);
        worst.push(r.sweeps.iter().copied().max().unwrap_or(0));
        total += r.sweeps.iter().map(|&s| u64::from(s)).sum::<u64>();
        solves += r.sweeps.len() as u64;
        each.push(r.sweeps.clone());
    }
    println!(
        "swarm N = {agents}, {rollouts} rollouts, ω = {QP_OMEGA_F32} then {omega_late} from sweep {QP_OMEGA_SWITCH}, \
         β = {beta}: {:.1} sweeps a solve",
        total as f64 / solves.max(1) as f64
    );
    // Lanes in lockstep (lavapipe's 8, a warp's 32) wait for the group's slowest solve each step.
    for width in [8, 32] {
        let (mut sum, mut steps) = (0u64, 0u64);
        for group in each.chunks(width) {
            let longest = group.iter().map(Vec::len).max().unwrap_or(0);
            for k in 0..longest {
                sum += u64::from(group.iter().filter_map(|s| s.get(k)).copied().max().unwrap_or(0));
                steps += 1;
            }
        }
        println!("  groups of {width:>2} in lockstep: {:.1} sweeps a step", sum as f64 / steps.max(1) as f64);
    }
    for cap in [QP_OMEGA_SWITCH, 500, QP_MAX_SWEEPS] {
        let over = worst.iter().filter(|&&w| w > cap).count();
        println!("  rollouts with a solve over {cap:>4} sweeps: {:5.1}%", 100.0 * over as f64 / rollouts as f64);
    }
}

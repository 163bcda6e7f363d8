//! Whether the cpu backend's dual active-set method (src/qp/dual.rs) would work in the gpu
//! kernel, replayed on the cpu: each rollout of the swarm preset runs with the exact f64 solver,
//! and at every step the same method in f32 — laid out as a shader would hold it (R packed
//! column by column, the warm start from the last step's positive multipliers, the kernel's f32
//! KKT check on u rebuilt from the multipliers) — solves the same QP beside it. Prints the share
//! of solves whose f32 answer passes the check, the method's iterations, the loop iterations a
//! solve runs over the active set (what lavapipe counts against its limit a dispatch, and what a
//! group of lanes in lockstep waits for), and the f32 answer's distance from the f64 optimum.
//! (The kernel now holds the method written out, src/backend/gpu/dual.rs: the same steps, with a
//! drop rebuilding R by Cholesky of the packed slots where this twin turns it by Givens rotations,
//! so its last bits differ; the loop counts here are those of the earlier form with arrays.)
//!
//! Run with `cargo run --release --example dual_f32_replay -- AGENTS ROLLOUTS [STEPS]` (K = 50 by
//! default; the preset's v_max follows K).

use psicert::backend::gpu::{QP_DUAL_DEPENDENT_F32, QP_DUAL_VIOLATED_F32, QP_SWARM_TOL_F32};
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

fn axpy(y: &mut V, t: f32, x: V) {
    for e in 0..3 {
        y[e] += t * x[e];
    }
}

/// A constraint enters when violated by more than this times its scale, and a new normal is
/// dependent on the active ones when its part outside their span is below `DEPENDENT` of its
/// length: the kernel's settings.
const VIOLATED: f32 = QP_DUAL_VIOLATED_F32 * QP_SWARM_TOL_F32;
const DEPENDENT: f32 = QP_DUAL_DEPENDENT_F32;

#[derive(Default)]
struct Gi {
    cons: Vec<(V, f32, usize, usize)>,
    unom: Vec<V>,
    nv: usize,
    r: Vec<f32>,
    g2: Vec<f32>,
    act: Vec<usize>,
    mu: Vec<f32>,
    is_act: Vec<bool>,
    rr: Vec<f32>,
    inv: Vec<f32>,
    z: Vec<V>,
    stp: Vec<f32>,
    y: Vec<f32>,
    v: Vec<V>,
    /// Per pair, the last solve's multipliers: the warm start.
    lambda: Vec<f32>,
    /// Loop iterations over the active set in this solve, and the method's iterations.
    loops: u64,
    iterations: u64,
}

fn at(k: usize, l: usize) -> usize {
    k * (k + 1) / 2 + l
}

impl Gi {
    fn gram(&self, a: usize, b: usize) -> f32 {
        let (ca, _, ai, aj) = self.cons[a];
        let (cb, _, bi, bj) = self.cons[b];
        let k = i32::from(ai == bi) - i32::from(ai == bj) - i32::from(aj == bi) + i32::from(aj == bj);
        if k == 0 {
            0.0
        } else {
            k as f32 * dot(ca, cb)
        }
    }

    fn along(&self, p: usize, w: &[V]) -> f32 {
        let (c, _, i, j) = self.cons[p];
        dot(c, sub(w[i], w[j]))
    }

    /// RᵀR x = x in place (length q).
    fn gram_solve(&mut self, x: &mut [f32]) {
        let q = x.len();
        for k in 0..q {
            let mut e = x[k];
            for l in 0..k {
                e -= self.rr[at(k, l)] * x[l];
            }
            x[k] = e * self.inv[k];
            self.loops += 1 + k as u64;
        }
        for k in (0..q).rev() {
            let mut e = x[k];
            for m in k + 1..q {
                e -= self.rr[at(m, k)] * x[m];
            }
            x[k] = e * self.inv[k];
            self.loops += (q - k) as u64;
        }
    }

    fn subtract_span(&mut self, x: &[f32]) {
        for (k, &xk) in x.iter().enumerate() {
            let (c, _, i, j) = self.cons[self.act[k]];
            axpy(&mut self.z[i], -xk, c);
            axpy(&mut self.z[j], xk, c);
        }
        self.loops += x.len() as u64;
    }

    fn directions(&mut self, p: usize) -> f32 {
        let q = self.act.len();
        let (c, _, i, j) = self.cons[p];
        self.z.iter_mut().for_each(|x| *x = [0.0; 3]);
        self.z[i] = c;
        self.z[j] = [-c[0], -c[1], -c[2]];
        let mut stp: Vec<f32> = (0..q).map(|k| self.gram(self.act[k], p)).collect();
        self.loops += q as u64;
        self.gram_solve(&mut stp);
        self.subtract_span(&stp);
        if q > 0 {
            let mut w: Vec<f32> = (0..q).map(|k| self.along(self.act[k], &self.z.clone())).collect();
            self.loops += q as u64;
            self.gram_solve(&mut w);
            self.subtract_span(&w);
            for (s, x) in stp.iter_mut().zip(&w) {
                *s += x;
            }
        }
        self.y.clear();
        for k in 0..q {
            let mut s = 0.0;
            for m in k..q {
                s += self.rr[at(m, k)] * stp[m];
            }
            self.y.push(s);
            self.loops += (q - k) as u64;
        }
        self.stp = stp;
        self.z.iter().map(|x| dot(*x, *x)).sum()
    }

    fn add(&mut self, p: usize, mu: f32, znorm: f32) {
        let q = self.act.len();
        for k in 0..q {
            self.rr[at(q, k)] = self.y[k];
        }
        self.rr[at(q, q)] = znorm;
        self.loops += q as u64;
        self.inv.push(1.0 / znorm);
        self.act.push(p);
        self.mu.push(mu);
        self.is_act[p] = true;
    }

    /// Drops position l: each later column moves one left, rotated by the Givens rotations of
    /// the columns before it, then rotated back to triangular by its own.
    fn drop_at(&mut self, l: usize) {
        let q = self.act.len();
        let (mut gc, mut gs) = (vec![0.0f32; q], vec![0.0f32; q]);
        for col in l..q - 1 {
            let mut t: Vec<f32> = (0..=col + 1).map(|x| self.rr[at(col + 1, x)]).collect();
            for x in l..col {
                let (a, b) = (t[x], t[x + 1]);
                t[x] = gc[x] * a + gs[x] * b;
                t[x + 1] = -gs[x] * a + gc[x] * b;
            }
            let (a, b) = (t[col], t[col + 1]);
            let rho = (a * a + b * b).sqrt();
            let (c, s) = if b != 0.0 { (a / rho, b / rho) } else { (1.0, 0.0) };
            gc[col] = c;
            gs[col] = s;
            t[col] = if b != 0.0 { rho } else { a };
            for x in 0..=col {
                self.rr[at(col, x)] = t[x];
            }
            self.loops += 2 * (col + 2) as u64;
        }
        self.inv.truncate(l);
        for x in l..q - 1 {
            self.inv.push(1.0 / self.rr[at(x, x)]);
        }
        let m = self.act.remove(l);
        self.mu.remove(l);
        self.is_act[m] = false;
        self.loops += (q - l) as u64;
    }

    fn scale(&self, p: usize) -> f32 {
        let (c, b, i, j) = self.cons[p];
        let len = |v: V| dot(v, v).sqrt();
        1.0 + b.abs() + len(c) * (len(self.unom[i]) + len(self.unom[j]))
    }

    fn most_violated(&self) -> Option<usize> {
        let mut best = None;
        let mut best_d = 0.0f32;
        for p in 0..self.cons.len() {
            if self.is_act[p] || self.g2[p] == 0.0 {
                continue;
            }
            let s = self.along(p, &self.v) - self.r[p];
            if s < -VIOLATED * self.scale(p) {
                let d = s / self.g2[p].sqrt();
                if best.is_none() || d < best_d {
                    best = Some(p);
                    best_d = d;
                }
            }
        }
        best
    }

    fn primal(&self) -> Vec<V> {
        let mut u = self.unom.clone();
        for (p, &l) in self.lambda.iter().enumerate() {
            if l != 0.0 {
                let (c, _, i, j) = self.cons[p];
                axpy(&mut u[i], l, c);
                axpy(&mut u[j], -l, c);
            }
        }
        u
    }

    fn kkt(&self, u: &[V]) -> bool {
        self.cons.iter().zip(&self.lambda).enumerate().all(|(p, (&(c, b, i, j), &l))| {
            let s = dot(c, sub(u[i], u[j])) - b;
            let tol = QP_SWARM_TOL_F32 * self.scale(p);
            s >= -tol && (l * 2.0 * dot(c, c)).min(s.abs()) <= tol
        })
    }

    /// The f32 method on `qp`: Some(u) when its answer passes the check.
    fn solve(&mut self, qp: &Qp) -> Option<Vec<V>> {
        let f = |x: &Vec3| [x.x as f32, x.y as f32, x.z as f32];
        self.unom = qp.u_nom.iter().map(f).collect();
        self.cons = qp.constraints.iter().map(|c| (f(&c.c), c.b as f32, c.i, c.j)).collect();
        let m = self.cons.len();
        self.lambda.resize(m, 0.0);
        self.loops = 0;
        self.iterations = 0;
        self.nv = qp.dim * qp.u_nom.len();
        self.r = self.cons.iter().map(|&(c, b, i, j)| b - dot(c, sub(self.unom[i], self.unom[j]))).collect();
        if self.r.iter().all(|&r| r <= 0.0) {
            self.lambda.iter_mut().for_each(|l| *l = 0.0);
            return Some(self.unom.clone());
        }
        self.g2 = self.cons.iter().map(|&(c, ..)| 2.0 * dot(c, c)).collect();
        self.act.clear();
        self.mu.clear();
        self.inv.clear();
        self.is_act = vec![false; m];
        self.rr = vec![0.0; at(self.nv, 0) + self.nv];
        self.v = vec![[0.0; 3]; self.unom.len()];
        self.z = self.v.clone();
        // The warm start: the last solve's positive multipliers, factored in pair order (at most
        // n·N of them looked at, as the kernel does).
        let candidates: Vec<usize> =
            (0..m).filter(|&p| self.lambda[p] > 0.0 && self.g2[p] > 0.0).take(self.nv).collect();
        for p in candidates {
            let q = self.act.len();
            if q == self.nv {
                break;
            }
            let mut y = vec![0.0f32; q];
            for k in 0..q {
                let mut e = self.gram(self.act[k], p);
                for l in 0..k {
                    e -= self.rr[at(k, l)] * y[l];
                }
                y[k] = e * self.inv[k];
                self.loops += 1 + k as u64;
            }
            let d = self.g2[p] - y.iter().map(|x| x * x).sum::<f32>();
            self.loops += q as u64;
            if d > DEPENDENT * DEPENDENT * self.g2[p] {
                self.y = y;
                self.add(p, 0.0, d.sqrt());
            }
        }
        loop {
            let mut w: Vec<f32> = self.act.iter().map(|&a| self.r[a]).collect();
            self.gram_solve(&mut w);
            let worst = (0..w.len()).filter(|&k| w[k] < 0.0).min_by(|&a, &b| w[a].total_cmp(&w[b]));
            match worst {
                Some(l) => self.drop_at(l),
                None => {
                    self.mu = w;
                    break;
                }
            }
        }
        for k in 0..self.act.len() {
            let (c, _, i, j) = self.cons[self.act[k]];
            axpy(&mut self.v[i], self.mu[k], c);
            axpy(&mut self.v[j], -self.mu[k], c);
        }
        let cap = 4 * (m + self.nv) + 16;
        let mut ok = true;
        'outer: while let Some(p) = self.most_violated() {
            let mut mu_p = 0.0;
            loop {
                self.iterations += 1;
                if self.iterations as usize > cap {
                    ok = false;
                    break 'outer;
                }
                let zg = self.directions(p);
                let dependent = zg <= DEPENDENT * DEPENDENT * self.g2[p];
                let (mut t1, mut limit) = (f32::INFINITY, None);
                for (x, (&s, &mu)) in self.stp.iter().zip(&self.mu).enumerate() {
                    if s > 0.0 && mu / s < t1 {
                        t1 = mu / s;
                        limit = Some(x);
                    }
                }
                let slack = self.along(p, &self.v) - self.r[p];
                let t2 = if dependent { f32::INFINITY } else { (-slack / zg).max(0.0) };
                let t = t1.min(t2);
                if !t.is_finite() {
                    ok = false;
                    break 'outer;
                }
                if !dependent {
                    for a in 0..self.v.len() {
                        let zk = self.z[a];
                        axpy(&mut self.v[a], t, zk);
                    }
                }
                for (mu, s) in self.mu.iter_mut().zip(&self.stp) {
                    *mu = (*mu - t * s).max(0.0);
                }
                mu_p += t;
                if t2 <= t1 {
                    self.add(p, mu_p, zg.sqrt());
                    break;
                }
                self.drop_at(limit.expect("t1 finite"));
            }
        }
        self.lambda.iter_mut().for_each(|l| *l = 0.0);
        for (k, &a) in self.act.iter().enumerate() {
            self.lambda[a] = self.mu[k];
        }
        let u = self.primal();
        (ok && self.kkt(&u)).then_some(u)
    }
}

/// The exact solver drives the rollout; the f32 method is replayed beside it.
#[derive(Default)]
struct Replay {
    exact: DualQp,
    gi: Gi,
    solves: u64,
    passed: u64,
    fast: u64,
    iterations: u64,
    worst_u: f64,
    /// Loop iterations of each solve of the current rollout.
    loops: Vec<u64>,
}

impl QpSolver for Replay {
    fn new_rollout(&mut self) {
        self.exact.new_rollout();
        self.gi.lambda.clear();
        self.loops.clear();
    }

    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        let answer = self.gi.solve(qp);
        let ok = self.exact.solve(qp, u);
        self.solves += 1;
        self.loops.push(self.gi.loops);
        self.iterations += self.gi.iterations;
        self.fast += u64::from(self.gi.loops == 0 && self.gi.iterations == 0);
        if let Some(g) = answer {
            self.passed += 1;
            for (a, b) in g.iter().zip(u.iter()) {
                let d = (0..3).map(|e| (f64::from(a[e]) - b[e]).abs()).fold(0.0, f64::max);
                self.worst_u = self.worst_u.max(d / (1.0 + b.length()));
            }
        }
        ok
    }
}

fn main() {
    let arg = |k: usize, default: &str| std::env::args().nth(k).unwrap_or_else(|| default.to_string());
    let agents: usize = arg(1, "16").parse().expect("AGENTS: an integer 4..=32");
    let rollouts: u64 = arg(2, "200").parse().expect("ROLLOUTS: an integer");
    let steps: usize = arg(3, "50").parse().expect("STEPS: an integer");
    let sc = Scenario { agents, steps, ..Scenario::default() }.swarm();
    let mut r = Replay::default();
    let mut each: Vec<Vec<u64>> = Vec::new();
    for index in 0..rollouts {
        simulate(&sc, index, &mut r, None);
        each.push(r.loops.clone());
    }
    let total: u64 = each.iter().flatten().sum();
    println!(
        "swarm N = {agents}, K = {steps}, {rollouts} rollouts: {} solves, {:.3}% pass the f32 check, {:.2} iterations a solve, \
         {:.0} loop iterations a solve (max {}), worst |u − u*|/(1 + |u*|) {:.2e}",
        r.solves,
        100.0 * r.passed as f64 / r.solves as f64,
        r.iterations as f64 / r.solves as f64,
        total as f64 / r.solves as f64,
        each.iter().flatten().max().unwrap_or(&0),
        r.worst_u
    );
    for width in [8, 32] {
        let (mut sum, mut steps) = (0u64, 0u64);
        for group in each.chunks(width) {
            let longest = group.iter().map(Vec::len).max().unwrap_or(0);
            for k in 0..longest {
                sum += group.iter().filter_map(|s| s.get(k)).copied().max().unwrap_or(0);
                steps += 1;
            }
        }
        println!("  groups of {width:>2} in lockstep: {:.0} loop iterations a step", sum as f64 / steps.max(1) as f64);
    }
}

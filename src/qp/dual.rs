//! The QP for any N (docs/design.md §2.1): the dual active-set method of Goldfarb and Idnani, with
//! the KKT conditions checked at the end of every solve.
//!
//! With v = u − u_nom (stacked, n·N components) the problem is min ½‖v‖² s.t. g_mᵀv ≥ r_m, where
//! g_m is +c_m at agent i and −c_m at agent j and r_m = b_m − c_mᵀ(u_nom,i − u_nom,j). The method
//! starts at the unconstrained optimum v = 0 and adds violated constraints one at a time, each
//! time moving to the optimum of the constraints added so far; a constraint whose multiplier
//! would turn negative, or one the new normal depends on, leaves the active set. Every step keeps
//! the active normals linearly independent and the multipliers non-negative, so it ends, in
//! finitely many steps, at the exact optimum — with dependent constraints (collinear agents)
//! handled by the dual-only step rather than by a tolerance on a singular matrix.
//!
//! The active normals are held by the triangular R of N_A = Q R (RᵀR = N_AᵀN_A) alone: Q is never
//! formed. The part z of a new normal outside the active span is g_p − N_A (N_AᵀN_A)⁻¹N_Aᵀg_p,
//! computed twice over (classical Gram–Schmidt with one reorthogonalisation, accurate to round-off
//! times the span's condition) from the sparse normals — each touches two agents — so one
//! iteration costs O(q² + M) for q active constraints of M, not O((nN)²); a drop restores R by
//! Givens rotations.
//!
//! Constraints enter only when violated, so pairs far apart — most of them in a swarm — cost one
//! slack evaluation per step and never touch the factorisation (constraint generation, exact).
//!
//! The answer is accepted only if it passes the KKT check (`DualQp::kkt_holds`, tolerance
//! `KKT_TOLERANCE`); otherwise the step is a counted solver failure and `u` holds the last
//! iterate.

use super::{PairConstraint, Qp, QpSolver, Vec3};

/// τ of the KKT check (docs/design.md §2.1): each constraint may be violated by τ(1 + |b|) (the
/// exactness contract's own scale, which does not grow with u), an active one (λ > 0) may be
/// slack by τ(1 + |b| + ‖c‖(‖u_i‖ + ‖u_j‖)) (the magnitude of the terms its slack sums), and the
/// stationarity residual ‖v − Σ μ_m g_m‖ may be τ(1 + ‖v‖ + Σ μ_m ‖g_m‖).
pub const KKT_TOLERANCE: f64 = 1e-9;
/// A constraint enters when violated by more than this times its scale: far below the check's τ,
/// so that the method, not round-off, decides.
const VIOLATED: f64 = 1e-12;
/// The new normal counts as dependent on the active ones when its part outside their span is
/// below this times its length.
const DEPENDENT: f64 = 1e-11;

/// The solver's scratch, reused between solves (one per worker thread).
#[derive(Clone, Debug, Default)]
pub struct DualQp {
    /// n·N, the stacked dimension.
    nv: usize,
    /// v = u − u_nom, per agent (components at or beyond `dim` stay zero).
    v: Vec<Vec3>,
    /// r_m and ‖g_m‖² = 2‖c_m‖².
    r: Vec<f64>,
    g2: Vec<f64>,
    /// The active constraints, their multipliers μ (λ = 2μ), and whether each constraint is one.
    active: Vec<usize>,
    mu_a: Vec<f64>,
    is_active: Vec<bool>,
    /// R, upper triangular, column-major with stride nv (q ≤ nv: the active normals stay
    /// independent), and 1/R_kk.
    rr: Vec<f64>,
    inv: Vec<f64>,
    /// z, the new normal's part outside the active span (per agent), and its coefficients
    /// `step` = (N_AᵀN_A)⁻¹N_Aᵀg_p (the dual step); `y` = R·step, `w` scratch.
    z: Vec<Vec3>,
    step: Vec<f64>,
    y: Vec<f64>,
    w: Vec<f64>,
    /// The active set of the previous step of this rollout: the next solve starts from it.
    warm: Vec<usize>,
    /// The Gram matrix of a long warm start's set, and which of its constraints it keeps.
    gram: Vec<f64>,
    rows: Vec<usize>,
    /// The multipliers of the last solve, per constraint, and the KKT check's Σ μ g.
    mu: Vec<f64>,
    sum: Vec<Vec3>,
    /// ‖u_a‖ per agent (u_nom in a solve, u in the check), for the scales.
    lens: Vec<f64>,
    /// What the solver did, summed over its life.
    pub stats: DualStats,
}

/// What the dual solver did, summed over solves.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DualStats {
    /// Solves that left the fast path (some constraint violated at u_nom).
    pub active_solves: u64,
    /// Constraints added to the active set.
    pub added: u64,
    /// Constraints dropped from it.
    pub dropped: u64,
    /// Constraints the warm start took from the previous step.
    pub warm: u64,
    /// Solves that failed the KKT check.
    pub failures: u64,
}

/// A Givens rotation (c, s) with c·a + s·b = ρ, −s·a + c·b = 0; returns (c, s, ρ).
#[inline]
fn givens(a: f64, b: f64) -> (f64, f64, f64) {
    let rho = (a * a + b * b).sqrt();
    (a / rho, b / rho, rho)
}

/// g_aᵀg_b: ±c_aᵀc_b for each agent the two pairs share.
#[inline]
fn gram_entry(a: &PairConstraint, b: &PairConstraint) -> f64 {
    let s = |x: usize, y: usize| i32::from(x == y);
    let k = s(a.i, b.i) - s(a.i, b.j) - s(a.j, b.i) + s(a.j, b.j);
    if k == 0 {
        0.0
    } else {
        f64::from(k) * a.c.dot(b.c)
    }
}

/// Sums at least this long are split (`dot4`), and a back substitution longer than this goes by
/// columns (`gram_solve`). No active set of N ≤ 8 in dim 2 (nN = 16) reaches either, so their
/// numbers are those of the plain sums.
const LONG_SUM: usize = 16;
/// A warm start's constraint is kept when the square of its part outside the span of those kept
/// before it exceeds this times ‖g‖² (10⁻⁴ of its length); the others the method adds if needed.
const WARM_KEPT: f64 = 1e-8;
/// A warm start's set longer than this is factored row by row (`warm_factor_by_rows`): 0.87–0.93
/// of the time at N = 24 and 32 (q ≈ 43, 58); at N = 16 (q ≈ 27) more instructions, no gain.
pub(crate) const LONG_WARM: usize = 32;

/// Σ a_k b_k as four interleaved partial sums added pairwise at the end: the chain of dependent
/// additions a quarter as long. The factor's and the substitutions' sums run over the active
/// set, ~60 long at N = 32, where one sum's additions waiting on each other set the pace.
#[inline]
fn dot4(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    if n < LONG_SUM {
        return a.iter().zip(b).map(|(x, y)| x * y).sum();
    }
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    let mut s = [0.0; 4];
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            s[l] += x[l] * y[l];
        }
    }
    let mut t = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        t += x * y;
    }
    ((s[0] + s[1]) + (s[2] + s[3])) + t
}

/// Σ‖w_a‖², summed component by component in the order of the stacked vector.
#[inline]
fn norm2(w: &[Vec3]) -> f64 {
    w.iter().fold(0.0, |s, x| s + x.x * x.x + x.y * x.y + x.z * x.z)
}

impl DualQp {
    /// Constraint c's scale 1 + |b| + ‖c‖(‖u_nom,i‖ + ‖u_nom,j‖), from ‖g‖² = `g2`.
    #[inline]
    fn scale(&self, c: &PairConstraint, g2: f64) -> f64 {
        1.0 + c.b.abs() + (0.5 * g2).sqrt() * (self.lens[c.i] + self.lens[c.j])
    }

    /// g_mᵀw = c_mᵀ(w_i − w_j).
    #[inline]
    fn along(c: &PairConstraint, w: &[Vec3]) -> f64 {
        c.c.dot(w[c.i] - w[c.j])
    }

    fn reset(&mut self, qp: &Qp) {
        let (agents, m) = (qp.u_nom.len(), qp.constraints.len());
        self.nv = agents * qp.dim;
        self.v.clear();
        self.v.resize(agents, Vec3::ZERO);
        self.r.clear();
        self.g2.clear();
        self.lens.clear();
        self.lens.extend(qp.u_nom.iter().map(|x| x.length()));
        self.r.extend(qp.constraints.iter().map(|c| c.b - c.c.dot(qp.u_nom[c.i] - qp.u_nom[c.j])));
        self.g2.extend(qp.constraints.iter().map(|c| 2.0 * c.c.length_squared()));
        self.active.clear();
        self.mu_a.clear();
        self.is_active.clear();
        self.is_active.resize(m, false);
        self.mu.clear();
        self.mu.resize(m, 0.0);
    }

    /// The factorisation of an empty active set. R's storage is not cleared: `add` writes a
    /// column's rows 0 … q and nothing reads below the diagonal.
    fn reset_factors(&mut self) {
        let nv = self.nv;
        self.rr.resize(self.rr.len().max(nv * nv), 0.0);
        self.inv.clear();
        self.z.resize(self.v.len(), Vec3::ZERO);
    }

    /// The most violated constraint (by distance to its half-space) not yet active.
    fn most_violated(&self, qp: &Qp) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        for (m, c) in qp.constraints.iter().enumerate() {
            if self.is_active[m] || self.g2[m] == 0.0 && self.r[m] <= 0.0 {
                continue;
            }
            let s = Self::along(c, &self.v) - self.r[m];
            // The scale (a square root) only for the few constraints not met.
            if s < 0.0 && s < -VIOLATED * self.scale(c, self.g2[m]) {
                let dist = if self.g2[m] > 0.0 { s / self.g2[m].sqrt() } else { f64::NEG_INFINITY };
                if best.is_none_or(|(_, b)| dist < b) {
                    best = Some((m, dist));
                }
            }
        }
        best
    }

    /// Solves RᵀR x = x in place (x of length q), with `inv` the reciprocals of R's diagonal
    /// (no division on the substitutions' critical path).
    fn gram_solve(rr: &[f64], inv: &[f64], nv: usize, x: &mut [f64]) {
        let q = x.len();
        for k in 0..q {
            let e = x[k] - dot4(&rr[k * nv..k * nv + k], &x[..k]);
            x[k] = e * inv[k];
        }
        if q <= LONG_SUM {
            for k in (0..q).rev() {
                let mut e = x[k];
                for m in k + 1..q {
                    e -= rr[m * nv + k] * x[m];
                }
                x[k] = e * inv[k];
            }
            return;
        }
        // A long one by columns: once x_k is known it leaves every earlier entry at once
        // (contiguous, and the chain from one unknown to the next a multiply and a subtraction,
        // not a row's sum; 1.13× faster at N = 32).
        for k in (0..q).rev() {
            let xk = x[k] * inv[k];
            x[k] = xk;
            for (e, &r) in x[..k].iter_mut().zip(&rr[k * nv..k * nv + k]) {
                *e -= r * xk;
            }
        }
    }

    /// z −= Σ_k x_k g_{a_k}.
    fn subtract_span(&mut self, qp: &Qp, x: &[f64]) {
        for (&a, &xk) in self.active.iter().zip(x) {
            let c = &qp.constraints[a];
            self.z[c.i] -= c.c * xk;
            self.z[c.j] += c.c * xk;
        }
    }

    /// z = g_p − N_A step with step = (N_AᵀN_A)⁻¹N_Aᵀg_p, by two passes of Gram–Schmidt;
    /// also y = R·step (the new column of R if p is added). Returns ‖z‖².
    fn directions(&mut self, qp: &Qp, p: usize) -> f64 {
        let (nv, q) = (self.nv, self.active.len());
        let c = qp.constraints[p];
        self.z.iter_mut().for_each(|x| *x = Vec3::ZERO);
        self.z[c.i] = c.c;
        self.z[c.j] = -c.c;
        self.step.clear();
        self.step.extend(self.active.iter().map(|&a| gram_entry(&qp.constraints[a], &c)));
        Self::gram_solve(&self.rr, &self.inv, nv, &mut self.step);
        let step = std::mem::take(&mut self.step);
        self.subtract_span(qp, &step);
        self.step = step;
        // The second pass: what of z the first left inside the span.
        if q > 0 {
            self.w.clear();
            self.w.extend(self.active.iter().map(|&a| Self::along(&qp.constraints[a], &self.z)));
            Self::gram_solve(&self.rr, &self.inv, nv, &mut self.w);
            let w = std::mem::take(&mut self.w);
            self.subtract_span(qp, &w);
            for (s, x) in self.step.iter_mut().zip(&w) {
                *s += x;
            }
            self.w = w;
        }
        self.y.clear();
        for k in 0..q {
            self.y.push((k..q).map(|m| self.rr[m * nv + k] * self.step[m]).sum());
        }
        norm2(&self.z)
    }

    /// Adds constraint `p` with multiplier `mu`; `y` and ‖z‖ (from `directions`) are R's new
    /// column.
    fn add(&mut self, p: usize, mu: f64, znorm: f64) {
        let (nv, q) = (self.nv, self.active.len());
        self.rr[q * nv..q * nv + q].copy_from_slice(&self.y);
        self.rr[q * nv + q] = znorm;
        self.inv.push(1.0 / znorm);
        self.active.push(p);
        self.mu_a.push(mu);
        self.is_active[p] = true;
        self.stats.added += 1;
    }

    /// Drops the active constraint at position `l`, restoring R to triangular form.
    fn drop_at(&mut self, l: usize) {
        let (nv, q) = (self.nv, self.active.len());
        // Remove column l of R, shifting the later ones left.
        for col in l..q - 1 {
            for x in 0..=col + 1 {
                self.rr[col * nv + x] = self.rr[(col + 1) * nv + x];
            }
        }
        for x in 0..nv {
            self.rr[(q - 1) * nv + x] = 0.0;
        }
        // Columns l … q−2 now have one entry below the diagonal: rotate rows x, x+1 of R away.
        for x in l..q - 1 {
            let (a, b) = (self.rr[x * nv + x], self.rr[x * nv + x + 1]);
            if b != 0.0 {
                let (c, s, rho) = givens(a, b);
                self.rr[x * nv + x] = rho;
                self.rr[x * nv + x + 1] = 0.0;
                for col in x + 1..q - 1 {
                    let (ta, tb) = (self.rr[col * nv + x], self.rr[col * nv + x + 1]);
                    self.rr[col * nv + x] = c * ta + s * tb;
                    self.rr[col * nv + x + 1] = -s * ta + c * tb;
                }
            }
        }
        self.inv.truncate(l);
        self.inv.extend((l..q - 1).map(|x| 1.0 / self.rr[x * nv + x]));
        let m = self.active.remove(l);
        self.mu_a.remove(l);
        self.is_active[m] = false;
        self.stats.dropped += 1;
    }

    /// Adds a constraint the warm start keeps, `rkk` its part outside the span of those before it.
    fn add_warm(&mut self, m: usize, rkk: f64) {
        self.add(m, 0.0, rkk);
        self.stats.added -= 1;
        self.stats.warm += 1;
    }

    /// The warm start's factor of W column by column: each constraint's column of R by forward
    /// substitution against the columns kept before it.
    fn warm_factor_by_columns(&mut self, qp: &Qp, warm: &[usize]) {
        let nv = self.nv;
        for &m in warm {
            let q = self.active.len();
            if m >= qp.constraints.len() || self.g2[m] == 0.0 || q == nv {
                continue;
            }
            let (c, g2) = (&qp.constraints[m], self.g2[m]);
            self.y.clear();
            self.y.resize(q, 0.0);
            let (rr, inv, y) = (&self.rr, &self.inv, &mut self.y[..q]);
            for (k, &a) in self.active.iter().enumerate() {
                let col = &rr[k * nv..k * nv + k];
                let e = gram_entry(&qp.constraints[a], c) - dot4(col, &y[..k]);
                y[k] = e * inv[k];
            }
            let d = g2 - self.y.iter().map(|x| x * x).sum::<f64>();
            if d > WARM_KEPT * g2 {
                self.add_warm(m, d.sqrt());
            }
        }
    }

    /// The warm start's factor of a long set W in the right-looking order: each kept row
    /// updates all the rows below it at once, updates that do not wait on one another, where the
    /// column-by-column substitutions are chains q long. The same rule keeps or leaves out each
    /// constraint.
    fn warm_factor_by_rows(&mut self, qp: &Qp, warm: &mut Vec<usize>) {
        let nv = self.nv;
        warm.retain(|&m| m < qp.constraints.len() && self.g2[m] != 0.0);
        let n = warm.len();
        // The Gram matrix of W, upper triangle, row-major with stride n.
        let mut g = std::mem::take(&mut self.gram);
        g.clear();
        g.resize(n * n, 0.0);
        for a in 0..n {
            let ca = &qp.constraints[warm[a]];
            g[a * n + a] = self.g2[warm[a]];
            for b in a + 1..n {
                g[a * n + b] = gram_entry(ca, &qp.constraints[warm[b]]);
            }
        }
        let mut rows = std::mem::take(&mut self.rows);
        rows.clear();
        for k in 0..n {
            let d = g[k * n + k];
            // (False for a NaN d, as the column-by-column rule's test.)
            let outside = d > WARM_KEPT * self.g2[warm[k]];
            if rows.len() == nv || !outside {
                continue;
            }
            let rkk = d.sqrt();
            let inv = 1.0 / rkk;
            g[k * n + k] = rkk;
            for x in &mut g[k * n + k + 1..k * n + n] {
                *x *= inv;
            }
            let (upper, lower) = g.split_at_mut((k + 1) * n);
            let rk = &upper[k * n..k * n + n];
            for i in k + 1..n {
                let f = rk[i];
                if f != 0.0 {
                    let row = &mut lower[(i - k - 1) * n..(i - k) * n];
                    for (x, &r) in row[i..].iter_mut().zip(&rk[i..]) {
                        *x -= f * r;
                    }
                }
            }
            rows.push(k);
        }
        // Each kept row's column of R joins the set as the column-by-column start adds it.
        for &kp in &rows {
            self.y.clear();
            self.y.extend(rows.iter().take_while(|&&kt| kt < kp).map(|&kt| g[kt * n + kp]));
            self.add_warm(warm[kp], g[kp * n + kp]);
        }
        self.gram = g;
        self.rows = rows;
    }

    /// The start of the method from the previous step's active set W (docs/design.md §2.1):
    /// the optimum of min ½‖v‖² s.t. g_wᵀv = r_w over W, whose multipliers μ = (N_WᵀN_W)⁻¹r_W
    /// are dropped from W while one is negative. Any subset of constraints with μ ≥ 0 is a valid
    /// start of the dual method, so this changes the path, never the optimum; consecutive steps
    /// share most of their active set, so most solves then add a constraint or two, not all.
    /// R is built by Cholesky of the Gram matrix (a column whose part outside the span is
    /// below 10⁻⁴ of its length is left out, to be added by the method if it is violated).
    fn warm_start(&mut self, qp: &Qp) {
        let nv = self.nv;
        let mut warm = std::mem::take(&mut self.warm);
        if warm.len() > LONG_WARM {
            self.warm_factor_by_rows(qp, &mut warm);
        } else {
            self.warm_factor_by_columns(qp, &warm);
        }
        loop {
            self.w.clear();
            self.w.extend(self.active.iter().map(|&a| self.r[a]));
            Self::gram_solve(&self.rr, &self.inv, nv, &mut self.w);
            let worst = (0..self.w.len()).filter(|&k| self.w[k] < 0.0).min_by(|&a, &b| self.w[a].total_cmp(&self.w[b]));
            match worst {
                Some(l) => {
                    self.drop_at(l);
                    self.stats.dropped -= 1;
                }
                None => break,
            }
        }
        self.mu_a.clear();
        self.mu_a.extend_from_slice(&self.w);
        for (&a, &mu) in self.active.iter().zip(&self.w) {
            let c = &qp.constraints[a];
            self.v[c.i] += c.c * mu;
            self.v[c.j] -= c.c * mu;
        }
        warm.clear();
        self.warm = warm;
    }

    /// Goldfarb–Idnani from the warm start; false when it stops without an answer (the cap, or a
    /// constraint that no step can meet).
    fn iterate(&mut self, qp: &Qp) -> bool {
        let cap = 4 * (qp.constraints.len() + self.nv) + 16;
        let mut iterations = 0;
        while let Some((p, _)) = self.most_violated(qp) {
            let mut mu_p = 0.0;
            loop {
                iterations += 1;
                if iterations > cap {
                    return false;
                }
                let zg = self.directions(qp, p);
                let dependent = zg <= DEPENDENT * DEPENDENT * self.g2[p];
                // The largest dual step keeping every active multiplier ≥ 0, and who limits it.
                let mut t1 = f64::INFINITY;
                let mut limit = None;
                for (x, (&s, &mu)) in self.step.iter().zip(&self.mu_a).enumerate() {
                    if s > 0.0 && mu / s < t1 {
                        t1 = mu / s;
                        limit = Some(x);
                    }
                }
                let slack = Self::along(&qp.constraints[p], &self.v) - self.r[p];
                let t2 = if dependent { f64::INFINITY } else { (-slack / zg).max(0.0) };
                let t = t1.min(t2);
                if !t.is_finite() {
                    return false;
                }
                if !dependent {
                    for (vk, zk) in self.v.iter_mut().zip(&self.z) {
                        *vk += *zk * t;
                    }
                }
                for (mu, s) in self.mu_a.iter_mut().zip(&self.step) {
                    *mu = (*mu - t * s).max(0.0);
                }
                mu_p += t;
                if t2 <= t1 {
                    self.add(p, mu_p, zg.sqrt());
                    break;
                }
                let l = limit.expect("t1 is finite only with a limiting constraint");
                self.drop_at(l);
            }
        }
        true
    }

    /// The KKT conditions of docs/design.md §2.1 at `u` with the multipliers of the last solve.
    pub fn kkt_holds(&mut self, qp: &Qp, u: &[Vec3]) -> bool {
        let tau = KKT_TOLERANCE;
        let mut sum = std::mem::take(&mut self.sum);
        sum.clear();
        sum.resize(u.len(), Vec3::ZERO);
        self.lens.clear();
        self.lens.extend(u.iter().map(|x| x.length()));
        let mut size = 0.0;
        for (m, c) in qp.constraints.iter().enumerate() {
            let slack = c.slack(u);
            let mu = self.mu.get(m).copied().unwrap_or(0.0);
            if !slack.is_finite() || mu < 0.0 {
                self.sum = sum;
                return false;
            }
            // A constraint met with μ = 0 passes whatever its scale (no square root for it).
            if slack < 0.0 || mu > 0.0 {
                let cn = c.c.length();
                let terms = 1.0 + c.b.abs() + cn * (self.lens[c.i] + self.lens[c.j]);
                if slack < -tau * (1.0 + c.b.abs()) || (mu > 0.0 && slack > tau * terms) {
                    self.sum = sum;
                    return false;
                }
                sum[c.i] += mu * c.c;
                sum[c.j] -= mu * c.c;
                size += mu * std::f64::consts::SQRT_2 * cn;
            }
        }
        let (mut residual, mut v2) = (0.0, 0.0);
        for ((ui, un), s) in u.iter().zip(qp.u_nom).zip(&sum) {
            let v = *ui - *un;
            residual += (v - *s).length_squared();
            v2 += v.length_squared();
        }
        self.sum = sum;
        residual.sqrt() <= tau * (1.0 + v2.sqrt() + size)
    }

    /// The multipliers λ_m of the last solve, for the objective Σ‖u_i − u_nom,i‖² (0 for
    /// constraints not active).
    pub fn multipliers(&self) -> impl Iterator<Item = f64> + '_ {
        self.mu.iter().map(|&m| 2.0 * m)
    }

    /// The constraints active in the last solve.
    pub fn active(&self) -> &[usize] {
        &self.active
    }

    /// min |R_kk| / max |R_kk| of the last active set: near 0 when its normals are nearly
    /// dependent (and the multipliers of the optimum nearly arbitrary); 1 when empty.
    pub fn active_independence(&self) -> f64 {
        let nv = self.nv;
        let diag = (0..self.active.len()).map(|k| self.rr[k * nv + k].abs());
        let (lo, hi) = diag.fold((f64::INFINITY, 0.0f64), |(lo, hi), x| (lo.min(x), hi.max(x)));
        if hi == 0.0 {
            1.0
        } else {
            lo / hi
        }
    }
}

impl QpSolver for DualQp {
    fn new_rollout(&mut self) {
        self.warm.clear();
    }

    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        self.reset(qp);
        // The fast path: u_nom meets every constraint, and is the optimum.
        if self.r.iter().all(|&r| r <= 0.0) {
            self.warm.clear();
            u.copy_from_slice(qp.u_nom);
            return true;
        }
        self.stats.active_solves += 1;
        self.reset_factors();
        self.warm_start(qp);
        let finished = self.iterate(qp);
        for (&m, &mu) in self.active.iter().zip(&self.mu_a) {
            self.mu[m] = mu;
        }
        for ((ua, un), v) in u.iter_mut().zip(qp.u_nom).zip(&self.v) {
            *ua = *un + *v;
        }
        let solved = finished && self.kkt_holds(qp, u);
        self.warm.clear();
        if solved {
            self.warm.extend_from_slice(&self.active);
        } else {
            self.stats.failures += 1;
            if !u.iter().all(|x| x.is_finite()) {
                u.copy_from_slice(qp.u_nom);
            }
        }
        solved
    }
}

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
//! The answer is accepted only if it passes the KKT check (`DualSolver::kkt_holds`, tolerance
//! `Real::KKT_TOLERANCE`); otherwise the step is a counted solver failure and `u` holds the last
//! iterate.
//!
//! The solver is generic over its float type: the cpu backend runs `DualQp` (f64), and
//! `DualSolver<f32>` is the named twin of the gpu kernel's solve (shaders/qp_general.wgsl: the
//! same steps, the same drop rule, the thresholds of `Real` for f32), against which the tests
//! hold the shader on the adapter.

use super::{Qp, QpSolver, Vec3};
use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub, SubAssign};

/// The float type the dual method runs in, with the thresholds sized for it.
pub trait Real:
    Copy
    + Default
    + PartialOrd
    + std::fmt::Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + std::iter::Sum
    + Send
    + Sync
    + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// +∞.
    const INFINITY: Self;
    /// τ of the KKT check (docs/design.md §2.1): each constraint may be violated by τ(1 + |b|)
    /// (the exactness contract's own scale, which does not grow with u), an active one (λ > 0)
    /// may be slack by τ(1 + |b| + ‖c‖(‖u_i‖ + ‖u_j‖)) (the magnitude of the terms its slack
    /// sums), and the stationarity residual ‖v − Σ μ_m g_m‖ may be τ(1 + ‖v‖ + Σ μ_m ‖g_m‖).
    const KKT_TOLERANCE: Self;
    /// A constraint enters when violated by more than this times its scale: far below the
    /// check's τ, so that the method, not round-off, decides.
    const VIOLATED: Self;
    /// The new normal counts as dependent on the active ones when its part outside their span
    /// is below this times its length.
    const DEPENDENT: Self;
    /// A warm start's constraint is kept when the square of its part outside the span of those
    /// kept before it exceeds this times ‖g‖²; the others the method adds if needed.
    const WARM_KEPT: Self;
    /// `x` rounded to this type.
    fn from_f64(x: f64) -> Self;
    /// This value in f64 (exact).
    fn to_f64(self) -> f64;
    /// The square root.
    fn sqrt(self) -> Self;
    /// The absolute value.
    fn abs(self) -> Self;
    /// Neither infinite nor NaN.
    fn is_finite(self) -> bool;
    /// The larger (the other where one is NaN).
    fn max(self, other: Self) -> Self;
    /// The total order of IEEE 754.
    fn total_cmp(&self, other: &Self) -> std::cmp::Ordering;
}

macro_rules! real {
    ($t:ty, $tau:expr, $violated:expr, $dependent:expr, $warm:expr) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const INFINITY: Self = <$t>::INFINITY;
            const KKT_TOLERANCE: Self = $tau;
            const VIOLATED: Self = $violated;
            const DEPENDENT: Self = $dependent;
            const WARM_KEPT: Self = $warm;
            #[inline]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                f64::from(self)
            }
            #[inline]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline]
            fn max(self, other: Self) -> Self {
                <$t>::max(self, other)
            }
            #[inline]
            fn total_cmp(&self, other: &Self) -> std::cmp::Ordering {
                <$t>::total_cmp(self, other)
            }
        }
    };
}

// f64: the cpu backend's exact method. f32: the gpu kernel's (f32 Gram–Schmidt holds ~1e-6 of a
// length, so dependence and the warm start's test sit at 1e-3, and τ at 1e-4 so that round-off
// alone fails no check: BENCHMARKS.md).
real!(f64, 1e-9, 1e-12, 1e-11, 1e-8);
real!(f32, 1e-4, 1e-6, 1e-3, 1e-6);

/// A vector of one agent in the solver's float type; components at or beyond `dim` are zero.
/// Its sums run in glam's order (x, then y, then z), so that the f64 instance rounds as the
/// `Vec3` the rest of the crate uses.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V3<F> {
    x: F,
    y: F,
    z: F,
}

impl<F: Real> V3<F> {
    const ZERO: Self = V3 { x: F::ZERO, y: F::ZERO, z: F::ZERO };

    #[inline]
    fn of(v: Vec3) -> Self {
        V3 { x: F::from_f64(v.x), y: F::from_f64(v.y), z: F::from_f64(v.z) }
    }

    #[inline]
    fn widen(self) -> Vec3 {
        Vec3::new(self.x.to_f64(), self.y.to_f64(), self.z.to_f64())
    }

    #[inline]
    fn dot(self, o: Self) -> F {
        (self.x * o.x) + (self.y * o.y) + (self.z * o.z)
    }

    #[inline]
    fn length_squared(self) -> F {
        self.dot(self)
    }

    #[inline]
    fn length(self) -> F {
        self.dot(self).sqrt()
    }

    #[inline]
    fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

impl<F: Real> Add for V3<F> {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        V3 { x: self.x + o.x, y: self.y + o.y, z: self.z + o.z }
    }
}

impl<F: Real> Sub for V3<F> {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        V3 { x: self.x - o.x, y: self.y - o.y, z: self.z - o.z }
    }
}

impl<F: Real> Neg for V3<F> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        V3 { x: -self.x, y: -self.y, z: -self.z }
    }
}

impl<F: Real> Mul<F> for V3<F> {
    type Output = Self;
    #[inline]
    fn mul(self, s: F) -> Self {
        V3 { x: self.x * s, y: self.y * s, z: self.z * s }
    }
}

impl<F: Real> AddAssign for V3<F> {
    #[inline]
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}

impl<F: Real> SubAssign for V3<F> {
    #[inline]
    fn sub_assign(&mut self, o: Self) {
        *self = *self - o;
    }
}

/// One constraint c·(u_i − s u_j) ≥ b in the solver's float type: s = 1 for a pair, s = 0 (and
/// j = i) for a one-agent constraint (an obstacle, a wall). Every term of j is multiplied by s,
/// so a pair's numbers are those of the two-agent formulas bit for bit (× 1 is exact).
#[derive(Clone, Copy, Debug, Default)]
struct Con<F> {
    i: usize,
    j: usize,
    c: V3<F>,
    b: F,
    s: F,
}

impl<F: Real> Con<F> {
    fn of(c: &crate::qp::PairConstraint) -> Self {
        let s = if c.j == c.i { F::ZERO } else { F::ONE };
        Con { i: c.i, j: c.j, c: V3::of(c.c), b: F::from_f64(c.b), s }
    }

    #[inline]
    fn slack(&self, u: &[V3<F>]) -> F {
        self.c.dot(u[self.i] - u[self.j] * self.s) - self.b
    }
}

/// The solver's scratch, reused between solves (one per worker thread), in float type `F`.
#[derive(Clone, Debug, Default)]
pub struct DualSolver<F> {
    /// n·N, the stacked dimension.
    nv: usize,
    /// The instance in `F`.
    cons: Vec<Con<F>>,
    u_nom: Vec<V3<F>>,
    /// v = u − u_nom, per agent (components at or beyond `dim` stay zero), and u.
    v: Vec<V3<F>>,
    u: Vec<V3<F>>,
    /// r_m and ‖g_m‖² = 2‖c_m‖².
    r: Vec<F>,
    g2: Vec<F>,
    /// The active constraints, their multipliers μ (λ = 2μ), and whether each constraint is one.
    active: Vec<usize>,
    mu_a: Vec<F>,
    is_active: Vec<bool>,
    /// R, upper triangular, column-major with stride nv (q ≤ nv: the active normals stay
    /// independent), and 1/R_kk.
    rr: Vec<F>,
    inv: Vec<F>,
    /// z, the new normal's part outside the active span (per agent), and its coefficients
    /// `step` = (N_AᵀN_A)⁻¹N_Aᵀg_p (the dual step); `y` = R·step, `w` scratch.
    z: Vec<V3<F>>,
    step: Vec<F>,
    y: Vec<F>,
    w: Vec<F>,
    /// The active set of the previous step of this rollout: the next solve starts from it.
    warm: Vec<usize>,
    /// The Gram matrix of a long warm start's set, and which of its constraints it keeps.
    gram: Vec<F>,
    rows: Vec<usize>,
    /// The multipliers of the last solve, per constraint, and the KKT check's Σ μ g.
    mu: Vec<F>,
    sum: Vec<V3<F>>,
    /// ‖u_a‖ per agent (u_nom in a solve, u in the check), for the scales.
    lens: Vec<F>,
    /// What the solver did, summed over its life.
    pub stats: DualStats,
}

/// The cpu backend's solver: the method in f64.
pub type DualQp = DualSolver<f64>;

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
fn givens<F: Real>(a: F, b: F) -> (F, F, F) {
    let rho = (a * a + b * b).sqrt();
    (a / rho, b / rho, rho)
}

/// g_aᵀg_b: ±c_aᵀc_b for each agent the two constraints share (a one-agent constraint has no
/// j side).
#[inline]
fn gram_entry<F: Real>(a: &Con<F>, b: &Con<F>) -> F {
    let s = |x: usize, y: usize, on: bool| i32::from(on && x == y);
    let (aj, bj) = (a.s == F::ONE, b.s == F::ONE);
    let k = s(a.i, b.i, true) - s(a.i, b.j, bj) - s(a.j, b.i, aj) + s(a.j, b.j, aj && bj);
    if k == 0 {
        F::ZERO
    } else {
        F::from_f64(f64::from(k)) * a.c.dot(b.c)
    }
}

/// Sums at least this long are split (`dot4`), and a back substitution longer than this goes by
/// columns (`gram_solve`). No active set of N ≤ 8 in dim 2 (nN = 16) reaches either, so their
/// numbers are those of the plain sums.
const LONG_SUM: usize = 16;
/// A warm start's set longer than this is factored row by row (`warm_factor_by_rows`, the same
/// rule in the order that keeps more of the work independent; BENCHMARKS.md).
pub(crate) const LONG_WARM: usize = 32;

/// Σ a_k b_k as four interleaved partial sums added pairwise at the end: the chain of dependent
/// additions a quarter as long, for the long sums over the active set.
#[inline]
fn dot4<F: Real>(a: &[F], b: &[F]) -> F {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    if n < LONG_SUM {
        return a.iter().zip(b).map(|(x, y)| *x * *y).sum();
    }
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    let mut s = [F::ZERO; 4];
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            s[l] += x[l] * y[l];
        }
    }
    let mut t = F::ZERO;
    for (x, y) in ra.iter().zip(rb) {
        t += *x * *y;
    }
    ((s[0] + s[1]) + (s[2] + s[3])) + t
}

/// Σ‖w_a‖², summed component by component in the order of the stacked vector.
#[inline]
fn norm2<F: Real>(w: &[V3<F>]) -> F {
    w.iter().fold(F::ZERO, |s, x| s + x.x * x.x + x.y * x.y + x.z * x.z)
}

impl<F: Real> DualSolver<F> {
    /// Constraint c's scale 1 + |b| + ‖c‖(‖u_nom,i‖ + ‖u_nom,j‖), from ‖g‖² = `g2`.
    #[inline]
    fn scale(&self, c: &Con<F>, g2: F) -> F {
        F::ONE + c.b.abs() + (g2 / (F::ONE + c.s)).sqrt() * (self.lens[c.i] + self.lens[c.j] * c.s)
    }

    /// g_mᵀw = c_mᵀ(w_i − w_j).
    #[inline]
    fn along(c: &Con<F>, w: &[V3<F>]) -> F {
        c.c.dot(w[c.i] - w[c.j] * c.s)
    }

    fn reset(&mut self, qp: &Qp) {
        let (agents, m) = (qp.u_nom.len(), qp.constraints.len());
        self.nv = agents * qp.dim;
        self.cons.clear();
        self.cons.extend(qp.constraints.iter().map(Con::of));
        self.u_nom.clear();
        self.u_nom.extend(qp.u_nom.iter().map(|&x| V3::of(x)));
        self.v.clear();
        self.v.resize(agents, V3::ZERO);
        self.r.clear();
        self.g2.clear();
        self.lens.clear();
        self.lens.extend(self.u_nom.iter().map(|x| x.length()));
        let (cons, u_nom) = (&self.cons, &self.u_nom);
        self.r.extend(cons.iter().map(|c| c.b - c.c.dot(u_nom[c.i] - u_nom[c.j] * c.s)));
        self.g2.extend(cons.iter().map(|c| (F::ONE + c.s) * c.c.length_squared()));
        self.active.clear();
        self.mu_a.clear();
        self.is_active.clear();
        self.is_active.resize(m, false);
        self.mu.clear();
        self.mu.resize(m, F::ZERO);
    }

    /// The factorisation of an empty active set. R's storage is not cleared: `add` writes a
    /// column's rows 0 … q and nothing reads below the diagonal.
    fn reset_factors(&mut self) {
        let nv = self.nv;
        self.rr.resize(self.rr.len().max(nv * nv), F::ZERO);
        self.inv.clear();
        self.z.resize(self.v.len(), V3::ZERO);
    }

    /// The most violated constraint (by distance to its half-space) not yet active.
    fn most_violated(&self) -> Option<(usize, F)> {
        let mut best: Option<(usize, F)> = None;
        for (m, c) in self.cons.iter().enumerate() {
            if self.is_active[m] || self.g2[m] == F::ZERO && self.r[m] <= F::ZERO {
                continue;
            }
            let s = Self::along(c, &self.v) - self.r[m];
            // The scale (a square root) only for the few constraints not met.
            if s < F::ZERO && s < -(F::VIOLATED * self.scale(c, self.g2[m])) {
                let dist = if self.g2[m] > F::ZERO { s / self.g2[m].sqrt() } else { -F::INFINITY };
                if best.is_none_or(|(_, b)| dist < b) {
                    best = Some((m, dist));
                }
            }
        }
        best
    }

    /// Solves RᵀR x = x in place (x of length q), with `inv` the reciprocals of R's diagonal
    /// (no division on the substitutions' critical path).
    fn gram_solve(rr: &[F], inv: &[F], nv: usize, x: &mut [F]) {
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
        // not a row's sum).
        for k in (0..q).rev() {
            let xk = x[k] * inv[k];
            x[k] = xk;
            for (e, &r) in x[..k].iter_mut().zip(&rr[k * nv..k * nv + k]) {
                *e -= r * xk;
            }
        }
    }

    /// z −= Σ_k x_k g_{a_k}.
    fn subtract_span(&mut self, x: &[F]) {
        for (&a, &xk) in self.active.iter().zip(x) {
            let c = &self.cons[a];
            self.z[c.i] -= c.c * xk;
            self.z[c.j] += c.c * (xk * c.s);
        }
    }

    /// z = g_p − N_A step with step = (N_AᵀN_A)⁻¹N_Aᵀg_p, by two passes of Gram–Schmidt;
    /// also y = R·step (the new column of R if p is added). Returns ‖z‖².
    fn directions(&mut self, p: usize) -> F {
        let (nv, q) = (self.nv, self.active.len());
        let c = self.cons[p];
        self.z.iter_mut().for_each(|x| *x = V3::ZERO);
        self.z[c.j] = -c.c * c.s;
        self.z[c.i] = c.c;
        self.step.clear();
        self.step.extend(self.active.iter().map(|&a| gram_entry(&self.cons[a], &c)));
        Self::gram_solve(&self.rr, &self.inv, nv, &mut self.step);
        let step = std::mem::take(&mut self.step);
        self.subtract_span(&step);
        self.step = step;
        // The second pass: what of z the first left inside the span.
        if q > 0 {
            self.w.clear();
            self.w.extend(self.active.iter().map(|&a| Self::along(&self.cons[a], &self.z)));
            Self::gram_solve(&self.rr, &self.inv, nv, &mut self.w);
            let w = std::mem::take(&mut self.w);
            self.subtract_span(&w);
            for (s, x) in self.step.iter_mut().zip(&w) {
                *s += *x;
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
    fn add(&mut self, p: usize, mu: F, znorm: F) {
        let (nv, q) = (self.nv, self.active.len());
        self.rr[q * nv..q * nv + q].copy_from_slice(&self.y);
        self.rr[q * nv + q] = znorm;
        self.inv.push(F::ONE / znorm);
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
            self.rr[(q - 1) * nv + x] = F::ZERO;
        }
        // Columns l … q−2 now have one entry below the diagonal: rotate rows x, x+1 of R away.
        for x in l..q - 1 {
            let (a, b) = (self.rr[x * nv + x], self.rr[x * nv + x + 1]);
            if b != F::ZERO {
                let (c, s, rho) = givens(a, b);
                self.rr[x * nv + x] = rho;
                self.rr[x * nv + x + 1] = F::ZERO;
                for col in x + 1..q - 1 {
                    let (ta, tb) = (self.rr[col * nv + x], self.rr[col * nv + x + 1]);
                    self.rr[col * nv + x] = c * ta + s * tb;
                    self.rr[col * nv + x + 1] = -s * ta + c * tb;
                }
            }
        }
        self.inv.truncate(l);
        self.inv.extend((l..q - 1).map(|x| F::ONE / self.rr[x * nv + x]));
        let m = self.active.remove(l);
        self.mu_a.remove(l);
        self.is_active[m] = false;
        self.stats.dropped += 1;
    }

    /// Adds a constraint the warm start keeps, `rkk` its part outside the span of those before it.
    fn add_warm(&mut self, m: usize, rkk: F) {
        self.add(m, F::ZERO, rkk);
        self.stats.added -= 1;
        self.stats.warm += 1;
    }

    /// The warm start's factor of W column by column: each constraint's column of R by forward
    /// substitution against the columns kept before it.
    fn warm_factor_by_columns(&mut self, warm: &[usize]) {
        let nv = self.nv;
        for &m in warm {
            let q = self.active.len();
            if m >= self.cons.len() || self.g2[m] == F::ZERO || q == nv {
                continue;
            }
            let (c, g2) = (&self.cons[m], self.g2[m]);
            self.y.clear();
            self.y.resize(q, F::ZERO);
            let (rr, inv, y) = (&self.rr, &self.inv, &mut self.y[..q]);
            for (k, &a) in self.active.iter().enumerate() {
                let col = &rr[k * nv..k * nv + k];
                let e = gram_entry(&self.cons[a], c) - dot4(col, &y[..k]);
                y[k] = e * inv[k];
            }
            let d = g2 - self.y.iter().map(|x| *x * *x).sum::<F>();
            if d > F::WARM_KEPT * g2 {
                self.add_warm(m, d.sqrt());
            }
        }
    }

    /// The warm start's factor of a long set W in the right-looking order: each kept row
    /// updates all the rows below it at once, updates that do not wait on one another, where the
    /// column-by-column substitutions are chains q long. The same rule keeps or leaves out each
    /// constraint.
    fn warm_factor_by_rows(&mut self, warm: &mut Vec<usize>) {
        let nv = self.nv;
        warm.retain(|&m| m < self.cons.len() && self.g2[m] != F::ZERO);
        let n = warm.len();
        // The Gram matrix of W, upper triangle, row-major with stride n.
        let mut g = std::mem::take(&mut self.gram);
        g.clear();
        g.resize(n * n, F::ZERO);
        for a in 0..n {
            let ca = &self.cons[warm[a]];
            g[a * n + a] = self.g2[warm[a]];
            for b in a + 1..n {
                g[a * n + b] = gram_entry(ca, &self.cons[warm[b]]);
            }
        }
        let mut rows = std::mem::take(&mut self.rows);
        rows.clear();
        for k in 0..n {
            let d = g[k * n + k];
            // (False for a NaN d, as the column-by-column rule's test.)
            let outside = d > F::WARM_KEPT * self.g2[warm[k]];
            if rows.len() == nv || !outside {
                continue;
            }
            let rkk = d.sqrt();
            let inv = F::ONE / rkk;
            g[k * n + k] = rkk;
            for x in &mut g[k * n + k + 1..k * n + n] {
                *x = *x * inv;
            }
            let (upper, lower) = g.split_at_mut((k + 1) * n);
            let rk = &upper[k * n..k * n + n];
            for i in k + 1..n {
                let f = rk[i];
                if f != F::ZERO {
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
    fn warm_start(&mut self) {
        let nv = self.nv;
        let mut warm = std::mem::take(&mut self.warm);
        if warm.len() > LONG_WARM {
            self.warm_factor_by_rows(&mut warm);
        } else {
            self.warm_factor_by_columns(&warm);
        }
        loop {
            self.w.clear();
            self.w.extend(self.active.iter().map(|&a| self.r[a]));
            Self::gram_solve(&self.rr, &self.inv, nv, &mut self.w);
            let worst =
                (0..self.w.len()).filter(|&k| self.w[k] < F::ZERO).min_by(|&a, &b| self.w[a].total_cmp(&self.w[b]));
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
            let c = &self.cons[a];
            self.v[c.i] += c.c * mu;
            self.v[c.j] -= c.c * (mu * c.s);
        }
        warm.clear();
        self.warm = warm;
    }

    /// Goldfarb–Idnani from the warm start; false when it stops without an answer (the cap, a
    /// constraint that no step can meet, or a normal that round-off finds outside the span of a
    /// full set).
    fn iterate(&mut self) -> bool {
        let cap = 4 * (self.cons.len() + self.nv) + 16;
        let mut iterations = 0;
        while let Some((p, _)) = self.most_violated() {
            let mut mu_p = F::ZERO;
            loop {
                iterations += 1;
                if iterations > cap {
                    return false;
                }
                let zg = self.directions(p);
                let dependent = zg <= F::DEPENDENT * F::DEPENDENT * self.g2[p];
                // The largest dual step keeping every active multiplier ≥ 0, and who limits it.
                let mut t1 = F::INFINITY;
                let mut limit = None;
                for (x, (&s, &mu)) in self.step.iter().zip(&self.mu_a).enumerate() {
                    if s > F::ZERO && mu / s < t1 {
                        t1 = mu / s;
                        limit = Some(x);
                    }
                }
                let slack = Self::along(&self.cons[p], &self.v) - self.r[p];
                let t2 = if dependent { F::INFINITY } else { (-slack / zg).max(F::ZERO) };
                let t = if t2 < t1 { t2 } else { t1 };
                if !t.is_finite() {
                    return false;
                }
                if !dependent {
                    for (vk, zk) in self.v.iter_mut().zip(&self.z) {
                        *vk += *zk * t;
                    }
                }
                for (mu, s) in self.mu_a.iter_mut().zip(&self.step) {
                    *mu = (*mu - t * *s).max(F::ZERO);
                }
                mu_p += t;
                if t2 <= t1 {
                    // nN independent normals span everything: round-off found a part outside.
                    if self.active.len() == self.nv {
                        return false;
                    }
                    self.add(p, mu_p, zg.sqrt());
                    break;
                }
                let l = limit.expect("t1 is finite only with a limiting constraint");
                self.drop_at(l);
            }
        }
        true
    }

    /// The KKT conditions of docs/design.md §2.1 at `self.u` with the multipliers of the last
    /// solve, τ = `Real::KKT_TOLERANCE`.
    fn kkt(&mut self) -> bool {
        let tau = F::KKT_TOLERANCE;
        let mut sum = std::mem::take(&mut self.sum);
        sum.clear();
        sum.resize(self.u.len(), V3::ZERO);
        self.lens.clear();
        self.lens.extend(self.u.iter().map(|x| x.length()));
        let mut size = F::ZERO;
        let sqrt2 = F::from_f64(std::f64::consts::SQRT_2);
        for (m, c) in self.cons.iter().enumerate() {
            let slack = c.slack(&self.u);
            let mu = self.mu.get(m).copied().unwrap_or(F::ZERO);
            if !slack.is_finite() || mu < F::ZERO {
                self.sum = sum;
                return false;
            }
            // A constraint met with μ = 0 passes whatever its scale (no square root for it).
            if slack < F::ZERO || mu > F::ZERO {
                let cn = c.c.length();
                let terms = F::ONE + c.b.abs() + cn * (self.lens[c.i] + self.lens[c.j] * c.s);
                if slack < -(tau * (F::ONE + c.b.abs())) || (mu > F::ZERO && slack > tau * terms) {
                    self.sum = sum;
                    return false;
                }
                sum[c.i] += c.c * mu;
                sum[c.j] -= c.c * (mu * c.s);
                size += mu * if c.s == F::ONE { sqrt2 * cn } else { cn };
            }
        }
        let (mut residual, mut v2) = (F::ZERO, F::ZERO);
        for ((ui, un), s) in self.u.iter().zip(&self.u_nom).zip(&sum) {
            let v = *ui - *un;
            residual += (v - *s).length_squared();
            v2 += v.length_squared();
        }
        self.sum = sum;
        residual.sqrt() <= tau * (F::ONE + v2.sqrt() + size)
    }
}

/// What the tests read of a solve.
#[cfg(test)]
impl<F: Real> DualSolver<F> {
    /// The KKT conditions at `u` for `qp` with the multipliers of the last solve.
    pub fn kkt_holds(&mut self, qp: &Qp, u: &[Vec3]) -> bool {
        self.cons.clear();
        self.cons.extend(qp.constraints.iter().map(Con::of));
        self.u_nom.clear();
        self.u_nom.extend(qp.u_nom.iter().map(|&x| V3::of(x)));
        self.u.clear();
        self.u.extend(u.iter().map(|&x| V3::of(x)));
        self.kkt()
    }

    /// The multipliers λ_m of the last solve, for the objective Σ‖u_i − u_nom,i‖² (0 for
    /// constraints not active).
    pub fn multipliers(&self) -> impl Iterator<Item = f64> + '_ {
        self.mu.iter().map(|&m| 2.0 * m.to_f64())
    }

    /// The constraints active in the last solve.
    pub fn active(&self) -> &[usize] {
        &self.active
    }

    /// The warm start the next solve takes (the active set of the last solved step).
    pub fn warm(&self) -> &[usize] {
        &self.warm
    }

    /// Takes `warm` as the previous step's active set (a twin test gives both solvers one).
    pub fn set_warm(&mut self, warm: &[usize]) {
        self.warm.clear();
        self.warm.extend_from_slice(warm);
    }

    /// min |R_kk| / max |R_kk| of the last active set: near 0 when its normals are nearly
    /// dependent (and the multipliers of the optimum nearly arbitrary); 1 when empty.
    pub fn active_independence(&self) -> f64 {
        let nv = self.nv;
        let diag = (0..self.active.len()).map(|k| self.rr[k * nv + k].abs().to_f64());
        let (lo, hi) = diag.fold((f64::INFINITY, 0.0f64), |(lo, hi), x| (lo.min(x), hi.max(x)));
        if hi == 0.0 {
            1.0
        } else {
            lo / hi
        }
    }
}

impl<F: Real> QpSolver for DualSolver<F> {
    fn new_rollout(&mut self) {
        self.warm.clear();
    }

    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        self.reset(qp);
        // The fast path: u_nom meets every constraint, and is the optimum.
        if self.r.iter().all(|&r| r <= F::ZERO) {
            self.warm.clear();
            u.copy_from_slice(qp.u_nom);
            return true;
        }
        self.stats.active_solves += 1;
        self.reset_factors();
        self.warm_start();
        let finished = self.iterate();
        for (&m, &mu) in self.active.iter().zip(&self.mu_a) {
            self.mu[m] = mu;
        }
        self.u.clear();
        self.u.extend(self.u_nom.iter().zip(&self.v).map(|(un, v)| *un + *v));
        let solved = finished && self.kkt();
        self.warm.clear();
        if solved {
            self.warm.extend_from_slice(&self.active);
        } else {
            self.stats.failures += 1;
        }
        if solved || self.u.iter().all(|x| x.is_finite()) {
            for (ua, x) in u.iter_mut().zip(&self.u) {
                *ua = x.widen();
            }
        } else {
            u.copy_from_slice(qp.u_nom);
        }
        solved
    }
}

//! The ψ-weighted CBF quadratic program of docs/design.md §2, one per step:
//!
//! ```text
//! minimise   Σ_i ‖u_i − u_nom,i‖²
//! subject to c_pᵀ (u_i − u_j) ≥ b_p      for every pair p = (i, j), i < j
//! ```
//!
//! `closed` solves it exactly for N ≤ 3 by active-set enumeration (the hot path of the cpu
//! backend and the twin of `shaders/qp_closed.wgsl`); `dual` for any N (a dual method finished by the
//! exact KKT solve of its active set, checked; generic over its float type, its f32 instance the
//! twin of `shaders/qp_general.wgsl`); `reference` hands it to Clarabel for any N.

pub mod closed;
pub mod dual;
pub(crate) mod reference;

pub use closed::ClosedForm;
pub use dual::DualQp;
pub use reference::ClarabelQp;

/// A vector of one agent; components at or beyond `dim` are zero. glam's `dot` sums from the
/// first coordinate, the order the lane loop's `simd::dot` uses, so both round alike.
pub type Vec3 = glam::DVec3;

/// One constraint c_pᵀ(u_i − u_j) ≥ b_p of a pair (j > i), or c_pᵀu_i ≥ b_p of one agent
/// (j = i: an obstacle or a wall, whose partner does not move).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairConstraint {
    /// Agent i.
    pub i: usize,
    /// Agent j (> i), or i for a one-agent constraint.
    pub j: usize,
    /// c_ij = 2d + aψA_ij.
    pub c: Vec3,
    /// b_ij = −a h_ij + γ_ij.
    pub b: f64,
}

#[cfg(test)]
impl PairConstraint {
    /// c_pᵀ(u_i − u_j) − b_p: non-negative when the constraint holds.
    #[inline]
    pub fn slack(&self, u: &[Vec3]) -> f64 {
        let partner = if self.j == self.i { Vec3::ZERO } else { u[self.j] };
        self.c.dot(u[self.i] - partner) - self.b
    }
}

/// One instance of the QP.
#[derive(Clone, Copy, Debug)]
pub struct Qp<'a> {
    /// n, the dimension of each agent.
    pub dim: usize,
    /// u_nom per agent.
    pub u_nom: &'a [Vec3],
    /// One constraint per pair.
    pub constraints: &'a [PairConstraint],
}

#[cfg(test)]
impl Qp<'_> {
    /// Σ_i ‖u_i − u_nom,i‖².
    pub fn objective(&self, u: &[Vec3]) -> f64 {
        self.u_nom.iter().zip(u).map(|(a, b)| (*a - *b).length_squared()).sum()
    }

    /// The smallest slack over all constraints (negative when one is violated).
    pub fn min_slack(&self, u: &[Vec3]) -> f64 {
        self.constraints.iter().map(|c| c.slack(u)).fold(f64::INFINITY, f64::min)
    }
}

/// A QP solver. `solve` writes the solution into `u` (one entry per agent) and returns whether it
/// solved the problem; on failure `u` still holds its best finite attempt, or `u_nom`.
pub trait QpSolver {
    /// Writes the solution into `u`; false when the QP was not solved (a counted solver failure).
    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool;
    /// Forgets what the last rollout left (a warm start): a rollout's numbers must not depend on
    /// which rollouts the same solver ran before it.
    fn new_rollout(&mut self) {}
}

#[cfg(test)]
mod tests;

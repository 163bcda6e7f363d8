//! The reference QP solver: Clarabel (interior point, f64) on the same problem, for any N.
//!
//! Clarabel's form is min ½xᵀPx + qᵀx s.t. Ax + s = b, s ∈ K. With x the stacked controls,
//! ‖x − u_nom‖² gives P = 2I, q = −2 u_nom; each constraint c_pᵀ(u_i − u_j) ≥ b_p becomes the row
//! −C_p x ≤ −b_p of a non-negative cone, scaled by 1/‖c_p‖.

#![allow(non_snake_case)] // P, q, A, b: the solver's own names

use super::{Qp, QpSolver, Vec3};
use clarabel::algebra::CscMatrix;
pub use clarabel::solver::SolverStatus;
use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};

/// Clarabel with tolerances tightened from its 1e-8 defaults, so that it can referee the closed
/// form at the 1e-6 level the tests demand.
#[derive(Clone, Debug)]
pub struct ClarabelQp {
    settings: DefaultSettings<f64>,
}

impl Default for ClarabelQp {
    fn default() -> Self {
        Self::with_tolerance(1e-10)
    }
}

impl ClarabelQp {
    /// Clarabel with its gap and feasibility tolerances set to `tol`. The distance of its u to
    /// the optimum is about √(gap): 1e-10 gives ~1e-5, so refereeing a solver at 1e-6 over
    /// hundreds of constraints takes ~1e-14.
    pub fn with_tolerance(tol: f64) -> Self {
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_threads(1)
            .tol_gap_abs(tol)
            .tol_gap_rel(tol)
            .tol_feas(tol)
            .max_iter(400)
            .build()
            .expect("valid Clarabel settings");
        Self { settings }
    }

    /// Solves `qp` and returns Clarabel's status with the solution written into `u`.
    pub fn solve_status(&self, qp: &Qp, u: &mut [Vec3]) -> SolverStatus {
        self.solve_with_duals(qp, u, &mut Vec::new())
    }

    /// `solve_status`, also writing the multiplier λ_p of every constraint into `duals` (the
    /// Lagrangian of Σ‖u_i − u_nom,i‖², the one `DualQp::multipliers` reports).
    pub fn solve_with_duals(&self, qp: &Qp, u: &mut [Vec3], duals: &mut Vec<f64>) -> SolverStatus {
        let (n_agents, dim, m) = (qp.u_nom.len(), qp.dim, qp.constraints.len());
        let nv = n_agents * dim;
        let P = CscMatrix::new(nv, nv, (0..=nv).collect(), (0..nv).collect(), vec![2.0; nv]);
        let q: Vec<f64> =
            qp.u_nom.iter().flat_map(|v| v.to_array()[..dim].iter().map(|x| -2.0 * x).collect::<Vec<_>>()).collect();

        // Each row scaled to a unit normal (the same half-space): a near-coincident pair's tiny
        // c_p would otherwise leave Clarabel's equilibration a badly scaled row.
        let row_norm: Vec<f64> =
            qp.constraints.iter().map(|c| if c.c.length() > 0.0 { c.c.length() } else { 1.0 }).collect();
        // A column by column: variable (agent a, component d) appears in every pair touching a.
        let mut colptr = Vec::with_capacity(nv + 1);
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        colptr.push(0);
        for a in 0..n_agents {
            for d in 0..dim {
                for (p, c) in qp.constraints.iter().enumerate() {
                    let sign = if c.i == a {
                        -1.0
                    } else if c.j == a {
                        1.0
                    } else {
                        continue;
                    };
                    if c.c[d] != 0.0 {
                        rowval.push(p);
                        nzval.push(sign * c.c[d] / row_norm[p]);
                    }
                }
                colptr.push(rowval.len());
            }
        }
        let A = CscMatrix::new(m, nv, colptr, rowval, nzval);
        let b: Vec<f64> = qp.constraints.iter().zip(&row_norm).map(|(c, n)| -c.b / n).collect();
        let cones = [SupportedConeT::NonnegativeConeT(m)];

        let Ok(mut solver) = DefaultSolver::new(&P, &q, &A, &b, &cones, self.settings.clone()) else {
            u.copy_from_slice(qp.u_nom);
            return SolverStatus::NumericalError;
        };
        solver.solve();
        duals.clear();
        duals.extend(solver.solution.z.iter().zip(&row_norm).map(|(z, n)| z / n));
        let x = &solver.solution.x;
        if x.iter().all(|v| v.is_finite()) {
            for a in 0..n_agents {
                let mut v = [0.0; 3];
                v[..dim].copy_from_slice(&x[a * dim..(a + 1) * dim]);
                u[a] = Vec3::from_array(v);
            }
        } else {
            u.copy_from_slice(qp.u_nom);
        }
        solver.solution.status
    }
}

impl QpSolver for ClarabelQp {
    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        self.solve_status(qp, u) == SolverStatus::Solved
    }
}

//! The cpu backend's swarm step and its QP alone (`qp::dual`), per step, at N ∈ {4, 8, 16}: the
//! QPs of whole swarm-preset rollouts are recorded once, then solved again in order (warm starts
//! and all) without the rest of the step, so the QP's share of a step is the ratio of the two
//! figures. Run: `cargo bench --bench swarm_qp --features internals`.

#[path = "harness.rs"]
mod harness;

use psicert::internals::{simulate, DualQp, PairConstraint, Qp, QpSolver, Vec3};
use psicert::Scenario;

/// One recorded solve: whether it opens a rollout, u_nom and the constraints.
type Solve = (bool, Vec<Vec3>, Vec<PairConstraint>);

/// The cpu backend's solver, recording every QP it is given.
struct Recorder {
    solver: DualQp,
    log: Vec<Solve>,
    opens: bool,
}

impl QpSolver for Recorder {
    fn new_rollout(&mut self) {
        self.solver.new_rollout();
        self.opens = true;
    }

    fn solve(&mut self, qp: &Qp, u: &mut [Vec3]) -> bool {
        self.log.push((std::mem::take(&mut self.opens), qp.u_nom.to_vec(), qp.constraints.to_vec()));
        self.solver.solve(qp, u)
    }
}

fn main() {
    for (agents, rollouts) in [(4, 200u64), (8, 100), (16, 25)] {
        let sc = Scenario { agents, ..Scenario::preset("swarm").unwrap() }.swarm();
        let mut rec = Recorder { solver: DualQp::default(), log: Vec::new(), opens: false };
        for r in 0..rollouts {
            simulate(&sc, r, &mut rec, None);
        }
        let steps = rec.log.len() as u64;
        let mut solver = DualQp::default();
        harness::bench(&format!("swarm_qp/N{agents}/step ({steps} steps)"), steps, || {
            (0..rollouts).map(|r| simulate(&sc, r, &mut solver, None).hmin()).sum::<f64>()
        });
        let (mut solver, mut u) = (DualQp::default(), vec![Vec3::ZERO; agents]);
        harness::bench(&format!("swarm_qp/N{agents}/qp ({steps} steps)"), steps, || {
            let mut solved = 0;
            for (opens, u_nom, constraints) in &rec.log {
                if *opens {
                    solver.new_rollout();
                }
                solved += usize::from(solver.solve(&Qp { dim: sc.dim, u_nom, constraints }, &mut u));
            }
            solved
        });
    }
}

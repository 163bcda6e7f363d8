//! The `reference` backend: the same loop as `cpu` with Clarabel solving every step's QP; slow
//! (tens of µs a step) but any N of a scenario (2..=32), and the referee the closed form is
//! checked against.

use super::{rayon_adapter, Backend, BackendError};
use crate::dynamics::{simulate, RolloutSummary, StepView};
use crate::qp::ClarabelQp;
use crate::scenario::ValidScenario;
use rayon::prelude::*;
use std::ops::Range;

/// The same f64 loop with Clarabel solving every step's QP: any N ≤ 32, slow; the referee.
#[derive(Clone, Debug, Default)]
pub struct ReferenceBackend {
    solver: ClarabelQp,
}

impl Backend for ReferenceBackend {
    fn name(&self) -> &'static str {
        "reference"
    }

    fn adapter(&self) -> String {
        rayon_adapter()
    }

    /// Every valid scenario.
    fn check(&self, _: &ValidScenario) -> Result<(), BackendError> {
        Ok(())
    }

    fn run(&self, sc: &ValidScenario, range: Range<u64>) -> Result<Vec<RolloutSummary>, BackendError> {
        Ok(range.into_par_iter().map_with(self.solver.clone(), |s, p| simulate(sc, p, s, None)).collect())
    }

    fn trace(&self, sc: &ValidScenario, index: u64, observer: &mut dyn FnMut(StepView)) -> RolloutSummary {
        simulate(sc, index, &mut self.solver.clone(), Some(observer))
    }
}

//! The `cpu` backend: rayon over rollouts, f64 dynamics, the closed-form QP (N ≤ 3).

use super::{rayon_adapter, Backend, BackendError};
use crate::dynamics::{simulate, RolloutSummary};
use crate::qp::closed::ClosedForm;
use crate::scenario::Scenario;
use rayon::prelude::*;
use std::ops::Range;

#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        rayon_adapter()
    }

    fn check(&self, sc: &Scenario) -> Result<(), BackendError> {
        super::check_closed_form("cpu", sc, " (closed-form QP); use --backend reference for more")
    }

    fn run(&self, sc: &Scenario, range: Range<u64>) -> Result<Vec<RolloutSummary>, BackendError> {
        self.check(sc)?;
        Ok(range.into_par_iter().map(|p| simulate(sc, p, &mut ClosedForm, None)).collect())
    }
}

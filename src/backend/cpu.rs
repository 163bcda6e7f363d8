//! The `cpu` backend: rayon over blocks of rollouts. For N ≤ 3 each block runs in the
//! lane-batched f64 loop (`dynamics::lanes`) with the closed-form QP; beyond, rollout by rollout
//! in the scalar f64 loop with the dual active-set QP (`qp::dual`), one solver per worker.

use super::{rayon_adapter, Backend, BackendError};
use crate::dynamics::{lanes, simulate, RolloutSummary, StepView};
use crate::qp::{ClosedForm, DualQp};
use crate::scenario::{Scenario, ValidScenario};
use rayon::prelude::*;
use std::ops::Range;

/// Rollouts per rayon task (N ≤ 3).
const BLOCK: u64 = 512;
/// The least rollouts per rayon task for N > 3, each tens of µs or more.
const SWARM_BLOCK: usize = 8;

/// rayon over blocks of rollouts: the lane-batched closed form for N ≤ 3, the dual active-set
/// QP beyond.
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

impl CpuBackend {
    /// `PSICERT_SIMD` (avx512, avx2 or portable) read once: a value not understood is an error;
    /// a level this CPU lacks is a note (the best it has is used), else none.
    pub fn simd_note() -> Result<Option<String>, crate::scenario::ParseError> {
        let Some(wanted) = lanes::Simd::from_env()? else { return Ok(None) };
        Ok((!lanes::Simd::available().contains(&wanted))
            .then(|| format!("PSICERT_SIMD: this CPU lacks {}; using {}", wanted.name(), lanes::Simd::chosen().name())))
    }
}

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        rayon_adapter()
    }

    /// The instruction set changes no result (every level gives the same bits, which the tests
    /// check) but is what the speed depends on.
    fn speed_detail(&self) -> Option<String> {
        Some(format!("{} lanes", lanes::Simd::chosen().name()))
    }

    /// Every valid scenario.
    fn check(&self, _: &ValidScenario) -> Result<(), BackendError> {
        Ok(())
    }

    fn run(&self, sc: &ValidScenario, range: Range<u64>) -> Result<Vec<RolloutSummary>, BackendError> {
        if !sc.closed_form() {
            let n = (range.end - range.start) as usize;
            return Ok((0..n)
                .into_par_iter()
                .with_min_len(SWARM_BLOCK)
                .map_init(DualQp::default, |qp, k| simulate(sc, range.start + k as u64, qp, None))
                .collect());
        }
        // Blocks of lane batches: enough work per rayon task to hide its overhead.
        // (rayon's collect keeps the blocks in order.)
        let blocks = (range.end - range.start).div_ceil(BLOCK);
        Ok((0..blocks)
            .into_par_iter()
            .flat_map_iter(|b| {
                let lo = range.start + b * BLOCK;
                let hi = range.end.min(lo + BLOCK);
                let mut out = Vec::with_capacity((hi - lo) as usize);
                lanes::simulate_range(sc, lo..hi, &mut out);
                out
            })
            .collect())
    }

    fn trace(&self, sc: &ValidScenario, index: u64, observer: &mut dyn FnMut(StepView)) -> RolloutSummary {
        rollout_f64(sc, index, Some(observer))
    }
}

/// Rollout `index` in the f64 scalar loop with the QP solver the scenario calls for, step by
/// step into `observer` where given: bit for bit the cpu backend's summary of it (the lane loop
/// is held to the scalar one), and the one f64 engine of every re-run of an f32 rollout (the
/// gpu backend's, the band's refinement) and of every trace.
pub(crate) fn rollout_f64(sc: &Scenario, index: u64, observer: Option<&mut dyn FnMut(StepView)>) -> RolloutSummary {
    if sc.closed_form() {
        simulate(sc, index, &mut ClosedForm, observer)
    } else {
        simulate(sc, index, &mut DualQp::default(), observer)
    }
}

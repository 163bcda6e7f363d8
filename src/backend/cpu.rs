//! The `cpu` backend: rayon over blocks of rollouts, each run by the lane-batched f64 loop
//! (`dynamics::lanes`) with the closed-form QP (N ≤ 3).

use super::{rayon_adapter, Backend, BackendError};
use crate::dynamics::{lanes, RolloutSummary};
use crate::scenario::Scenario;
use rayon::prelude::*;
use std::ops::Range;

/// Rollouts per rayon task.
const BLOCK: u64 = 512;

/// rayon over blocks of rollouts, each run by the lane-batched f64 loop (N ≤ 3).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        // The instruction set changes no result (every level gives the same bits) but is what
        // the speed depends on.
        format!("{} {} lanes", rayon_adapter(), lanes::Simd::chosen().name())
    }

    fn check(&self, sc: &Scenario) -> Result<(), BackendError> {
        super::check_closed_form("cpu", sc, " (closed-form QP); use --backend reference for more")
    }

    fn run(&self, sc: &Scenario, range: Range<u64>) -> Result<Vec<RolloutSummary>, BackendError> {
        self.check(sc)?;
        // Blocks of lane batches: enough work per rayon task to hide its overhead.
        // (rayon's collect keeps the blocks in order.)
        let blocks = (range.end - range.start).div_ceil(BLOCK);
        Ok((0..blocks)
            .into_par_iter()
            .flat_map_iter(|b| {
                let lo = range.start + b * BLOCK;
                let hi = range.end.min(lo + BLOCK);
                let mut out = Vec::with_capacity((hi - lo) as usize);
                lanes::run(sc, lo..hi, &mut out);
                out
            })
            .collect())
    }
}

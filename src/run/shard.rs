//! Which part of a run a process computes.

use crate::error::ParseError;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::str::FromStr;

/// Which part of a run: shard `index` of `count` (0-based), as `--shard I/N` (1-based) says.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based index of this shard.
    pub index: u64,
    /// Number of shards of the run.
    pub count: u64,
}

impl Shard {
    /// The whole run: shard 1 of 1.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// This shard's part of `0 .. total`: [⌊I·T/N⌋, ⌊(I+1)·T/N⌋), so the parts tile it exactly
    /// whether or not N divides T.
    pub fn part(&self, total: u64) -> Range<u64> {
        let at = |i: u64| (u128::from(total) * u128::from(i) / u128::from(self.count)) as u64;
        at(self.index)..at(self.index + 1)
    }
}

impl FromStr for Shard {
    type Err = ParseError;

    /// `I/N` with 1 ≤ I ≤ N (the form job arrays count in).
    fn from_str(text: &str) -> Result<Self, ParseError> {
        let bad = || ParseError(format!("{text}: expected I/N with 1 ≤ I ≤ N, e.g. 3/8"));
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (i, n): (u64, u64) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if n == 0 || i == 0 || i > n {
            return Err(bad());
        }
        Ok(Shard { index: i - 1, count: n })
    }
}

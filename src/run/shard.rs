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

    /// The most shards a run of `groups` groups and `reference` reference rollouts splits into:
    /// every shard then holds work (at least one group or one reference rollout).
    pub(crate) fn max_count(groups: u64, reference: u64) -> u64 {
        groups.max(reference)
    }

    /// Refuses a shard count beyond [`Shard::max_count`] (an empty shard, or a merge that would
    /// wait on billions of them), naming the limit.
    pub(crate) fn check_count(&self, groups: u64, reference: u64) -> Result<(), String> {
        let most = Self::max_count(groups, reference);
        if self.count > most {
            return Err(format!(
                "{}/{}: at most {most} shards (the run's {groups} groups or {reference} reference rollouts, whichever \
                 is more), so that every shard holds work",
                self.index + 1,
                self.count
            ));
        }
        Ok(())
    }

    /// The shards of `count` that `present` (0-based indices, any order) lacks, in words
    /// (`shard 3/8`, `shards 2/8, 5/8 … 7/8`: ranges joined, at most ten of them listed), and
    /// how many; None when none is missing. Costs O(present), whatever `count` is.
    pub fn missing(present: &[u64], count: u64) -> Option<(String, u64)> {
        let mut have: Vec<u64> = present.iter().copied().filter(|&i| i < count).collect();
        have.sort_unstable();
        have.dedup();
        let mut gaps = Vec::new();
        let mut next = 0u64;
        for &i in have.iter().chain(std::iter::once(&count)) {
            if i > next {
                gaps.push((next, i - 1));
            }
            next = i + 1;
        }
        let total: u64 = gaps.iter().map(|(a, b)| b - a + 1).sum();
        if total == 0 {
            return None;
        }
        let show = |(a, b): (u64, u64)| {
            if a == b {
                format!("{}/{count}", a + 1)
            } else {
                format!("{}/{count} … {}/{count}", a + 1, b + 1)
            }
        };
        let mut text: Vec<String> = gaps.iter().take(10).map(|&g| show(g)).collect();
        if gaps.len() > 10 {
            text.push(format!("and {} more ranges", gaps.len() - 10));
        }
        let noun = if total == 1 { "shard" } else { "shards" };
        Some((format!("{noun} {}", text.join(", ")), total))
    }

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

//! How a long job is split: shards of a job array, checkpoints and a resume (`run`, `sweep`).

use crate::files::OutputSet;
use anyhow::{bail, Result};
use clap::Args;
use psicert::run::{self, Shard};
use std::path::PathBuf;

/// How a long job is split: shards of a job array, checkpoints, a resume (`run` and `sweep`).
#[derive(Args, Debug, Clone)]
pub(crate) struct SplitArgs {
    /// Run only shard I of N (1-based: groups and reference rollouts split into N disjoint
    /// ranges); --out then gets the shard's state, for `psicert merge`.
    #[arg(long, value_name = "I/N")]
    pub(crate) shard: Option<Shard>,
    /// Write the state to FILE atomically every --checkpoint-every rollouts.
    #[arg(long, value_name = "FILE")]
    pub(crate) checkpoint: Option<PathBuf>,
    /// Continue from the checkpoint FILE (and keep checkpointing to it, or to --checkpoint,
    /// which may be the same file).
    #[arg(long, value_name = "FILE")]
    pub(crate) resume: Option<PathBuf>,
    /// Rollouts between checkpoints.
    #[arg(long, value_name = "N", default_value_t = run::DEFAULT_STEP)]
    pub(crate) checkpoint_every: u64,
}

impl SplitArgs {
    /// The shard (the whole job without --shard).
    pub fn shard(&self) -> Shard {
        self.shard.unwrap_or(Shard::WHOLE)
    }

    /// Whether `--shard` was given (even 1/1): the output is then a state for `psicert merge`,
    /// so that a one-task job array merges like any other.
    pub fn sharded(&self) -> bool {
        self.shard.is_some()
    }

    /// Whether the job is split or checkpointed at all.
    pub fn split(&self) -> bool {
        self.shard.is_some() || self.checkpoint.is_some() || self.resume.is_some()
    }

    /// Registers the checkpoint and resume files (checked against every other file) and returns
    /// the writer of the checkpoints: `--checkpoint`, else the `--resume` file itself.
    pub fn register(&self, set: &mut OutputSet) -> Result<Checkpoints> {
        if self.checkpoint_every == 0 {
            bail!("--checkpoint-every 0: must be ≥ 1");
        }
        match (&self.checkpoint, &self.resume) {
            // One file: resumed from, then rewritten (a requeued task of a job array).
            (Some(c), Some(r)) if same_file(c, r) => set.add_live("--checkpoint", c)?,
            (Some(c), Some(r)) => {
                set.input("--resume", r)?;
                set.add_live("--checkpoint", c)?;
            }
            (None, Some(r)) => set.add_live("--resume", r)?,
            (Some(c), None) => {
                refuse_unfinished(c)?;
                set.add_live("--checkpoint", c)?
            }
            (None, None) => {}
        }
        let path = self.checkpoint.clone().or_else(|| self.resume.clone());
        Ok(Checkpoints { path, fault: fault_point(), written: 0 })
    }
}

/// Whether two paths name one existing file (resolved, by device and inode).
fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => (x.dev(), x.ino()) == (y.dev(), y.ino()),
        _ => a == b,
    }
}

/// A fresh `--checkpoint FILE` would overwrite FILE's progress: refused while FILE holds an
/// unfinished run's or sweep's checkpoint (a finished one, or any other file, is overwritten).
fn refuse_unfinished(path: &std::path::Path) -> Result<()> {
    let unfinished = match psicert::run::state::format_of(path).as_deref() {
        Some(psicert::sweep::FORMAT) => psicert::sweep::SweepState::read(path).is_ok_and(|st| !st.complete()),
        Some(_) => run::read(path).is_ok_and(|st| !st.complete()),
        None => false,
    };
    if unfinished {
        bail!(
            "--checkpoint {0}: holds the checkpoint of an unfinished run; continue it with --resume {0}, or remove it to start \
             again",
            path.display()
        );
    }
    Ok(())
}

/// Writes each checkpoint atomically to its file (none without one).
pub(crate) struct Checkpoints {
    path: Option<PathBuf>,
    fault: Option<u64>,
    written: u64,
}

impl Checkpoints {
    /// Whether checkpoints are written at all (a hook that builds one is wasted otherwise).
    pub fn active(&self) -> bool {
        self.path.is_some()
    }

    /// Writes one checkpoint.
    pub fn write(&mut self, text: &str) -> std::io::Result<()> {
        let Some(p) = &self.path else { return Ok(()) };
        crate::files::write_atomic(p, text.as_bytes())
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", p.display())))?;
        self.written += 1;
        if self.fault == Some(self.written) {
            // The deterministic stand-in for a crash (tests): right after the k-th checkpoint.
            std::process::abort();
        }
        Ok(())
    }
}

/// `PSICERT_ABORT_AFTER_CHECKPOINT=k`: abort the process right after its k-th checkpoint, the
/// deterministic crash the resume tests use beside a real SIGKILL.
fn fault_point() -> Option<u64> {
    std::env::var("PSICERT_ABORT_AFTER_CHECKPOINT").ok().and_then(|v| v.parse().ok())
}

//! `psicert merge`: the shard states of one run into its certificate, or of one sweep into its
//! files.

use crate::files::OutputSet;
use anyhow::{bail, Context, Result};
use clap::Args;
use psicert::{report, run};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args, Debug)]
pub(crate) struct MergeArgs {
    /// Shard states written by `psicert run --shard I/N --out PART` (or by `psicert sweep
    /// --shard I/N --out PART`), in any order.
    #[arg(required = true, value_name = "PARTS")]
    pub(crate) parts: Vec<PathBuf>,
    /// Write the merged certificate as JSON (shards of a run).
    #[arg(long, value_name = "FILE.json")]
    pub(crate) out: Option<PathBuf>,
    /// Folder for the sweep's files (shards of a sweep).
    #[arg(long, value_name = "DIR")]
    pub(crate) out_dir: Option<PathBuf>,
    /// Mark the points certified below EPS (shards of a sweep; as `psicert sweep --target`).
    #[arg(long, value_name = "EPS")]
    pub(crate) target: Option<f64>,
}

pub(crate) fn merge(args: &MergeArgs) -> Result<ExitCode> {
    // A part that cannot be read is named as such, before its kind (run or sweep) is guessed.
    for p in &args.parts {
        std::fs::File::open(p).with_context(|| format!("merge {}", p.display()))?;
    }
    if psicert::run::state::format_of(&args.parts[0]).as_deref() == Some(psicert::sweep::FORMAT) {
        if args.out.is_some() {
            bail!("these are shards of a sweep: its files go into --out-dir DIR, not --out");
        }
        return super::sweep::merge(&args.parts, args.out_dir.as_deref(), args.target);
    }
    if args.out_dir.is_some() || args.target.is_some() {
        bail!("--out-dir and --target go with shards of a sweep; these are shards of a run (--out FILE.json)");
    }
    let mut files = OutputSet::new();
    for p in &args.parts {
        files.input("merge", p)?;
    }
    let out = args.out.as_deref().map(|p| files.add("--out", p)).transpose()?;
    let mut parts = Vec::new();
    for p in &args.parts {
        parts.push((p.display().to_string(), run::read(p)?));
    }
    let cert = run::merge(&parts)?.certificate();
    if let Some(id) = out {
        files.write(id, report::certificate_json(&cert).as_bytes())?;
    }
    files.commit(report::table(&cert).as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

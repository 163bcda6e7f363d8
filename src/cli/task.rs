//! `psicert task`: one task of a job array — the logic every deploy file calls (the Slurm
//! script, the Kubernetes manifest), so that the tested path is the deployed path.
//!
//! A task of a run or sweep writes `DIR/part-I-of-N.json`, checkpointing to
//! `DIR/ckpt-I-of-N.json`: a part already there is trusted only when it is this task's own (the
//! same config, shard and backend, read back by psicert), a checkpoint only when the run it
//! resumes is this one (the resume's own checks), and the checkpoint is removed once the part
//! is written. `merge` checks every part against the same arguments and names every missing
//! shard. Each step says on stderr what it did, when and where, whatever `--quiet` says.

use super::{Cli, Command};
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, ValueEnum};
use psicert::run::{self, Shard};
use psicert::scenario::ValidScenario;
use psicert::sweep::SweepState;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Copy, Clone, Debug, ValueEnum, PartialEq, Eq)]
pub(crate) enum Mode {
    /// One shard of `psicert run`.
    Run,
    /// One shard of `psicert sweep`.
    Sweep,
    /// Merge the parts of every task into DIR/certificate.json (a run) or DIR/sweep/ (a sweep).
    Merge,
}

#[derive(Args, Debug)]
pub(crate) struct TaskArgs {
    /// What this task does.
    #[arg(value_enum)]
    pub(crate) mode: Mode,
    /// The folder every task of the job shares (on a filesystem every node sees): parts,
    /// checkpoints and the merged outputs.
    #[arg(long, value_name = "DIR")]
    pub(crate) dir: PathBuf,
    /// This task's shard, 1..=N (run and sweep).
    #[arg(long, value_name = "I")]
    pub(crate) task: Option<u64>,
    /// N, the number of shards of the job (the array's size; the same for every task and the merge).
    #[arg(long, value_name = "N")]
    pub(crate) tasks: u64,
    /// Worker threads unless the arguments give --threads (the CPUs the scheduler granted; 0
    /// for one per core).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub(crate) cpus: usize,
    /// The arguments of `psicert run` or `psicert sweep` for the whole job, after `--`: the same
    /// for every task and for the merge.
    #[arg(last = true, value_name = "ARGS")]
    pub(crate) args: Vec<String>,
}

/// Flags the task sets itself, which its arguments may not give.
const OWN_FLAGS: [&str; 6] = ["--shard", "--out", "--checkpoint", "--resume", "--out-dir", "--rollouts-csv"];

/// A line of the task's log: what it did, when (UTC) and where.
fn log(what: &str) {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").map(|h| h.trim().to_string()).unwrap_or_default();
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    note!("psicert task {}: {what} (host {host}, pid {})", utc(secs), std::process::id());
}

/// Seconds since 1970 as `YYYY-MM-DDTHH:MM:SSZ` (the civil calendar from a day count, after
/// Howard Hinnant's `civil_from_days`).
fn utc(secs: u64) -> String {
    let (days, rest) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z", rest / 3600, rest / 60 % 60, rest % 60)
}

/// The paths of task `i` of `n` in `dir`.
fn paths(dir: &Path, i: u64, n: u64) -> (PathBuf, PathBuf) {
    (dir.join(format!("part-{i}-of-{n}.json")), dir.join(format!("ckpt-{i}-of-{n}.json")))
}

/// The arguments parsed as `psicert <command> ARGS EXTRA`.
fn parse(command: &str, args: &[String], extra: &[String]) -> Result<Command> {
    let argv =
        ["psicert", command].into_iter().map(String::from).chain(args.iter().cloned()).chain(extra.iter().cloned());
    let cli =
        Cli::try_parse_from(argv).with_context(|| format!("the arguments of psicert {command}: {}", args.join(" ")))?;
    Ok(cli.command)
}

pub(crate) fn task(args: &TaskArgs) -> Result<ExitCode> {
    let n = args.tasks;
    if n == 0 {
        bail!("--tasks 0: must be ≥ 1, the number of shards of the job (the array's size)");
    }
    if let Some(flag) =
        args.args.iter().find(|a| OWN_FLAGS.iter().any(|f| a.as_str() == *f || a.starts_with(&format!("{f}="))))
    {
        bail!("{flag} in the arguments: a task sets --shard, --out, --checkpoint and --resume itself, and the merge its outputs");
    }
    std::fs::create_dir_all(&args.dir).with_context(|| format!("--dir {}", args.dir.display()))?;
    match args.mode {
        Mode::Merge => merge(args),
        mode => {
            let i = args.task.context("--task I: give this task's shard, 1..=--tasks")?;
            if i == 0 || i > n {
                bail!("--task {i}: must be in 1..={n} (tasks count from 1: submit the array as --array=1-{n})");
            }
            shard(args, mode, i)
        }
    }
}

/// What a part already in the folder is, against this task.
fn check_part(mode: Mode, part: &Path, want: &[String], shard: Shard, backend: Option<&str>) -> Result<bool> {
    let (configs, got_shard, got_backend, complete) = match mode {
        Mode::Run => {
            let st = run::read(part)?;
            (vec![st.config.clone()], st.shard, st.backend.clone(), st.complete())
        }
        _ => {
            let st = SweepState::read(part)?;
            let complete = st.complete();
            (st.configs, st.shard, st.backend, complete)
        }
    };
    if configs != want {
        let (theirs, ours) = configs
            .iter()
            .zip(want)
            .flat_map(|(a, b)| a.lines().zip(b.lines()))
            .find(|(a, b)| a != b)
            .unwrap_or(("another grid", "this one"));
        bail!(
            "{}: made by another run ({theirs}; this task has {ours}): give the job its own --dir, or remove the \
             folder's parts and checkpoints to start it again",
            part.display()
        );
    }
    if got_shard != shard {
        bail!(
            "{}: holds shard {}/{}, not {}/{}",
            part.display(),
            got_shard.index + 1,
            got_shard.count,
            shard.index + 1,
            shard.count
        );
    }
    if let Some(b) = backend.filter(|b| *b != got_backend) {
        bail!("{}: made by backend {got_backend}; this task runs on {b}", part.display());
    }
    Ok(complete)
}

/// The scenario of every point these arguments describe (one for a run), and their engine.
fn scenarios_of(cmd: &Command) -> Result<(Vec<ValidScenario>, super::EngineArgs)> {
    Ok(match cmd {
        Command::Run(a) => (vec![a.scenario.resolve()?], a.engine),
        Command::Sweep(a) => (super::sweep::scenarios_of(a)?, a.engine),
        _ => unreachable!("parsed as a run or a sweep"),
    })
}

fn tomls(scenarios: &[ValidScenario]) -> Vec<String> {
    scenarios.iter().map(|sc| sc.to_toml()).collect()
}

fn shard(args: &TaskArgs, mode: Mode, i: u64) -> Result<ExitCode> {
    let n = args.tasks;
    let shard = Shard { index: i - 1, count: n };
    let command = if mode == Mode::Run { "run" } else { "sweep" };
    let (part, ckpt) = paths(&args.dir, i, n);
    let (scenarios, engine) = scenarios_of(&parse(command, &args.args, &[])?)?;
    let want = tomls(&scenarios);
    log(&format!("{command} task {i}/{n} starts, into {}", args.dir.display()));
    if part.exists() {
        // The backend this task would run on (auto decides as the run would).
        let largest = scenarios.iter().max_by_key(|s| s.agents).expect("a run has a scenario");
        let name = super::backend_for(engine.backend, largest, &engine.gpu, true)?.name();
        if check_part(mode, &part, &want, shard, Some(name))? {
            log(&format!("task {i}/{n} was already done: {} is this task's part; nothing to run", part.display()));
            let _ = std::fs::remove_file(&ckpt);
            return Ok(ExitCode::SUCCESS);
        }
        bail!("{}: an unfinished part, which psicert never writes: remove it", part.display());
    }
    let s = |x: &Path| x.display().to_string();
    let mut extra =
        vec!["--shard".to_string(), format!("{i}/{n}"), "--out".into(), s(&part), "--checkpoint".into(), s(&ckpt)];
    if ckpt.exists() {
        let (done, total) = progress_of(mode, &ckpt)?;
        log(&format!(
            "task {i}/{n} resumes from {}: {done} of {total} rollouts of the shard were done",
            ckpt.display()
        ));
        extra.extend(["--resume".into(), s(&ckpt)]);
    }
    let has_threads = args.args.iter().any(|a| a == "--threads" || a.starts_with("--threads="));
    if args.cpus > 0 && !has_threads {
        extra.extend(["--threads".into(), args.cpus.to_string()]);
    }
    let started = std::time::Instant::now();
    let code = match parse(command, &args.args, &extra)? {
        Command::Run(a) => super::run::run(&a)?,
        Command::Sweep(a) => super::sweep::sweep(&a)?,
        _ => unreachable!("parsed as its mode's command"),
    };
    if code == ExitCode::SUCCESS && part.exists() {
        let _ = std::fs::remove_file(&ckpt);
        log(&format!("task {i}/{n} done in {:.1} s: {}", started.elapsed().as_secs_f64(), part.display()));
    }
    Ok(code)
}

/// Rollouts a checkpoint has done, of its shard's.
fn progress_of(mode: Mode, ckpt: &Path) -> Result<(u64, u64)> {
    let runs = match mode {
        Mode::Run => vec![run::read(ckpt)?],
        _ => SweepState::read(ckpt)?.points,
    };
    let done = runs.iter().map(|r| r.counts.rollouts).sum();
    let per_group = |r: &run::RunState| r.scenario("").map(|s| s.per_group as u64).unwrap_or(0);
    let total = runs
        .iter()
        .map(|r| (r.groups.end - r.groups.start) * per_group(r) + (r.reference.end - r.reference.start))
        .sum();
    Ok((done, total))
}

fn merge(args: &TaskArgs) -> Result<ExitCode> {
    let n = args.tasks;
    // The folder's parts of this job, found by listing it (never by trying all N names).
    let suffix = format!("-of-{n}.json");
    let mut found: Vec<u64> = std::fs::read_dir(&args.dir)
        .with_context(|| format!("--dir {}", args.dir.display()))?
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            name.strip_prefix("part-")?.strip_suffix(suffix.as_str())?.parse().ok()
        })
        .filter(|&i| (1..=n).contains(&i))
        .collect();
    found.sort_unstable();
    let present: Vec<u64> = found.iter().map(|i| i - 1).collect();
    let parts: Vec<PathBuf> = found.iter().map(|&i| paths(&args.dir, i, n).0).collect();
    if let Some((missing, k)) = Shard::missing(&present, n) {
        bail!(
            "{missing} of {} {} missing (no part-I-of-{n}.json for {}): resubmit {} with the same SHARDS and arguments",
            args.dir.display(),
            if k > 1 { "are" } else { "is" },
            if k > 1 { "them" } else { "it" },
            if k > 1 { "those tasks" } else { "that task" }
        );
    }
    let sweep = psicert::run::state::format_of(&parts[0]).as_deref() == Some(psicert::sweep::FORMAT);
    let mode = if sweep { Mode::Sweep } else { Mode::Run };
    let plain = parse(if sweep { "sweep" } else { "run" }, &args.args, &[])?;
    let want = tomls(&scenarios_of(&plain)?.0);
    for (k, p) in parts.iter().enumerate() {
        check_part(mode, p, &want, Shard { index: k as u64, count: n }, None)?;
    }
    let s = |x: &Path| x.display().to_string();
    let mut argv: Vec<String> = parts.iter().map(|p| s(p)).collect();
    let out = if sweep {
        argv.extend(["--out-dir".into(), s(&args.dir.join("sweep"))]);
        if let Command::Sweep(a) = &plain {
            if let Some(t) = a.target {
                argv.extend(["--target".into(), t.to_string()]);
            }
        }
        args.dir.join("sweep")
    } else {
        argv.extend(["--out".into(), s(&args.dir.join("certificate.json"))]);
        args.dir.join("certificate.json")
    };
    let code = match parse("merge", &argv, &[])? {
        Command::Merge(a) => super::merge::merge(&a)?,
        _ => unreachable!("parsed as merge"),
    };
    log(&format!("merged {n} parts into {}", out.display()));
    Ok(code)
}

#[cfg(test)]
mod tests {
    #[test]
    fn utc_is_the_civil_calendar() {
        assert_eq!(super::utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(super::utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(super::utc(1_798_118_607), "2026-12-24T13:23:27Z");
    }
}

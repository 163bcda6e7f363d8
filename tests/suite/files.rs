//! Outputs under hostile use, as processes: inherited descriptors written in place, a reader
//! that leaves, a full stderr, files of other users and modes, signals at every phase of a
//! commit, two commands on one folder, and the names a filesystem allows.

use crate::common::*;

use std::fs::{File, OpenOptions};
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A run small enough to take a fraction of a second.
const QUICK: [&str; 9] =
    ["run", "-q", "--backend", "cpu", "--set", "groups=2", "--set", "reference_rollouts=200", "--set"];

fn quick(extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = QUICK.iter().map(|s| s.to_string()).collect();
    a.push("calibration_rollouts=100".into());
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

fn append(path: &Path) -> File {
    OpenOptions::new().append(true).create(true).open(path).unwrap()
}

/// /dev/stdout, /dev/stderr, /dev/fd/N and /proc/self/fd/N are the descriptors the command was
/// given: written in place, so what a `>>` redirection already holds stays, and a pipe gets the
/// output as it is made (once, the target was resolved to the file and replaced by a rename).
#[test]
fn inherited_descriptors_are_written_in_place() {
    let dir = tmpdir("fds");
    for (flag, fd) in [("/dev/stderr", 2), ("/dev/stdout", 1), ("/proc/self/fd/2", 2)] {
        let log = dir.join("log.txt");
        std::fs::write(&log, "old\n").unwrap();
        let mut cmd = bin();
        cmd.args(quick(&["--out", flag]));
        if fd == 1 {
            cmd.stdout(append(&log)).stderr(Stdio::null());
        } else {
            cmd.stdout(Stdio::null()).stderr(append(&log));
        }
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{flag}");
        let text = std::fs::read_to_string(&log).unwrap();
        assert!(text.starts_with("old\n{"), "{flag}: {text:.80}");
        assert!(text.contains("\"psicert_version\""), "{flag}");
        if fd == 1 {
            assert!(text.contains("p_ref (95% CI)"), "{flag}: the table went missing");
        }
    }
    // A descriptor the shell opened (`3>>file`, the form of `>(cmd)`), and a pipe (`| cmd`).
    let log = dir.join("three.txt");
    std::fs::write(&log, "old\n").unwrap();
    let line =
        format!("{} {} --out /dev/fd/3 3>>{}", env!("CARGO_BIN_EXE_psicert"), quick(&[]).join(" "), log.display());
    let o = Command::new("sh").args(["-c", &line]).stdout(Stdio::null()).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::read_to_string(&log).unwrap().starts_with("old\n{"));
    let o = bin().args(quick(&["--out", "/dev/stdout"])).stdout(Stdio::piped()).output().unwrap();
    assert!(o.status.success() && String::from_utf8_lossy(&o.stdout).contains("\"psicert_version\""));
    // A descriptor that is not open, or not for writing, is refused before any work.
    let o = bin().args(quick(&["--out", "/dev/fd/9"])).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("file descriptor 9 is not open"));
    let o = bin().args(quick(&["--out", "/dev/stdin"])).stdin(File::open(&log).unwrap()).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("not open for writing"));
}

/// A reader that leaves a FIFO output is an error (status 2, a message, no other output):
/// only a closed stdout is a quiet exit. A full stderr costs nothing: the run's outputs are there.
#[test]
fn a_broken_output_is_an_error_and_a_full_stderr_is_not() {
    let dir = tmpdir("pipes");
    let (fifo, groups) = (dir.join("ff"), dir.join("g.csv"));
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let reader = Command::new("head").args(["-c1"]).arg(&fifo).stdout(Stdio::null()).spawn().unwrap();
    let o = bin()
        // 10 000 groups are listed: a certificate of megabytes, more than a pipe holds.
        .args(quick(&["--set", "groups=10000", "--set", "per_group=2", "--set", "steps=1", "--out"]))
        .arg(&fifo)
        .arg("--groups-csv")
        .arg(&groups)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--out") && err.contains("Broken pipe"), "{err}");
    assert!(!groups.exists(), "the other outputs appeared");
    let _ = reader.wait_with_output();
    let out = dir.join("o.json");
    let o = bin()
        .args(quick(&["--out", out.to_str().unwrap()]))
        .stderr(File::create("/dev/full").unwrap())
        .output()
        .unwrap();
    assert!(o.status.success() && out.exists(), "{:?}", o.status);
}

/// A replaced file keeps its mode; one this user cannot write, or with another hard link, is
/// refused before any work and left as it was. (The other user's file needs root to set up.)
#[test]
fn replaced_files_keep_their_mode_and_others_are_left_alone() {
    let dir = tmpdir("owners");
    let private = dir.join("private.json");
    std::fs::write(&private, "x").unwrap();
    std::fs::set_permissions(&private, std::fs::Permissions::from_mode(0o600)).unwrap();
    ok(&bin().args(quick(&["--out", private.to_str().unwrap()])).output().unwrap());
    assert_eq!(std::fs::metadata(&private).unwrap().permissions().mode() & 0o777, 0o600);
    assert!(std::fs::read_to_string(&private).unwrap().contains("psicert_version"));
    let (a, b) = (dir.join("a.json"), dir.join("b.json"));
    std::fs::write(&a, "linked").unwrap();
    std::fs::hard_link(&a, &b).unwrap();
    let o = bin().args(quick(&["--out", a.to_str().unwrap()])).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("2 hard links"));
    assert_eq!(std::fs::read_to_string(&b).unwrap(), "linked");
    // As an unprivileged user, a read-only file of root's in a folder anyone may write.
    let root = Command::new("id").arg("-u").output().map(|o| o.stdout == b"0\n").unwrap_or(false);
    let setpriv = Path::new("/usr/bin/setpriv").exists();
    if !(root && setpriv) {
        eprintln!("NOTE: not root or no setpriv: the other user's file is not tried here");
        return;
    }
    let shared = dir.join("shared");
    std::fs::create_dir(&shared).unwrap();
    std::fs::set_permissions(&shared, std::fs::Permissions::from_mode(0o1777 & !0o1000)).unwrap();
    std::fs::set_permissions(&*dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    let theirs = shared.join("theirs.json");
    std::fs::write(&theirs, "root's").unwrap();
    std::fs::set_permissions(&theirs, std::fs::Permissions::from_mode(0o444)).unwrap();
    let exe = dir.join("psicert");
    std::fs::copy(env!("CARGO_BIN_EXE_psicert"), &exe).unwrap();
    let o = Command::new("setpriv")
        .args(["--reuid=nobody", "--regid=nogroup", "--clear-groups"])
        .arg(&exe)
        .args(quick(&["--out", theirs.to_str().unwrap()]))
        .env("HOME", &shared)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("not writable by this user"), "{err}");
    assert_eq!(std::fs::read_to_string(&theirs).unwrap(), "root's");
}

/// Waits until `cond` holds (or the child ends, which fails the test).
fn wait_for(child: &mut Child, cond: impl Fn() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(child.try_wait().unwrap().is_none(), "the command ended too soon");
        assert!(start.elapsed() < Duration::from_secs(60), "waited a minute");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn signal(child: &Child, name: &str) {
    assert!(Command::new("kill").args([&format!("-{name}"), &child.id().to_string()]).status().unwrap().success());
}

/// The four files of a sweep are new together or old together, whatever signal arrives during
/// their commit; a second sweep into the same folder is refused while the first runs; a folder
/// the command made, and every temporary file, go with any terminating signal.
#[test]
fn signals_and_a_second_writer_leave_whole_outputs() {
    let dir = tmpdir("commit");
    let out = dir.join("sweep");
    std::fs::create_dir(&out).unwrap();
    let names = ["sweep.csv", "sweep.md", "sweep.json", "sweep.png"];
    for n in names {
        std::fs::write(out.join(n), "old").unwrap();
    }
    let sweep = |out: &Path, extra: &[&str]| {
        let mut c = bin();
        c.args(["sweep", "-q", "--backend", "cpu", "--grid", "psi=1,2", "--set", "groups=2"]);
        c.args(["--set", "calibration_rollouts=100", "--out-dir"]).arg(out).args(extra);
        c.stdout(Stdio::null()).stderr(Stdio::piped());
        c
    };
    let mut child =
        sweep(&out, &["--set", "reference_rollouts=200"]).env("PSICERT_COMMIT_PAUSE_MS", "300").spawn().unwrap();
    // The first rename has happened once one file is no longer "old".
    wait_for(&mut child, || names.iter().any(|n| std::fs::read(out.join(n)).is_ok_and(|b| b != b"old")));
    signal(&child, "INT");
    let status = child.wait().unwrap();
    let new: Vec<bool> = names.iter().map(|n| std::fs::read(out.join(n)).unwrap() != b"old").collect();
    assert!(new.iter().all(|&x| x), "signal {status:?} during the commit left {new:?}");
    let left: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(left.len(), 4, "{left:?}");

    // A second writer of the same folder is refused while the first one runs.
    let mut first = sweep(&out, &["--set", "reference_rollouts=3000000"]).spawn().unwrap();
    wait_for(&mut first, || std::fs::read_dir(&out).unwrap().count() > 4);
    let o = sweep(&out, &["--set", "reference_rollouts=200"]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("another psicert"), "{err}");
    signal(&first, "TERM");
    first.wait().unwrap();

    // A folder made for the outputs, and the temporary files, go with every terminating signal.
    for (k, sig) in ["INT", "TERM", "QUIT", "USR1", "HUP"].iter().enumerate() {
        let made = dir.join(format!("made{k}"));
        let mut c = sweep(&made, &["--set", "reference_rollouts=3000000"]).spawn().unwrap();
        wait_for(&mut c, || made.is_dir() && std::fs::read_dir(&made).unwrap().count() > 0);
        signal(&c, sig);
        let status = c.wait().unwrap();
        assert!(!made.exists(), "SIG{sig} ({status:?}) left {}", made.display());
        let stray: Vec<_> = std::fs::read_dir(&*dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|n| n.contains(".psicert-"))
            .collect();
        assert!(stray.is_empty(), "SIG{sig} left {stray:?}");
    }
}

/// Names the filesystem allows work (255 bytes), and paths that cannot be a file are refused by
/// name before any work: a symlink loop (it was replaced by a file), a trailing slash (it wrote a
/// file), an --out-dir that is a file or a dangling link ("File exists (os error 17)").
#[test]
fn names_and_paths_at_their_limits() {
    let dir = tmpdir("names");
    let long = dir.join(format!("{}.json", "a".repeat(250)));
    ok(&bin().args(quick(&["--out", long.to_str().unwrap()])).output().unwrap());
    assert!(long.exists());
    let (l1, l2) = (dir.join("loop1"), dir.join("loop2"));
    std::os::unix::fs::symlink(&l2, &l1).unwrap();
    std::os::unix::fs::symlink(&l1, &l2).unwrap();
    let o = bin().args(quick(&["--out", l1.to_str().unwrap()])).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("symbolic links"));
    assert!(std::fs::symlink_metadata(&l1).unwrap().file_type().is_symlink());
    let slash = format!("{}/", dir.join("name").display());
    let o = bin().args(quick(&["--out", &slash])).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("ends in '/'"));
    assert!(!dir.join("name").exists());
    let file = dir.join("afile");
    std::fs::write(&file, "").unwrap();
    let dangling = dir.join("dl");
    std::os::unix::fs::symlink("/nonexistent/folder", &dangling).unwrap();
    for (d, needle) in [(&file, "is not a folder"), (&dangling, "symbolic link")] {
        let o = psicert(&["sweep", "--grid", "psi=1,2", "--out-dir", d.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle) && !err.contains("os error 17"), "{err}");
    }
}

/// Messages say what was wrong: a value that underflows f64 is not "0" (on the command line and
/// in a file), a [sweep] table's axis is not called --grid, a missing part is not "shards of a
/// run", and bench refuses what it would mislabel.
#[test]
fn messages_name_what_was_given() {
    let dir = tmpdir("messages31");
    let o = psicert(&["run", "--set", "dt=1e-400"]);
    assert!(
        !o.status.success()
            && String::from_utf8_lossy(&o.stderr).contains("dt = 1e-400")
            && String::from_utf8_lossy(&o.stderr).contains("underflows")
    );
    let cfg = dir.join("u.toml");
    std::fs::write(&cfg, "dt = 1e-400\n").unwrap();
    let o = psicert(&["run", "--config", cfg.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("line 1: dt = 1e-400"));
    let table = dir.join("s.toml");
    std::fs::write(&table, "[sweep]\npsi = [1, nan]\n").unwrap();
    let o = psicert(&["sweep", "--config", table.to_str().unwrap(), "--out-dir", dir.join("x").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("[sweep] psi of") && !err.contains("--grid") && err.matches("finite").count() == 1, "{err}");
    let part = dir.join("p2.json");
    ok(&psicert(&[
        "sweep",
        "-q",
        "--grid",
        "psi=1,2",
        "--set",
        "groups=2",
        "--set",
        "reference_rollouts=100",
        "--set",
        "calibration_rollouts=100",
        "--shard",
        "2/2",
        "--out",
        part.to_str().unwrap(),
    ]));
    let o = psicert(&[
        "merge",
        dir.join("missing.json").to_str().unwrap(),
        part.to_str().unwrap(),
        "--out-dir",
        dir.join("m").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("missing.json") && err.contains("No such file") && !err.contains("shards of a run"), "{err}");
    let o = psicert(&["bench", "--set", "agents=5"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--agents"));
    let o = psicert(&["bench", "--reps", "0"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--reps 0"));
}

//! Job arrays on a real Slurm: munged, slurmctld and slurmd started here, every file under a
//! temporary folder, and `deploy/slurm-array.sh` driven as docs/guide.md ("Job arrays") documents
//! it. Needs Debian's munge, slurmctld, slurmd and slurm-client, and root (slurmd runs the jobs
//! as their user); without them the test says so loudly, and fails when PSICERT_REQUIRE_SLURM=1
//! (CI sets it, and installs them).

use crate::common::*;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/slurm-array.sh");

/// A single-node Slurm of this test's own: its daemons stopped by PID when dropped.
struct Slurm {
    dir: PathBuf,
    conf: PathBuf,
    daemons: Vec<(&'static str, Child)>,
}

impl Drop for Slurm {
    fn drop(&mut self) {
        for (_, d) in self.daemons.iter_mut().rev() {
            let _ = Command::new("kill").arg(d.id().to_string()).status();
            let _ = d.wait();
        }
    }
}

/// Whether the daemons can be tried here; None with the reason when not.
fn unavailable() -> Option<String> {
    let root = Command::new("id").arg("-u").output().map(|o| o.stdout == b"0\n").unwrap_or(false);
    if !root {
        return Some("not root (slurmd must run the jobs)".into());
    }
    for bin in ["munged", "munge", "slurmctld", "slurmd", "sbatch", "scontrol", "sinfo"] {
        let found = Command::new("sh").args(["-c", &format!("command -v {bin}")]).output().map(|o| o.status.success());
        if !found.unwrap_or(false) {
            return Some(format!("{bin} not found (apt-get install munge slurmctld slurmd slurm-client)"));
        }
    }
    None
}

fn wait_until(what: &str, limit: Duration, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(start.elapsed() < limit, "waited {limit:?} for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

impl Slurm {
    fn start(dir: &Path) -> Slurm {
        let p = |f: &str| dir.join(f);
        for d in ["key", "munge", "state", "spool"] {
            std::fs::create_dir_all(p(d)).unwrap();
        }
        use std::os::unix::fs::PermissionsExt;
        let mode = |f: &str, m: u32| std::fs::set_permissions(p(f), std::fs::Permissions::from_mode(m)).unwrap();
        // munged wants its key private and its socket's folder open to all.
        let key: Vec<u8> =
            (0..1024u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8 ^ std::process::id() as u8).collect();
        std::fs::write(p("key/munge.key"), key).unwrap();
        mode("key/munge.key", 0o400);
        mode("key", 0o700);
        mode("munge", 0o755);
        let socket = p("munge/socket");
        let mut slurm = Slurm { dir: dir.to_path_buf(), conf: p("slurm.conf"), daemons: Vec::new() };
        let munged = Command::new("munged")
            .args(["-F", "--key-file"])
            .arg(p("key/munge.key"))
            .arg("--socket")
            .arg(&socket)
            .arg("--pid-file")
            .arg(p("munge/pid"))
            .arg("--log-file")
            .arg(p("munge/log"))
            .arg("--seed-file")
            .arg(p("munge/seed"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("munged");
        slurm.daemons.push(("munged", munged));
        wait_until("munged's socket", Duration::from_secs(20), || socket.exists());
        let host = String::from_utf8(Command::new("hostname").arg("-s").output().unwrap().stdout).unwrap();
        let host = host.trim();
        let cpus = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        // Ports of this process's own, so that another Slurm on the machine does not answer.
        let port = 20_000 + (std::process::id() % 20_000) as u16;
        let d = dir.display();
        let conf = format!(
            "ClusterName=psicerttest\nSlurmctldHost={host}\nSlurmUser=root\nSlurmdUser=root\nAuthType=auth/munge\n\
             AuthInfo=socket={}\nCredType=cred/munge\nMpiDefault=none\nStateSaveLocation={d}/state\n\
             SlurmdSpoolDir={d}/spool\nSlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\nSlurmctldPort={port}\n\
             SlurmdPort={}\nProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
             JobAcctGatherType=jobacct_gather/none\nAccountingStorageType=accounting_storage/none\n\
             JobCompType=jobcomp/filetxt\nJobCompLoc={d}/jobcomp.txt\nSchedulerType=sched/backfill\n\
             SelectType=select/cons_tres\nSelectTypeParameters=CR_CPU\nReturnToService=2\nMinJobAge=3600\n\
             NodeName={host} CPUs={cpus} State=UNKNOWN\nPartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            socket.display(),
            port + 1
        );
        std::fs::write(&slurm.conf, conf).unwrap();
        for daemon in ["slurmctld", "slurmd"] {
            let child = Command::new(daemon)
                .arg("-D")
                .arg("-f")
                .arg(&slurm.conf)
                .env("SLURM_CONF", &slurm.conf)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap_or_else(|e| panic!("{daemon}: {e}"));
            slurm.daemons.push((daemon, child));
            std::thread::sleep(Duration::from_millis(500));
        }
        let log = |f: &str| std::fs::read_to_string(p(f)).unwrap_or_default();
        let start = Instant::now();
        loop {
            let o = slurm.client("sinfo").args(["-h", "-o", "%t"]).output().unwrap();
            if String::from_utf8_lossy(&o.stdout).trim() == "idle" {
                break;
            }
            for (name, d) in &mut slurm.daemons {
                assert!(
                    d.try_wait().unwrap().is_none(),
                    "{name} exited: {}{}",
                    log("slurmctld.log"),
                    log("slurmd.log")
                );
            }
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "the node is not idle after a minute: {}\n{}",
                String::from_utf8_lossy(&o.stderr),
                log("slurmctld.log")
            );
            std::thread::sleep(Duration::from_millis(300));
        }
        slurm
    }

    /// A Slurm client command pointed at this Slurm.
    fn client(&self, name: &str) -> Command {
        let mut c = Command::new(name);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// `sbatch --parsable` of the deploy script from `dir`, with the job's environment.
    fn sbatch(&self, dir: &Path, env: &[(&str, &str)], options: &[&str], mode: &str, args: &[&str]) -> String {
        let mut c = self.client("sbatch");
        c.current_dir(dir).arg("--parsable").args(options).arg(SCRIPT).arg(mode).args(args);
        c.env("PSICERT", env!("CARGO_BIN_EXE_psicert"));
        for (k, v) in env {
            c.env(k, v);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "sbatch: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap().trim().split(';').next().unwrap().to_string()
    }

    /// The merge of an array's parts, as the guide submits it: after any end of the array, its
    /// own log `psicert-merge-<job>.log`.
    fn merge_after(&self, dir: &Path, env: &[(&str, &str)], array: &str, args: &[&str]) -> String {
        let after = format!("--dependency=afterany:{array}");
        self.sbatch(dir, env, &[&after, "--output=psicert-merge-%j.log"], "merge", args)
    }

    /// The state of a job (COMPLETED, FAILED, PENDING, …).
    fn state(&self, job: &str) -> String {
        let o = self.client("scontrol").args(["show", "job", job]).output().unwrap();
        let text = String::from_utf8_lossy(&o.stdout);
        text.split_whitespace().find_map(|w| w.strip_prefix("JobState=")).unwrap_or("UNKNOWN").to_string()
    }

    /// Waits for a job (or every task of an array) to end; returns its states.
    fn wait(&self, job: &str) -> Vec<String> {
        let start = Instant::now();
        loop {
            let o = self.client("scontrol").args(["show", "job", job]).output().unwrap();
            let states: Vec<String> = String::from_utf8_lossy(&o.stdout)
                .split_whitespace()
                .filter_map(|w| w.strip_prefix("JobState=").map(String::from))
                .collect();
            let over = |s: &String| {
                ["COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY"].contains(&s.as_str())
            };
            if !states.is_empty() && states.iter().all(over) {
                return states;
            }
            assert!(start.elapsed() < Duration::from_secs(300), "job {job} still {states:?} after 5 minutes");
            std::thread::sleep(Duration::from_millis(300));
        }
    }
}

fn log_of(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn job_arrays_on_a_real_slurm() {
    if let Some(why) = unavailable() {
        eprintln!("SKIPPED: no Slurm here: {why} (set PSICERT_REQUIRE_SLURM=1 to make this a failure)");
        assert!(std::env::var("PSICERT_REQUIRE_SLURM").as_deref() != Ok("1"), "PSICERT_REQUIRE_SLURM=1: {why}");
        return;
    }
    let started = Instant::now();
    let dir = tmpdir("slurm-real");
    let slurm = Slurm::start(&dir.join("slurm"));
    let work = dir.join("work");
    std::fs::create_dir_all(&work).unwrap();
    let out = work.join("out");
    let out_s = out.to_str().unwrap().to_string();
    let run = [
        "--backend",
        "cpu",
        "--set",
        "groups=7",
        "--set",
        "reference_rollouts=2000",
        "--set",
        "calibration_rollouts=100",
    ];
    let whole = |args: &[&str], file: &Path| {
        let mut a = vec!["run", "-q"];
        a.extend(args);
        a.extend(["--out", file.to_str().unwrap()]);
        ok(&psicert(&a));
        std::fs::read(file).unwrap()
    };

    // (a) A 4-task array and its merge (afterany): the unsharded certificate, byte for byte.
    let env = [("SHARDS", "4"), ("OUT_DIR", out_s.as_str())];
    let array = slurm.sbatch(&work, &env, &["--array=1-4"], "run", &run);
    let merge = slurm.merge_after(&work, &env, &array, &run);
    assert_eq!(slurm.wait(&merge), ["COMPLETED"], "{}", log_of(&work, &format!("psicert-merge-{merge}.log")));
    assert!(slurm.wait(&array).iter().all(|s| s == "COMPLETED"));
    let expected = whole(&run, &work.join("whole-a.json"));
    assert!(std::fs::read(out.join("certificate.json")).unwrap() == expected, "(a): merged certificate differs");
    assert!(!std::fs::read_dir(&out).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().starts_with("ckpt")));
    let log1 = log_of(&work, &format!("psicert-{array}_1.log"));
    assert!(log1.contains("run task 1/4 starts") && log1.contains("task 1/4 done"), "{log1}");

    // (c) The same folder, other arguments: no task returns the old part, the merge fails, and
    // the old certificate is not claimed as the new one.
    let mut other = run.to_vec();
    other.extend(["--set", "seed=2"]);
    let array2 = slurm.sbatch(&work, &env, &["--array=1-4"], "run", &other);
    let merge2 = slurm.merge_after(&work, &env, &array2, &other);
    assert_eq!(slurm.wait(&merge2), ["FAILED"]);
    assert!(slurm.wait(&array2).iter().all(|s| s == "FAILED"));
    let log = log_of(&work, &format!("psicert-{array2}_3.log"));
    assert!(log.contains("made by another run (seed = 1; this task has seed = 2)"), "{log}");
    assert!(log_of(&work, &format!("psicert-merge-{merge2}.log")).contains("made by another run"));
    assert!(std::fs::read(out.join("certificate.json")).unwrap() == expected);

    // (b) A task killed with SIGKILL mid-run and requeued resumes from its checkpoint; the merge
    // is still the unsharded run's. One thread a task and a large reference batch: seconds.
    let out_b = work.join("out-b");
    let env_b = [("SHARDS", "2"), ("OUT_DIR", out_b.to_str().unwrap())];
    let long = [
        "--backend",
        "cpu",
        "--set",
        "groups=7",
        "--set",
        "reference_rollouts=3000000",
        "--set",
        "calibration_rollouts=100",
        "--checkpoint-every",
        "65536",
    ];
    let array3 = slurm.sbatch(&work, &env_b, &["--array=1-2"], "run", &long);
    let ckpt = out_b.join("ckpt-2-of-2.json");
    let task2 = format!("{array3}_2");
    wait_until("task 2's first checkpoint", Duration::from_secs(120), || {
        ckpt.exists() || slurm.state(&task2) == "COMPLETED"
    });
    assert!(ckpt.exists(), "task 2 finished before it could be killed: make its batch larger");
    let pattern = format!("task run --dir {} --task 2", out_b.display());
    let pid = String::from_utf8(Command::new("pgrep").args(["-f", &pattern]).output().unwrap().stdout).unwrap();
    let pid = pid.split_whitespace().next().expect("task 2's psicert is running").to_string();
    assert!(Command::new("kill").args(["-KILL", &pid]).status().unwrap().success());
    wait_until("task 2 to fail", Duration::from_secs(60), || slurm.state(&task2) == "FAILED");
    assert!(slurm.client("scontrol").args(["requeue", &task2]).status().unwrap().success());
    // A requeued job waits (BeginTime) before it may start again: let it start now.
    let _ = slurm.client("scontrol").args(["update", &format!("JobId={task2}"), "StartTime=now"]).status();
    let merge3 = slurm.merge_after(&work, &env_b, &array3, &long);
    assert_eq!(slurm.wait(&merge3), ["COMPLETED"], "{}", log_of(&work, &format!("psicert-merge-{merge3}.log")));
    let log2 = log_of(&work, &format!("psicert-{array3}_2.log"));
    assert!(log2.contains("restart 1") && log2.contains("task 2/2 resumes from"), "{log2}");
    assert_eq!(log2.matches("run task 2/2 starts").count(), 2, "one log for both attempts: {log2}");
    assert!(
        std::fs::read(out_b.join("certificate.json")).unwrap() == whole(&long, &work.join("whole-b.json")),
        "(b): differs"
    );
    assert!(!ckpt.exists(), "the finished task's checkpoint was left");

    // (d) A sweep array: the same four files as the whole sweep.
    let out_d = work.join("out-d");
    let env_d = [("SHARDS", "3"), ("OUT_DIR", out_d.to_str().unwrap())];
    let sweep = [
        "--backend",
        "cpu",
        "--grid",
        "psi=0.5,3",
        "--set",
        "groups=4",
        "--set",
        "reference_rollouts=600",
        "--set",
        "calibration_rollouts=100",
    ];
    let array4 = slurm.sbatch(&work, &env_d, &["--array=1-3"], "sweep", &sweep);
    let merge4 = slurm.merge_after(&work, &env_d, &array4, &sweep);
    assert_eq!(slurm.wait(&merge4), ["COMPLETED"], "{}", log_of(&work, &format!("psicert-merge-{merge4}.log")));
    let whole_d = work.join("whole-d");
    let mut a = vec!["sweep", "-q"];
    a.extend(sweep);
    a.extend(["--out-dir", whole_d.to_str().unwrap()]);
    ok(&psicert(&a));
    for f in ["sweep.csv", "sweep.md", "sweep.json", "sweep.png"] {
        assert!(
            std::fs::read(out_d.join("sweep").join(f)).unwrap() == std::fs::read(whole_d.join(f)).unwrap(),
            "(d): {f} differs"
        );
    }
    eprintln!("a real Slurm (daemons {}): (a)–(d) in {:.1} s", slurm.dir.display(), started.elapsed().as_secs_f64());
}

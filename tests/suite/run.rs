//! The run driver: shards tile the range and merge byte for byte, checkpoints resume after a
//! real kill -9 to the same bytes, state files are verified, and runs of many groups keep no list.

use crate::common::*;

use psicert::run::Shard;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn shard_parts_tile_the_range() {
    for (total, n) in [(10u64, 3u64), (2000, 3), (7, 7), (5, 8), (1 << 40, 13)] {
        let mut next = 0;
        for i in 0..n {
            let r = Shard { index: i, count: n }.part(total);
            assert_eq!(r.start, next);
            next = r.end;
        }
        assert_eq!(next, total);
    }
    assert_eq!("3/8".parse::<Shard>(), Ok(Shard { index: 2, count: 8 }));
    for bad in ["0/3", "4/3", "3", "a/b", "1/0"] {
        assert!(bad.parse::<Shard>().is_err(), "{bad}");
    }
}

const RUN: [&str; 12] = [
    "--backend",
    "cpu",
    "-q",
    "--preset",
    "crossing",
    "--set",
    "groups=10",
    "--set",
    "reference_rollouts=2000",
    "--set",
    "calibration_rollouts=300",
    "--set",
];

#[test]
fn merged_shards_are_byte_identical_to_the_whole_run() {
    let dir = tmpdir("shards");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let mut args: Vec<&str> = vec!["run"];
    args.extend(RUN);
    args.push("agents=3");
    let whole = p("whole.json");
    let mut w = args.clone();
    w.extend(["--out", &whole]);
    ok(&psicert(&w));
    // Three shards (3 divides neither 10 groups nor 2000 reference rollouts), as separate processes.
    let parts: Vec<String> = (1..=3).map(|i| p(&format!("part{i}.json"))).collect();
    let children: Vec<_> = (1..=3)
        .map(|i| {
            let shard = format!("{i}/3");
            let mut a = args.clone();
            a.extend(["--shard", &shard, "--out", &parts[i - 1]]);
            bin().args(&a).stdout(Stdio::null()).spawn().unwrap()
        })
        .collect();
    for mut c in children {
        assert!(c.wait().unwrap().success());
    }
    let merged = p("merged.json");
    ok(&psicert(&["merge", &parts[2], &parts[0], &parts[1], "--out", &merged]));
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&merged).unwrap(), "merged certificate differs");

    // Incomplete or inconsistent sets are refused with a reason.
    let o = psicert(&["merge", &parts[0], &parts[1]]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("shard 3/3 is missing"));
    let o = psicert(&["merge", &parts[0], &parts[0], &parts[1], &parts[2]]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("appears twice"));
    let other = p("other.json");
    let mut a = args.clone();
    a.pop();
    a.extend(["agents=2", "--shard", "1/3", "--out", &other]);
    ok(&psicert(&a));
    let o = psicert(&["merge", &other, &parts[1], &parts[2]]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("config differs"));
    // The group normaliser cannot be split.
    let mut a = args.clone();
    a.extend(["--set", "normalizer=group", "--shard", "1/2", "--out", &other]);
    let o = psicert(&a);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("normalizer = \"group\""));
}

/// A run whose QP fails at every step certifies nothing, for any event type: every rollout is an
/// event (p̂ = 1 in every group, p_ref = 1), and so in the shards that merge to it and in the
/// per-rollout CSV (z = 0); a sweep over the event types says the same.
#[test]
fn rollouts_with_solver_failures_are_events_of_every_type() {
    let dir = tmpdir("failed-solves");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let small = [
        "-q",
        "--backend",
        "cpu",
        "--preset",
        "swarm",
        "--set",
        "agents=4",
        "--set",
        "psi=1e160",
        "--set",
        "groups=3",
        "--set",
        "per_group=4",
        "--set",
        "reference_rollouts=9",
        "--set",
        "calibration_rollouts=4",
    ];
    for event in ["margin", "violation", "collision"] {
        let (whole, csv) = (p(&format!("{event}.json")), p(&format!("{event}.csv")));
        let ev = format!("event={event}");
        let mut a = vec!["run"];
        a.extend(small);
        a.extend(["--set", &ev, "--out", &whole, "--rollouts-csv", &csv]);
        ok(&psicert(&a));
        let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&whole).unwrap()).unwrap();
        assert_eq!(j["summary"]["p_hat"].as_f64(), Some(1.0), "{event}: {}", j["summary"]);
        assert_eq!(j["reference"]["events"].as_u64(), Some(9), "{event}");
        assert_eq!(j["counts"]["rollouts_with_solver_failures"], j["counts"]["rollouts"], "{event}");
        let rows = std::fs::read_to_string(&csv).unwrap();
        let data: Vec<&str> = rows.lines().filter(|l| !l.starts_with('#') && !l.starts_with("rollout")).collect();
        assert_eq!(data.len(), 12);
        assert!(data.iter().all(|l| l.ends_with(",0.0")), "{event}: z of a failed rollout is 0\n{rows}");
        let parts: Vec<String> = (1..=2).map(|i| p(&format!("{event}-{i}.json"))).collect();
        for (i, part) in parts.iter().enumerate() {
            let shard = format!("{}/2", i + 1);
            let mut a = vec!["run"];
            a.extend(small);
            a.extend(["--set", &ev, "--shard", &shard, "--out", part]);
            ok(&psicert(&a));
        }
        let merged = p(&format!("{event}-merged.json"));
        ok(&psicert(&["merge", &parts[0], &parts[1], "--out", &merged]));
        assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&merged).unwrap(), "{event}: merged differs");
    }
    let out = p("sweep");
    let mut a = vec!["sweep"];
    a.extend(small);
    a.extend(["--grid", "event=margin,violation,collision", "--out-dir", &out]);
    ok(&psicert(&a));
    let sweep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sweep/sweep.json")).unwrap()).unwrap();
    let points = sweep["points"].as_array().unwrap();
    assert_eq!(points.len(), 3);
    for point in points {
        assert_eq!(point["certificate"]["reference"]["p_ref"].as_f64(), Some(1.0), "{}", point["values"]);
    }
}

/// Every number a state holds round-trips: δ = 1e-320 (whose 2/δ was infinite), and a run whose
/// every rollout failed to draw its start (no finite hmax for the normaliser, no initial h̃ for
/// the plug-in bound) shard and merge to the unsharded certificate, with no null in any file.
#[test]
fn every_number_of_a_state_round_trips() {
    let dir = tmpdir("finite");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let cases: [&[&str]; 2] = [
        &[
            "--set",
            "delta=1e-320",
            "--set",
            "groups=4",
            "--set",
            "reference_rollouts=100",
            "--set",
            "calibration_rollouts=50",
        ],
        &[
            "--set",
            "agents=8",
            "--set",
            "dim=3",
            "--set",
            "box_hi=1",
            "--set",
            "groups=2",
            "--set",
            "per_group=5",
            "--set",
            "reference_rollouts=10",
            "--set",
            "calibration_rollouts=5",
        ],
    ];
    for (k, sets) in cases.iter().enumerate() {
        let mut run = vec!["run", "--backend", "cpu", "-q"];
        run.extend(*sets);
        let whole = p(&format!("whole{k}.json"));
        let mut a = run.clone();
        a.extend(["--out", &whole]);
        ok(&psicert(&a));
        let parts = run_shards(&run, 2, &|f| p(&format!("c{k}-{f}")));
        let merged = p(&format!("merged{k}.json"));
        ok(&psicert(&["merge", &parts[0], &parts[1], "--out", &merged]));
        assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&merged).unwrap(), "case {k}");
        // A null is an absent optional record (plugin_sat, replay_check), never a number.
        fn nulls(v: &serde_json::Value, key: &str, out: &mut Vec<String>) {
            match v {
                serde_json::Value::Null if key != "plugin_sat" && key != "replay_check" => out.push(key.into()),
                serde_json::Value::Array(a) => a.iter().for_each(|x| nulls(x, key, out)),
                serde_json::Value::Object(o) => o.iter().for_each(|(k, x)| nulls(x, k, out)),
                _ => {}
            }
        }
        for f in parts.iter().chain([&whole]) {
            let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(f).unwrap()).unwrap();
            let mut found = Vec::new();
            nulls(&v, "", &mut found);
            assert!(found.is_empty(), "case {k}: null at {found:?} in {f}");
        }
    }
}

/// Checkpoints cost work in proportion to the run's: 1 500 groups of 2 at `--checkpoint-every 1`
/// write far fewer than 200 (one a group rewrote every row 1 500 times; the abort after the
/// 200th would fire). A fresh `--checkpoint` onto an unfinished run's checkpoint is refused,
/// where it would have thrown its progress away; `--shard 1/1` writes a part that merges.
#[test]
fn checkpoints_are_few_and_never_overwrite_progress() {
    let dir = tmpdir("checkpoints");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let run = cpu_run(&["groups=1500", "per_group=2", "reference_rollouts=100", "calibration_rollouts=100"]);
    let run: Vec<&str> = run.iter().map(String::as_str).collect();
    let cp = p("c.json");
    let mut a = run.to_vec();
    a.extend(["--checkpoint", &cp, "--checkpoint-every", "1"]);
    let o = bin().args(&a).env("PSICERT_ABORT_AFTER_CHECKPOINT", "200").output().unwrap();
    assert!(o.status.success(), "more than 200 checkpoints: {}", String::from_utf8_lossy(&o.stderr));
    // An unfinished checkpoint (aborted after its 3rd) is not overwritten by a fresh run.
    let o = bin().args(&a).env("PSICERT_ABORT_AFTER_CHECKPOINT", "3").output().unwrap();
    assert!(!o.status.success());
    let kept = std::fs::read(&cp).unwrap();
    let o = psicert(&a);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.code() == Some(2) && err.contains("unfinished run") && err.contains("--resume"), "{err}");
    assert_eq!(std::fs::read(&cp).unwrap(), kept, "the checkpoint was touched");
    let mut r = run.to_vec();
    r.extend(["--resume", &cp]);
    ok(&psicert(&r));
    // A one-task job array: --shard 1/1 writes a state, and merge turns it into the certificate.
    let (part, whole, merged) = (p("part.json"), p("whole.json"), p("merged.json"));
    let mut s1 = run.to_vec();
    s1.extend(["--shard", "1/1", "--out", &part]);
    ok(&psicert(&s1));
    ok(&psicert(&["merge", &part, "--out", &merged]));
    let mut w = run.to_vec();
    w.extend(["--out", &whole]);
    ok(&psicert(&w));
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&merged).unwrap());
}

/// Waits until `path` holds a checkpoint, then kills the child with SIGKILL mid-run.
fn kill_at_checkpoint(mut child: std::process::Child, path: &std::path::Path, after: Duration) {
    let start = Instant::now();
    while !path.exists() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before its first checkpoint");
        assert!(start.elapsed() < Duration::from_secs(120));
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(after);
    child.kill().unwrap(); // SIGKILL on Unix: no chance to clean up
    child.wait().unwrap();
}

#[test]
fn resume_after_kill_equals_the_uninterrupted_run() {
    let dir = tmpdir("resume");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let (whole, cp, resumed) = (p("whole.json"), p("cp.json"), p("resumed.json"));
    let run: Vec<&str> =
        vec!["run", "--backend", "cpu", "-q", "--set", "groups=300", "--set", "reference_rollouts=400000"];
    let mut w = run.clone();
    w.extend(["--out", &whole]);
    ok(&psicert(&w));

    let mut a = run.clone();
    a.extend(["--checkpoint", &cp, "--checkpoint-every", "4000", "--out", &resumed]);
    kill_at_checkpoint(bin().args(&a).stdout(Stdio::null()).spawn().unwrap(), cp.as_ref(), Duration::ZERO);
    let st = psicert::run::read(cp.as_ref()).unwrap();
    assert!(!st.complete(), "killed too late to test anything");
    assert!(!std::path::Path::new(&resumed).exists());
    // Resume, and kill that one too, later on.
    let mut r = run.clone();
    r.extend(["--resume", &cp, "--checkpoint-every", "4000", "--out", &resumed]);
    let before = std::fs::read_to_string(&cp).unwrap();
    let child = bin().args(&r).stdout(Stdio::null()).spawn().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    kill_at_checkpoint(child, cp.as_ref(), Duration::from_millis(50));
    assert_ne!(std::fs::read_to_string(&cp).unwrap(), before, "the resumed run made no progress");
    ok(&psicert(&r));
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&resumed).unwrap(), "resumed certificate differs");

    // A checkpoint only resumes the run it belongs to.
    let mut bad = run.clone();
    bad.extend(["--set", "seed=2", "--resume", &cp, "--out", &resumed]);
    let o = psicert(&bad);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("config differs"));
}

/// deploy/slurm-array.sh, driven as Slurm would (one process per array task), merges to the
/// same certificate as the whole run.
#[test]
fn slurm_array_script_runs_shards_and_merges() {
    let dir = tmpdir("slurm");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/slurm-array.sh");
    let args = [
        "--backend",
        "cpu",
        "--set",
        "groups=7",
        "--set",
        "reference_rollouts=1000",
        "--set",
        "calibration_rollouts=100",
    ];
    let script_run = |mode: &str, task: Option<u32>, extra: &[(&str, &str)]| {
        let mut c = Command::new("bash");
        c.arg(script).arg(mode).args(args).env("PSICERT", env!("CARGO_BIN_EXE_psicert")).env("OUT_DIR", &*dir);
        if let Some(i) = task {
            c.env("SLURM_ARRAY_TASK_ID", i.to_string());
        }
        for (k, v) in extra {
            c.env(k, v);
        }
        c.output().unwrap()
    };
    // Without SHARDS, and with a 0-based task number, the errors say what to set.
    let o = script_run("run", Some(1), &[]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("set SHARDS=N"));
    let o = script_run("run", Some(0), &[("SHARDS", "3")]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--task 0: must be in 1..=3"));
    let o = script_run("merge", None, &[("SHARDS", "3")]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("shards 1/3 … 3/3"));
    for i in 1..=3 {
        ok(&script_run("run", Some(i), &[("SHARDS", "3")]));
    }
    ok(&script_run("merge", None, &[("SHARDS", "3")]));
    let whole = dir.join("whole.json");
    let mut a = vec!["run", "-q"];
    a.extend(args);
    a.extend(["--out", whole.to_str().unwrap()]);
    ok(&psicert(&a));
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(dir.join("certificate.json")).unwrap());
}

/// Shards run at different SIMD levels (a cluster of mixed CPUs) merge to the unsharded run's
/// certificate byte for byte: the level changes no bit, so the recorded adapter leaves it out.
#[test]
fn shards_at_different_simd_levels_merge_to_the_same_bytes() {
    let dir = tmpdir("simd");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let run = cpu_run(&["groups=6", "reference_rollouts=900", "calibration_rollouts=100"]);
    let run: Vec<&str> = run.iter().map(String::as_str).collect();
    let levels = ["portable", "avx2", "avx512"];
    let parts: Vec<String> = (1..=3).map(|i| p(&format!("part{i}.json"))).collect();
    for (i, part) in parts.iter().enumerate() {
        let shard = format!("{}/3", i + 1);
        let mut a = run.to_vec();
        a.extend(["--shard", &shard, "--out", part]);
        // A level the CPU lacks falls back to one it has, with a note: still a mix here.
        ok(&bin().args(&a).env("PSICERT_SIMD", levels[i]).output().unwrap());
    }
    let (merged, whole) = (p("merged.json"), p("whole.json"));
    ok(&psicert(&["merge", &parts[2], &parts[0], &parts[1], "--out", &merged]));
    let mut w = run.to_vec();
    w.extend(["--out", &whole]);
    ok(&psicert(&w));
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&merged).unwrap());
    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&merged).unwrap()).unwrap();
    assert_eq!(cert["adapter"], "CPU (rayon)");
}

#[test]
fn shards_of_different_backends_do_not_merge() {
    let dir = tmpdir("mixed");
    let (a, b) = (dir.join("a.json"), dir.join("b.json"));
    let base =
        ["run", "-q", "--set", "groups=4", "--set", "reference_rollouts=200", "--set", "calibration_rollouts=50"];
    let mut x = base.to_vec();
    x.extend(["--backend", "cpu", "--shard", "1/2", "--out", a.to_str().unwrap()]);
    ok(&psicert(&x));
    let mut y = base.to_vec();
    y.extend(["--backend", "reference", "--shard", "2/2", "--out", b.to_str().unwrap()]);
    ok(&psicert(&y));
    let o = psicert(&["merge", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("made by backend reference"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Runs `run` as shards 1..=n, one after another, into part1.json … partN.json (paths by `p`).
fn run_shards(run: &[&str], n: usize, p: &dyn Fn(&str) -> String) -> Vec<String> {
    let parts: Vec<String> = (1..=n).map(|i| p(&format!("part{i}.json"))).collect();
    for (i, part) in parts.iter().enumerate() {
        let shard = format!("{}/{n}", i + 1);
        let mut a = run.to_vec();
        a.extend(["--shard", &shard, "--out", part]);
        ok(&psicert(&a));
    }
    parts
}

/// Rewrites a state file with `edit` applied and a fresh digest, as a deliberate editor could.
fn edit_state(path: &str, edit: impl FnOnce(&mut serde_json::Value)) {
    let file: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut state = file["state"].clone();
    edit(&mut state);
    let st: psicert::run::RunState = serde_json::from_value(state).unwrap();
    std::fs::write(path, psicert::run::to_json(&st)).unwrap();
}

/// Checkpoints and shard parts carry a digest and are checked field by field: an altered or
/// inconsistent one is refused with its file and field named, exit status 2.
#[test]
fn altered_state_files_are_refused() {
    let dir = tmpdir("tamper");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let run: Vec<&str> =
        "run --backend cpu -q --set groups=40 --set reference_rollouts=2000 --set calibration_rollouts=100"
            .split(' ')
            .collect();
    let cp = p("a.ckpt");
    let mut a = run.clone();
    a.extend(["--checkpoint", &cp, "--checkpoint-every", "500"]);
    ok(&psicert(&a));
    let pristine = std::fs::read_to_string(&cp).unwrap();
    let resume = |extra: &[&str]| {
        let mut r = run.clone();
        r.extend(["--resume", cp.as_str()]);
        r.extend(extra);
        psicert(&r)
    };
    ok(&resume(&[]));

    // An edit by hand breaks the digest.
    let n = psicert::run::read(cp.as_ref()).unwrap().reference_events;
    std::fs::write(&cp, pristine.replace(&format!("\"reference_events\":{n}"), "\"reference_events\":1000000000"))
        .unwrap();
    let o = resume(&[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains(&cp) && err.contains("does not match its digest"), "{err}");

    // Consistent digests over inconsistent content: each edit is named by its field.
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|s| s["reference_events"] = 1_000_000_000.into()), "reference_events = 1000000000"),
        (Box::new(|s| s["rows"][3]["events"] = (s["rows"][3]["events"].as_u64().unwrap() + 1).into()), "rows[3].p_hat"),
        (Box::new(|s| s["rows"][3]["events"] = 51.into()), "rows[3].events = 51"),
        (
            Box::new(|s| {
                s["rows"].as_array_mut().unwrap().remove(7);
            }),
            "rows = 39",
        ),
        (
            Box::new(|s| {
                let r = s["rows"][2].clone();
                s["rows"].as_array_mut().unwrap().insert(2, r);
            }),
            "rows = 41",
        ),
        (Box::new(|s| s["counts"]["rollouts"] = 7.into()), "counts ="),
        (Box::new(|s| s["next_group"] = 400.into()), "next_group = 400: must be in 0..=40"),
        (Box::new(|s| s["normalizer_values"][0] = 1.5.into()), "normalizer_values"),
        (Box::new(|s| s["outcomes"]["histogram"][0]["groups"] = 1000.into()), "outcomes"),
        // Impossible numbers under a right digest: every invariant a true state has.
        (Box::new(|s| s["normalizer_values"][0] = (-1.0).into()), "normalizer_values"),
        (Box::new(|s| s["rows"][3]["z_min"] = 1.5.into()), "rows[3].z_min = 1.5"),
        (Box::new(|s| s["rows"][3]["plugin"] = 0.25.into()), "rows[3].plugin = 0.25"),
        (Box::new(|s| s["backend"] = "quantum".into()), "backend = quantum"),
        (Box::new(|s| s["counts"]["refined_f64"] = 3.into()), "no f64 re-simulation on an f64 backend"),
        (Box::new(|s| s["rows"][0]["counts"]["nonfinite"] = 1.into()), "must hold the rows' counts"),
        (Box::new(|s| s["shard"]["count"] = 1_000_000_000u64.into()), "at most 2000 shards"),
    ];
    for (edit, needle) in cases {
        std::fs::write(&cp, &pristine).unwrap();
        edit_state(&cp, edit);
        let o = resume(&[]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{needle}: {err}");
        assert!(err.contains(&cp) && err.contains(needle), "expected {needle:?}: {err}");
    }

    // The same checks on shard parts in merge.
    let parts = run_shards(&run, 2, &p);
    ok(&psicert(&["merge", &parts[0], &parts[1]]));
    // A part that claims a count of shards beyond the work is refused before anything is held
    // for it (u64::MAX once panicked, 10⁹ allocated 16 GB); a missing shard is named with all
    // the others missing.
    let huge = p("huge.json");
    std::fs::copy(&parts[0], &huge).unwrap();
    edit_state(&huge, |s| s["shard"]["count"] = u64::MAX.into());
    let o = psicert(&["merge", &huge, &parts[1]]);
    assert!(o.status.code() == Some(2) && String::from_utf8_lossy(&o.stderr).contains("at most 2000 shards"));
    let four = run_shards(&run, 4, &|f| p(&format!("four-{f}")));
    let o = psicert(&["merge", &four[2]]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("shards 1/4 … 2/4, 4/4 are missing"), "{err}");
    let o = psicert(&[
        "run",
        "--backend",
        "cpu",
        "-q",
        "--set",
        "groups=4",
        "--set",
        "reference_rollouts=10",
        "--shard",
        "1/11",
        "--out",
        &p("x.json"),
    ]);
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("at most 10 shards"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    edit_state(&parts[1], |s| s["rows"][0]["events"] = (s["rows"][0]["events"].as_u64().unwrap() + 1).into());
    let o = psicert(&["merge", &parts[0], &parts[1]]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.code() == Some(2) && err.contains(&parts[1]) && err.contains("rows[0].p_hat"), "{err}");
}

/// Past `GROUP_LIST_LIMIT` groups nothing grows with G: the certificate and the state keep the
/// outcome histogram, `--groups-csv` streams the rows, and shards still merge byte for byte.
#[test]
fn many_groups_keep_no_list() {
    let dir = tmpdir("manygroups");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let g = psicert::certificate::GROUP_LIST_LIMIT + 2000;
    let groups = format!("groups={g}");
    let sets = format!("run --backend cpu -q --set {groups} --set per_group=2 --set steps=2 --set reference_rollouts=3000 --set calibration_rollouts=100");
    let run: Vec<&str> = sets.split(' ').collect();
    let (whole, csv) = (p("whole.json"), p("groups.csv"));
    let mut a = run.clone();
    a.extend(["--out", &whole, "--groups-csv", &csv]);
    ok(&psicert(&a));
    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&whole).unwrap()).unwrap();
    assert_eq!(cert["groups_listed"], false);
    assert!(cert["groups"].as_array().unwrap().is_empty());
    let hist = cert["outcomes"].as_array().unwrap();
    assert_eq!(hist.iter().map(|o| o["groups"].as_u64().unwrap()).sum::<u64>(), g as u64);
    assert!(std::fs::metadata(&whole).unwrap().len() < 20_000);
    // The streamed rows agree with the histogram and the summary.
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<Vec<&str>> =
        text.lines().filter(|l| !l.starts_with('#')).skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), g);
    let events: u64 = rows.iter().map(|r| r[1].parse::<u64>().unwrap()).sum();
    let hist_events: u64 = hist.iter().map(|o| o["events"].as_u64().unwrap() * o["groups"].as_u64().unwrap()).sum();
    assert_eq!(events, hist_events);
    let mean_cp = rows.iter().map(|r| r[10].parse::<f64>().unwrap()).sum::<f64>() / g as f64;
    assert!((mean_cp - cert["summary"]["cp"].as_f64().unwrap()).abs() < 1e-12);
    // Shards of it merge to the same bytes; their states hold no rows.
    let parts = run_shards(&run, 3, &p);
    assert!(parts.iter().all(|part| std::fs::metadata(part).unwrap().len() < 20_000));
    let merged = p("merged.json");
    ok(&psicert(&["merge", &parts[2], &parts[0], &parts[1], "--out", &merged]));
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&merged).unwrap());
}

/// The deterministic crash beside the real one: `PSICERT_ABORT_AFTER_CHECKPOINT=3` aborts the
/// run right after its third checkpoint, at a known place; resumed, it gives the bytes of the
/// uninterrupted run.
#[test]
fn resume_after_an_abort_at_a_known_checkpoint() {
    let dir = tmpdir("abort");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let (whole, cp, resumed) = (p("whole.json"), p("cp.json"), p("resumed.json"));
    let run: Vec<&str> =
        "run --backend cpu -q --set groups=40 --set reference_rollouts=5000 --set calibration_rollouts=200"
            .split(' ')
            .collect();
    let mut w = run.clone();
    w.extend(["--out", &whole]);
    ok(&psicert(&w));
    // 1000 rollouts a checkpoint: groups 0–19, 20–39, then reference rollouts 0–999.
    let mut a = run.clone();
    a.extend(["--checkpoint", &cp, "--checkpoint-every", "1000", "--out", &resumed]);
    let o = bin().args(&a).env("PSICERT_ABORT_AFTER_CHECKPOINT", "3").output().unwrap();
    assert!(!o.status.success());
    assert!(!std::path::Path::new(&resumed).exists());
    let st = psicert::run::read(cp.as_ref()).unwrap();
    assert_eq!((st.next_group, st.next_reference), (40, 1000));
    let mut r = run.clone();
    r.extend(["--resume", &cp, "--checkpoint-every", "1000", "--out", &resumed]);
    ok(&psicert(&r));
    assert_eq!(std::fs::read(&whole).unwrap(), std::fs::read(&resumed).unwrap());
}

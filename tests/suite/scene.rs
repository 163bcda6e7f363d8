//! A scene of one's own (docs/design.md §13) through the command line: its TOML form round-trips,
//! every output records it, a bad entry is refused by name before any work, the gpu backend
//! runs it to the cpu backend's certificate, and a run, a replay and a certificate take the
//! barriers.

use crate::common::{adapter_listing, psicert, tmpdir};

const SCENE: &str = include_str!("../fixtures/scene.toml");

/// The cpu backend on a small run of the scene at CFG.
const SMALL: &str = "--config CFG --backend cpu -q --set groups=4 --set reference_rollouts=400";

/// The arguments of a command line (no spaces inside one), the config file for CFG.
fn words<'a>(line: &'a str, cfg: &'a str) -> Vec<&'a str> {
    line.split_whitespace().map(|w| if w == "CFG" { cfg } else { w }).collect()
}

fn write(dir: &std::path::Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

#[test]
fn a_scene_runs_and_is_recorded() {
    let dir = tmpdir("scene");
    let cfg = write(&dir, "scene.toml", SCENE);
    // `psicert config` writes the scene as a config file that reads back to itself.
    let toml = String::from_utf8(psicert(&["config", "--config", &cfg]).stdout).unwrap();
    for part in ["init = \"listed\"", "jitter = 0.2", "[arena]", "[[agent]]", "radius = 0.7", "[[obstacle]]"] {
        assert!(toml.contains(part), "{part} missing:\n{toml}");
    }
    let again = write(&dir, "again.toml", &toml);
    assert_eq!(String::from_utf8(psicert(&["config", "--config", &again]).stdout).unwrap(), toml);
    let (out, csv) = (dir.join("c.json"), dir.join("r.csv"));
    let (o, c) = (out.to_str().unwrap(), csv.to_str().unwrap());
    let run = psicert(&words(&format!("run {SMALL} --out {o} --rollouts-csv {c}"), &cfg));
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(cert["config"]["obstacle"][0]["radius"], 0.8);
    assert_eq!(cert["config"]["agent"][1]["radius"], 0.7);
    assert_eq!(cert["config"]["arena"]["y"], serde_json::json!([-3.0, 3.0]));
    // Per barrier: 3 pairs, 3 agent–obstacle, 3 × 2 axes × 2 walls; then the clearance.
    let text = std::fs::read_to_string(&csv).unwrap();
    let header = text.lines().find(|l| l.starts_with("rollout,")).unwrap();
    for col in ["hmin_0_1", "hmin_2_o1", "hmax_1_y_hi", "min_clearance"] {
        assert!(header.contains(col), "{col} missing: {header}");
    }
    assert_eq!(header.split(',').filter(|c| c.starts_with("hmin_")).count(), 3 + 3 + 12);
    let table = String::from_utf8(run.stdout.clone()).unwrap();
    assert!(table.contains("scene: 18 barriers (3 pairs, 1 obstacle(s), walls on x, y)"), "{table}");
    let replay = psicert(&["replay", "--config", &cfg, "--rollout", "7"]);
    let r = String::from_utf8(replay.stdout).unwrap();
    assert!(replay.status.success() && r.contains("h̃_0-o1") && r.contains("collision (a barrier's h < 0)"), "{r}");
}

#[test]
fn bad_scenes_are_refused_by_entry() {
    let dir = tmpdir("scene-bad");
    let cases = [
        ("start = [0.0, -2.5]", "start = [0.3, 0.2]", "agent 3's start = [0.3, 0.2]: must be outside obstacle 1"),
        ("x = [-4.0, 4.0]", "x = [4.0, -4.0]", "arena.x = [4, -4]: must be [lo, hi] with lo < hi"),
        ("start = [-3.0, 0.0]", "start = [-3.9, 0.0]", "agent 1's start = [-3.9, 0]: must be inside the arena"),
        ("start = [-3.0, 0.0]", "start = [-3.0, 0.0, 1.0]", "agent 1's start = 3 coordinates: must be 2"),
        ("agents = 3", "agents = 4", "agent = 3 entries: must be 4 entries"),
        ("radius = 0.8", "radius = -1", "obstacle 1's radius = -1: must be > 0"),
        ("[arena]", "[arena]\nz = [0.0, 1.0]", "arena.z"),
        ("goal = [3.0, 0.0]", "goal = [3.0, 0.0]\nspeed = 2", "unknown key `agent 1.speed`"),
        ("start = [0.0, -2.5]", "start = [2.5, 0.3]", "at least 1.2 from agent 2's start"),
    ];
    for (from, to, needle) in cases {
        let cfg = write(&dir, "bad.toml", &SCENE.replacen(from, to, 1));
        let out = dir.join("never.json");
        let o = psicert(&["run", "--config", &cfg, "--backend", "cpu", "-q", "--out", out.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle), "{to}: {err}");
        assert!(!out.exists(), "{to}: an output was written");
    }
    let set = psicert(&["run", "--set", "obstacle=3", "-q"]);
    assert!(
        String::from_utf8_lossy(&set.stderr).contains("obstacle = 3: expected a table of a config file ([[obstacle]])")
    );
    let huge = write(&dir, "huge.toml", &SCENE.replacen("radius = 0.8", "radius = 1e300", 1));
    let o = psicert(&["run", "--config", &huge, "-q"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("obstacle 1's radius = 1e300: must be > 0, at most 1e18"));
}

/// The scene on the gpu backend (the general kernel with its barriers, f32, the band re-run in
/// f64) gives the cpu backend's events and bounds; a scene beyond f32 is refused by its entry.
#[test]
fn a_scene_runs_on_the_gpu_backend() {
    if adapter_listing(&[]).is_none() {
        return;
    }
    let dir = tmpdir("scene-gpu");
    let cfg = write(&dir, "scene.toml", SCENE);
    let json = |backend: &str| {
        let out = dir.join(format!("{backend}.json"));
        let line = format!("run {SMALL} --out {}", out.to_str().unwrap())
            .replace("--backend cpu", &format!("--backend {backend}"));
        let o = psicert(&words(&line, &cfg));
        assert!(o.status.success(), "{backend}: {}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(&out).unwrap()).unwrap()
    };
    let (cpu, gpu) = (json("cpu"), json("gpu"));
    assert_eq!(gpu["backend"], "gpu");
    // The labels are f64's (the band re-run); the scores Z_p of the rest are f32's.
    for key in ["p_hat", "cp", "p_ref", "p_ref_interval"] {
        assert_eq!(cpu["summary"][key], gpu["summary"][key], "{key}");
    }
    assert_eq!(cpu["reference"]["events"], gpu["reference"]["events"]);
    assert_eq!(cpu["outcomes"], gpu["outcomes"]);
    let events =
        |v: &serde_json::Value| v["groups"].as_array().unwrap().iter().map(|g| g["events"].clone()).collect::<Vec<_>>();
    assert_eq!(events(&cpu), events(&gpu));
    let far = write(&dir, "far.toml", &SCENE.replacen("x = [-4.0, 4.0]", "x = [-4e15, 4e15]", 1));
    let o = psicert(&["run", "--config", &far, "--backend", "gpu", "--set", "class_k=cubic", "-q"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("arena.x") && err.contains("f32"), "{err}");
}

/// A scene's run split into shards, or stopped and resumed, gives the whole run's certificate
/// byte for byte (its state files carry the scene); a sweep takes a scene key as an axis.
#[test]
fn scene_shards_merge_and_resume_to_the_whole_run() {
    let dir = tmpdir("scene-shards");
    let cfg = write(&dir, "scene.toml", SCENE);
    let p = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let base = ["--config", &cfg, "--backend", "cpu", "-q", "--set", "groups=6", "--set", "reference_rollouts=600"];
    let run = |extra: &[&str]| {
        let mut a = vec!["run"];
        a.extend(base);
        a.extend(extra);
        psicert(&a)
    };
    assert!(run(&["--out", &p("whole.json")]).status.success());
    assert!(run(&["--shard", "1/2", "--out", &p("p1.json")]).status.success());
    assert!(run(&["--shard", "2/2", "--out", &p("p2.json")]).status.success());
    assert!(psicert(&["merge", &p("p2.json"), &p("p1.json"), "--out", &p("merged.json")]).status.success());
    let read = |n: &str| std::fs::read(dir.join(n)).unwrap();
    assert_eq!(read("whole.json"), read("merged.json"));
    let mut crash = crate::common::bin();
    crash.env("PSICERT_ABORT_AFTER_CHECKPOINT", "1").arg("run").args(base);
    crash.args(["--checkpoint", &p("ck.json"), "--checkpoint-every", "100", "--out", &p("r.json")]);
    assert!(!crash.output().unwrap().status.success());
    assert!(run(&["--resume", &p("ck.json"), "--out", &p("r.json")]).status.success());
    assert_eq!(read("whole.json"), read("r.json"));
    let grid = format!("sweep {SMALL} --grid jitter=0.1,0.3 --grid class_k=linear,cubic --out-dir {}", p("sweep"));
    let sweep = psicert(&words(&grid, &cfg));
    assert!(sweep.status.success(), "{}", String::from_utf8_lossy(&sweep.stderr));
    let csv = std::fs::read_to_string(dir.join("sweep/sweep.csv")).unwrap();
    assert_eq!(csv.lines().filter(|l| !l.starts_with('#')).count(), 1 + 4, "{csv}");
}

/// A scenario with no scene is the paper model, byte for byte: the run JSON, rollouts CSV,
/// trace and table of the crossing preset at N = 3 and of the swarm at N = 8 equal the files in
/// tests/fixtures/paper-model, written by psicert before scenes existed (regenerate them with
/// the same commands when the version or a number deliberately changes).
#[test]
fn the_paper_model_is_unchanged_by_scenes() {
    let dir = tmpdir("paper-model");
    let fixture = |n: &str| {
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/paper-model/").to_string() + n).unwrap()
    };
    let p = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let crossing = psicert(&[
        "run",
        "--preset",
        "crossing",
        "--set",
        "agents=3",
        "--set",
        "groups=2",
        "--set",
        "per_group=8",
        "--set",
        "reference_rollouts=32",
        "--set",
        "calibration_rollouts=16",
        "--backend",
        "cpu",
        "-q",
        "--out",
        &p("crossing3.json"),
        "--rollouts-csv",
        &p("crossing3.csv"),
        "--trace",
        "1",
        &p("crossing3-trace.csv"),
    ]);
    assert_eq!(crossing.stdout, fixture("crossing3.txt"));
    let swarm = psicert(&[
        "run",
        "--preset",
        "swarm",
        "--set",
        "agents=8",
        "--set",
        "groups=2",
        "--set",
        "per_group=4",
        "--set",
        "reference_rollouts=8",
        "--set",
        "calibration_rollouts=8",
        "--backend",
        "cpu",
        "-q",
        "--out",
        &p("swarm8.json"),
        "--rollouts-csv",
        &p("swarm8.csv"),
    ]);
    assert_eq!(swarm.stdout, fixture("swarm8.txt"));
    for f in ["crossing3.json", "crossing3.csv", "crossing3-trace.csv", "swarm8.json", "swarm8.csv"] {
        assert!(std::fs::read(dir.join(f)).unwrap() == fixture(f), "{f} differs from the paper model's");
    }
}

//! A scene of one's own (docs/design.md §13) through the command line: its TOML form round-trips,
//! every output records it, a bad entry is refused by name before any work, the gpu backend
//! refuses a scene, and a run, a replay and a certificate take the barriers.

use crate::common::{psicert, tmpdir};

const SCENE: &str = include_str!("../fixtures/scene.toml");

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
    let run = psicert(&[
        "run",
        "--config",
        &cfg,
        "--backend",
        "cpu",
        "-q",
        "--set",
        "groups=4",
        "--set",
        "reference_rollouts=400",
        "--out",
        out.to_str().unwrap(),
        "--rollouts-csv",
        csv.to_str().unwrap(),
    ]);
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
    let cfg = write(&dir, "scene.toml", SCENE);
    let gpu = psicert(&["run", "--config", &cfg, "--backend", "gpu", "-q"]);
    let err = String::from_utf8_lossy(&gpu.stderr);
    assert!(
        !gpu.status.success() && (err.contains("paper model's pairs only") || err.contains("no wgpu adapter")),
        "{err}"
    );
}

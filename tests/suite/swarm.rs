//! Swarms end to end (N > 3, the dual QP on the cpu backend): `--backend auto` takes the fast
//! backend, and every output grows with M = N(N−1)/2 — the CSV's pair columns, the JSON, the
//! trace and its plot, replay, shard/merge, checkpoints and certify.

use crate::common::*;

const N: usize = 8;
const M: usize = N * (N - 1) / 2;
/// A small swarm run: 4 groups × 10, 20 steps.
const SWARM: [&str; 16] = [
    "--preset",
    "swarm",
    "-q",
    "--set",
    "groups=4",
    "--set",
    "per_group=10",
    "--set",
    "reference_rollouts=200",
    "--set",
    "calibration_rollouts=100",
    "--set",
    "steps=20",
    "--set",
    "w_bar=0.05",
    "--threads=2",
];

fn args<'a>(command: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![command];
    a.extend(SWARM);
    a.extend(extra);
    a
}

#[test]
fn swarm_outputs_grow_with_the_pairs() {
    let dir = tmpdir("swarm");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let (json, csv, trace, cp) = (p("cert.json"), p("r.csv"), p("t.csv"), p("cp.json"));

    // auto takes the cpu backend for N = 8, and says so.
    let mut a = args("run", &["--out", &json, "--rollouts-csv", &csv, "--trace", "2", &trace]);
    a.retain(|x| *x != "-q");
    let o = psicert(&a);
    ok(&o);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--backend auto: cpu backend"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(cert["backend"], "cpu");
    assert_eq!(cert["config"]["agents"], N);
    assert_eq!(cert["normalizer_values"].as_array().unwrap().len(), M);
    assert_eq!(cert["counts"]["solver_failures"], 0);
    assert_eq!(cert["counts"]["init_failed"], 0);

    // The CSV: hmin and hmax of every pair, in pair order.
    let rows = std::fs::read_to_string(&csv).unwrap();
    let mut lines = rows.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let pairs: Vec<String> = (0..N).flat_map(|i| (i + 1..N).map(move |j| format!("{i}_{j}"))).collect();
    let want: Vec<String> = ["rollout", "group"]
        .into_iter()
        .map(String::from)
        .chain(pairs.iter().flat_map(|ij| [format!("hmin_{ij}"), format!("hmax_{ij}")]))
        .chain(
            ["min_distance", "violated", "collided", "solver_failures", "nonfinite", "init_failed", "z"]
                .map(String::from),
        )
        .collect();
    assert_eq!(header, want);
    let body: Vec<&str> = lines.collect();
    assert_eq!(body.len(), 40);
    assert!(body.iter().all(|l| l.split(',').count() == want.len()));

    // The trace: N agents × (K + 1) steps per rollout, and its plot.
    let tr = std::fs::read_to_string(&trace).unwrap();
    let tl: Vec<&str> = tr.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(tl.len(), 1 + 2 * 21 * N);
    let png = p("t.png");
    ok(&psicert(&["plot-trace", &trace, "--out", &png]));
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));

    // replay reproduces a rollout's row: its min distance, to the digits printed.
    let row5: Vec<&str> = body[5].split(',').collect();
    let mut a = args("replay", &["--rollout", "5"]);
    a.retain(|x| *x != "-q" && *x != "--threads=2");
    let o = psicert(&a);
    ok(&o);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains(&format!("h̃_{}-{}", N - 2, N - 1)), "replay lacks the last pair:\n{text}");
    let min_distance: f64 = row5[2 + 2 * M].parse().unwrap();
    assert!(text.contains(&format!("{min_distance:.5}")), "replay lacks min distance {min_distance:.5}:\n{text}");

    // Shards merge to the whole run, byte for byte; so does a checkpointed run, and a resume
    // from a checkpoint taken part way.
    let parts = [p("s1.json"), p("s2.json")];
    for (i, part) in parts.iter().enumerate() {
        let shard = format!("{}/2", i + 1);
        ok(&psicert(&args("run", &["--shard", &shard, "--out", part])));
    }
    let merged = p("merged.json");
    ok(&psicert(&["merge", &parts[0], &parts[1], "--out", &merged]));
    assert_eq!(std::fs::read(&json).unwrap(), std::fs::read(&merged).unwrap(), "merged swarm certificate differs");
    let (checkpointed, resumed) = (p("checkpointed.json"), p("resumed.json"));
    let o = bin()
        .args(args("run", &["--checkpoint", &cp, "--checkpoint-every", "20", "--out", &checkpointed]))
        .env("PSICERT_ABORT_AFTER_CHECKPOINT", "2")
        .output()
        .unwrap();
    assert!(
        !o.status.success() && !std::path::Path::new(&checkpointed).exists(),
        "the run was to stop at its 2nd checkpoint"
    );
    ok(&psicert(&args("run", &["--resume", &cp, "--out", &resumed])));
    assert_eq!(std::fs::read(&json).unwrap(), std::fs::read(&resumed).unwrap(), "resumed swarm certificate differs");

    // certify: the sequential procedure on the swarm.
    let out = p("certify.json");
    let o = psicert(&args(
        "certify",
        &["--set", "event=collision", "--target", "0.2", "--delta", "0.01", "--max-rollouts", "4000", "--out", &out],
    ));
    ok(&o);
    let c: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(c["backend"], "cpu");
    assert_eq!(c["config"]["agents"], N);
}

/// The swarm preset's geometry follows the agents asked for, unless set itself.
#[test]
fn swarm_preset_follows_the_agents() {
    let config = |extra: &[&str]| {
        let mut a = vec!["config", "--preset", "swarm"];
        a.extend(extra);
        let o = psicert(&a);
        ok(&o);
        let t: toml::Table = String::from_utf8(o.stdout).unwrap().parse().unwrap();
        (t["agents"].as_integer().unwrap(), t["radius"].as_float().unwrap(), t["v_max"].as_float().unwrap())
    };
    let (n8, r8, v8) = config(&[]);
    assert_eq!(n8, 8);
    let (_, r32, v32) = config(&["--set", "agents=32"]);
    assert!(r32 > 10.0 * r8 && v32 > 10.0 * v8, "R = {r8} → {r32}");
    assert!((r32 - psicert::scenario::swarm_radius(32, 2, 1.0)).abs() < 1e-12);
    let (_, r, v) = config(&["--set", "agents=32", "--set", "radius=7.5"]);
    assert_eq!(r, 7.5);
    assert_eq!(v, v32, "v_max follows the preset's radius, not the one set");
    let (_, _, v) = config(&["--set", "agents=32", "--set", "steps=100"]);
    assert!((v - v32 / 2.0).abs() < 1e-9, "v_max = 2.5 R / (K Δt)");
}

/// The gpu backend runs a swarm end to end on any adapter (lavapipe in CI), in dispatches of the
/// default length and of one step: the certificate records the backend (and a length other
/// than the default with the adapter), the two runs give the same certificate, the rollout CSV
/// has the cpu's columns and rows, and the replay check against the f64 reference finds no
/// label that differs.
#[test]
fn swarm_runs_on_the_gpu_backend() {
    if adapter_listing(&[]).is_none() {
        return;
    }
    let dir = tmpdir("swarm-gpu");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let small = ["--set", "reference_rollouts=40", "--set", "calibration_rollouts=20", "--set", "agents=5"];
    let mut runs = Vec::new();
    for (name, backend, steps) in [("gpu", "gpu", "64"), ("one", "gpu", "1"), ("cpu", "cpu", "64")] {
        let (json, csv) = (p(&format!("{name}.json")), p(&format!("{name}.csv")));
        let mut extra = vec!["--backend", backend, "--gpu-steps", steps, "--out", &json, "--rollouts-csv", &csv];
        extra.extend(small);
        ok(&psicert(&args("run", &extra)));
        let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        runs.push((cert, std::fs::read_to_string(&csv).unwrap()));
    }
    let (cpu, cpu_csv) = &runs[2];
    let body = |s: &str| s.lines().filter(|l| !l.starts_with('#')).map(String::from).collect::<Vec<_>>();
    for (gpu, gpu_csv) in &runs[..2] {
        assert_eq!(gpu["backend"], "gpu");
        assert_eq!(gpu["normalizer_values"].as_array().unwrap().len(), 10);
        assert_eq!(gpu["replay_check"]["disagreements"], 0, "{}", gpu["replay_check"]);
        let (g, c) = (body(gpu_csv), body(cpu_csv));
        assert_eq!(g[0], c[0], "CSV header");
        assert_eq!(g.len(), c.len());
        assert_eq!(gpu["counts"]["init_failed"], cpu["counts"]["init_failed"]);
    }
    for key in ["summary", "counts", "groups", "normalizer_values"] {
        assert_eq!(runs[0].0[key], runs[1].0[key], "{key}: one step a dispatch changed it");
    }
    assert_eq!(body(&runs[0].1), body(&runs[1].1), "rollouts CSV");
    let adapter = |k: usize| runs[k].0["adapter"].as_str().unwrap().to_string();
    assert!(!adapter(0).contains("steps a dispatch"), "{}", adapter(0));
    assert!(adapter(1).ends_with("; steps a dispatch: 1"), "{}", adapter(1));
}

/// A gpu run says how many of its rollouts it handed to the cpu backend in f64 (here: rollouts
/// in a dispatch the driver cut short, a horizon of 40 000 steps in one dispatch, which a
/// software adapter cuts): the report, the certificate's counts and the groups CSV agree. A
/// dispatch length out of range is refused, naming the flag and the range.
#[test]
fn gpu_run_reports_the_rollouts_handed_to_the_cpu() {
    let Some(listing) = adapter_listing(&[]) else { return };
    let sets = [
        "agents=2",
        "steps=40000",
        "dt=0.001",
        "groups=2",
        "per_group=8",
        "reference_rollouts=16",
        "calibration_rollouts=8",
    ];
    let dir = tmpdir("swarm-cut");
    let json = dir.join("run.json").to_str().unwrap().to_string();
    let groups = dir.join("groups.csv").to_str().unwrap().to_string();
    let mut a = vec![
        "run",
        "--preset",
        "crossing",
        "--backend",
        "gpu",
        "--replay-check",
        "off",
        "--gpu-steps",
        "40001",
        "--out",
        &json,
        "--groups-csv",
        &groups,
    ];
    for s in &sets {
        a.extend(["--set", s]);
    }
    let o = psicert(&a);
    ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let counted = cert["counts"]["rerun_f64"].as_u64().unwrap();
    let software = listing.lines().next().is_some_and(|l| l.contains("Cpu"));
    if software {
        assert!(counted >= 1, "a software adapter ran 40 000 steps in one dispatch uncut: {}", cert["counts"]);
    }
    if counted > 0 {
        let line = err.lines().find(|l| l.contains("were run on the cpu backend in f64"));
        let l = line.unwrap_or_else(|| panic!("no report of the handed-back rollouts:\n{err}"));
        let handed: u64 = l.trim_start_matches("psicert: ").split(' ').next().unwrap().parse().unwrap();
        assert_eq!(counted, handed, "{}", cert["counts"]);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(text.contains(&format!("f32 rollouts run again in f64 {handed}")), "{text}");
    }
    // The groups CSV counts them per group (the certificate's totals hold the calibration
    // batch too).
    let rows = std::fs::read_to_string(&groups).unwrap();
    let lines: Vec<&str> = rows.lines().filter(|l| !l.starts_with('#')).collect();
    assert!(lines[0].ends_with(",rerun_f64"), "{}", lines[0]);
    let in_groups: u64 = lines[1..].iter().map(|l| l.rsplit(',').next().unwrap().parse::<u64>().unwrap()).sum();
    assert!(in_groups <= counted, "{rows}");
    assert!(cert["adapter"].as_str().unwrap().ends_with("; steps a dispatch: 40001"), "{}", cert["adapter"]);
    for bad in ["0", "1000002"] {
        let o = psicert(&["run", "--preset", "swarm", "--backend", "gpu", "--gpu-steps", bad]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains("--gpu-steps") && err.contains("1000001"), "{err}");
    }
}

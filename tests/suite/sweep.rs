//! `psicert sweep` end to end: its files, the [sweep] table, errors before any work, shards
//! merged and a killed sweep resumed to the same bytes.

use crate::common::*;

/// A small sweep of the crossing preset: 4 groups of 50, 1 000 reference rollouts.
const BASE: [&str; 11] = [
    "sweep",
    "--preset",
    "crossing",
    "-q",
    "--set",
    "groups=4",
    "--set",
    "reference_rollouts=1000",
    "--set",
    "calibration_rollouts=500",
    "--threads=2",
];

fn sweep(extra: &[&str]) -> std::process::Output {
    let mut a = BASE.to_vec();
    a.extend(extra);
    psicert(&a)
}

fn read(dir: &std::path::Path, f: &str) -> Vec<u8> {
    std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()))
}

#[test]
fn sweep_writes_its_files_and_merges_and_resumes_to_the_same_bytes() {
    let dir = tmpdir("sweep");
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let whole = d("whole");
    let grid = ["--grid", "w_bar=0.05,0.2", "--grid", "psi=0.5,3", "--target", "0.05"];
    let o = sweep(&[&grid[..], &["--out-dir", &whole]].concat());
    ok(&o);
    let whole = std::path::Path::new(&whole);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("grid: w_bar = 0.05, 0.2; psi = 0.5, 3"), "{text}");

    // The CSV: provenance, then one row per point, the first axis slowest.
    let csv = String::from_utf8(read(whole, "sweep.csv")).unwrap();
    assert!(csv.starts_with("# psicert "), "{csv}");
    let rows: Vec<Vec<&str>> = csv.lines().filter(|l| !l.starts_with('#')).map(|l| l.split(',').collect()).collect();
    assert_eq!(&rows[0][..4], ["w_bar", "psi", "p_hat", "eps_b"]);
    assert_eq!(rows[0].last().copied(), Some("certified_below_0.05"));
    let points: Vec<(&str, &str)> = rows[1..].iter().map(|r| (r[0], r[1])).collect();
    assert_eq!(points, [("0.05", "0.5"), ("0.05", "3"), ("0.2", "0.5"), ("0.2", "3")]);
    // The base point's paired difference is 0; every interval holds its difference.
    let col = |name: &str| rows[0].iter().position(|c| *c == name).unwrap();
    for r in &rows[1..] {
        let (d, lo, hi): (f64, f64, f64) =
            (r[col("diff")].parse().unwrap(), r[col("diff_lo")].parse().unwrap(), r[col("diff_hi")].parse().unwrap());
        assert!(lo <= d && d <= hi, "{r:?}");
    }
    assert_eq!(rows[1][col("diff")], "0");

    // The JSON holds every certificate; the figure is a PNG with the provenance in it.
    let json: serde_json::Value = serde_json::from_slice(&read(whole, "sweep.json")).unwrap();
    assert_eq!(json["points"].as_array().unwrap().len(), 4);
    assert_eq!(json["points"][3]["certificate"]["config"]["psi"], 3.0);
    assert_eq!(json["points"][3]["certificate"]["config"]["w_bar"], 0.2);
    assert_eq!(json["grid"][1]["key"], "psi");
    let png = read(whole, "sweep.png");
    assert!(png.starts_with(b"\x89PNG") && png.windows(8).any(|w| w == b"psicert "));
    assert!(String::from_utf8(read(whole, "sweep.md")).unwrap().contains("| w_bar | psi |"));

    // Three shards merged in any order: the same four files, byte for byte.
    let parts = [d("p1.json"), d("p2.json"), d("p3.json")];
    for (i, part) in parts.iter().enumerate() {
        ok(&sweep(&[&grid[..4], &["--shard", &format!("{}/3", i + 1), "--out", part]].concat()));
    }
    let merged = d("merged");
    ok(&psicert(&["merge", &parts[2], &parts[0], &parts[1], "--out-dir", &merged, "--target", "0.05"]));
    for f in ["sweep.csv", "sweep.md", "sweep.json", "sweep.png"] {
        assert!(read(whole, f) == read(std::path::Path::new(&merged), f), "merged {f} differs");
    }
    // A missing shard is refused.
    let o = psicert(&["merge", &parts[0], &parts[1], "--out-dir", &d("short")]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("shard 3/3 of the sweep is missing"));

    // Killed after its 3rd checkpoint, then resumed: the same files.
    let (cp, killed, resumed) = (d("cp.json"), d("killed"), d("resumed"));
    let mut a = BASE.to_vec();
    a.extend(&grid);
    a.extend(["--checkpoint", &cp, "--checkpoint-every", "100", "--out-dir", &killed]);
    let o = bin().args(&a).env("PSICERT_ABORT_AFTER_CHECKPOINT", "3").output().unwrap();
    assert!(!o.status.success() && !std::path::Path::new(&killed).join("sweep.csv").exists());
    ok(&sweep(&[&grid[..], &["--resume", &cp, "--out-dir", &resumed]].concat()));
    for f in ["sweep.csv", "sweep.json", "sweep.png"] {
        assert!(read(whole, f) == read(std::path::Path::new(&resumed), f), "resumed {f} differs");
    }
    // A checkpoint of another grid is refused, naming what differs.
    let o = sweep(&["--grid", "w_bar=0.05,0.3", "--grid", "psi=0.5,3", "--resume", &cp, "--out-dir", &d("other")]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("the grid or a fixed key differs"));
}

/// Axes from a [sweep] table of arrays in the config, beside --grid ones.
#[test]
fn a_sweep_table_in_the_config_adds_axes() {
    let dir = tmpdir("sweep-table");
    let config = dir.join("c.toml");
    std::fs::write(&config, "w_bar = 0.1\n[sweep]\nnominal = [\"goal\", \"zero\"]\n").unwrap();
    let out = dir.join("out");
    let o = sweep(&["--config", config.to_str().unwrap(), "--grid", "psi=1,2", "--out-dir", out.to_str().unwrap()]);
    ok(&o);
    let json: serde_json::Value = serde_json::from_slice(&read(&out, "sweep.json")).unwrap();
    let values: Vec<String> = json["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| format!("{} {}", p["values"][0][1].as_str().unwrap(), p["values"][1][1].as_str().unwrap()))
        .collect();
    assert_eq!(values, ["goal 1", "goal 2", "zero 1", "zero 2"]);
    assert_eq!(json["points"][2]["certificate"]["config"]["nominal"], "zero");
    assert_eq!(json["points"][2]["certificate"]["config"]["w_bar"], 0.1);
    // `run` does not take a config with a [sweep] table.
    let o = psicert(&["run", "--config", config.to_str().unwrap()]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("read by `psicert sweep` only"));
}

/// Every bad grid is refused before any work, with the key (and the value) named, and leaves
/// no folder behind.
#[test]
fn bad_grids_fail_before_any_work() {
    let dir = tmpdir("sweep-bad");
    let out = dir.join("never");
    let cases: [(&[&str], &str); 10] = [
        (&["--grid", "psi=1,2", "--shard", "1/2", "--out", "p.json", "--target", "0.1"], "give it to `psicert merge"),
        (&["--grid", "wbar=0,1"], "unknown key `wbar`"),
        (&["--grid", "w_bar=0,-0.1"], "w_bar = -0.1"),
        (&["--grid", "psi=1,2", "--grid", "psi=3"], "psi is given twice"),
        (&["--grid", "psi=1,2", "--set", "psi=3"], "psi is given twice"),
        (&["--grid", "psi="], "expected KEY=V1,V2"),
        (&["--grid", "seed=1,2"], "seed cannot be an axis"),
        (&["--grid", "per_group=10,20"], "per_group cannot be an axis"),
        (&[], "at least one axis"),
        (&["--grid", "alpha=1,20"], "alpha = 20"),
    ];
    for (extra, wanted) in cases {
        let o = sweep(&[extra, &["--out-dir", out.to_str().unwrap()]].concat());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(wanted), "{extra:?}: {err}");
        assert!(!out.exists(), "{extra:?} left {}", out.display());
    }
}

/// `--target EPS --delta D`: each point's decision is what `psicert certify` gives there alone.
#[test]
fn sequential_sweep_is_certify_at_each_point() {
    let dir = tmpdir("sweep-seq");
    let out = dir.join("out");
    let seq = ["--target", "0.01", "--delta", "0.01", "--max-rollouts", "30000"];
    let o =
        sweep(&[&["--grid", "psi=0.5,3", "--set", "w_bar=0.1", "--out-dir", out.to_str().unwrap()], &seq[..]].concat());
    ok(&o);
    let json: serde_json::Value = serde_json::from_slice(&read(&out, "sweep.json")).unwrap();
    let csv = String::from_utf8(read(&out, "sweep.csv")).unwrap();
    assert!(csv.contains("decision,rollouts,events,lower,upper"), "{csv}");
    for (k, psi) in ["0.5", "3"].iter().enumerate() {
        let alone = dir.join(format!("alone{k}.json"));
        let mut a: Vec<&str> = BASE.to_vec();
        a[0] = "certify";
        let set = format!("psi={psi}");
        a.extend(["--set", "w_bar=0.1", "--set", &set, "--out", alone.to_str().unwrap()]);
        a.extend(seq);
        ok(&psicert(&a));
        let c: serde_json::Value = serde_json::from_slice(&std::fs::read(&alone).unwrap()).unwrap();
        assert_eq!(json["points"][k]["sequential"], c["sequential"], "psi = {psi}");
        assert_eq!(json["points"][k]["counts"], c["counts"], "psi = {psi}");
    }
    // The sequential mode runs whole: no shards or checkpoints.
    let o = sweep(&[&["--grid", "psi=0.5,3", "--shard", "1/2", "--out", "x.json"], &seq[..]].concat());
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("not with the sequential mode"));
}

/// A sweep state with a right digest but impossible numbers is refused, field by field: the
/// base point's event bits against its events, discordant counts beyond what the rates allow,
/// a point relabelled on the grid, a state with no point begun but bits set; and a grid whose
/// point count overflows is refused before it is enumerated.
#[test]
fn altered_sweep_states_are_refused() {
    let dir = tmpdir("sweep-tamper");
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let grid = ["--grid", "psi=0.5,3"];
    let parts = [d("p1.json"), d("p2.json")];
    for (i, part) in parts.iter().enumerate() {
        ok(&sweep(&[&grid[..], &["--shard", &format!("{}/2", i + 1), "--out", part]].concat()));
    }
    let pristine = std::fs::read_to_string(&parts[1]).unwrap();
    let edit = |edit: &dyn Fn(&mut serde_json::Value)| {
        let file: serde_json::Value = serde_json::from_str(&pristine).unwrap();
        let mut state = file["state"].clone();
        edit(&mut state);
        let st: psicert::sweep::SweepState = serde_json::from_value(state).unwrap();
        std::fs::write(&parts[1], st.to_json()).unwrap();
    };
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|s| s["base_events"][0] = (s["base_events"][0].as_u64().unwrap() ^ 1).into()), "base_events"),
        (Box::new(|s| s["paired"][1]["point_only"] = 1_000_000_000_000_000u64.into()), "paired"),
        (
            Box::new(|s| s["paired"][1]["base_only"] = (s["paired"][1]["base_only"].as_u64().unwrap() + 1).into()),
            "paired",
        ),
        (
            Box::new(|s| {
                let v = s["axes"][0]["values"].as_array_mut().unwrap();
                v.swap(0, 1);
            }),
            "its place in the grid",
        ),
        (
            Box::new(|s| {
                s["points"] = serde_json::json!([]);
                s["paired"] = serde_json::json!([]);
            }),
            "base_events",
        ),
        (
            Box::new(|s| {
                s["points"] = serde_json::json!([]);
                s["paired"] = serde_json::json!([]);
                s["base_events"] = serde_json::json!([]);
            }),
            "unfinished",
        ),
        (Box::new(|s| s["shard"]["count"] = u64::MAX.into()), "shard"),
    ];
    for (change, needle) in cases {
        edit(&*change);
        let o = psicert(&["merge", &parts[0], &parts[1], "--out-dir", &d("never")]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{needle}: {err}");
        assert!(err.to_lowercase().contains(needle), "expected {needle:?}: {err}");
    }
    assert!(!dir.join("never").exists());
    // 16 axes of 256 values: 2^128 points, which a product in u128 wraps to 0.
    let values: Vec<String> = (0..256).map(|v| format!("{}", 1 + v)).collect();
    let axis = format!("={}", values.join(","));
    let keys = [
        "agents",
        "dim",
        "steps",
        "dt",
        "d_safe",
        "w_bar",
        "psi",
        "alpha",
        "epsilon",
        "kp",
        "v_max",
        "box_lo",
        "box_hi",
        "radius",
        "theta",
        "min_separation",
    ];
    let specs: Vec<String> = keys.iter().map(|k| format!("{k}{axis}")).collect();
    let mut a = vec!["sweep", "--out-dir", "/nonexistent/never"];
    for s in &specs {
        a.extend(["--grid", s]);
    }
    let o = psicert(&a);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("the grid has more than 2^128 points: at most"), "{err}");
}

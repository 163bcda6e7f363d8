//! The `psicert` binary end to end: outputs and their contracts (docs/design.md §8), and bad input.

use crate::common::*;

use std::process::{Command, Output};

/// psicert on a machine where the Vulkan loader finds no driver.
fn psicert_without_adapter(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_psicert"))
        .args(args)
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .output()
        .expect("run psicert")
}

const SMALL: [&str; 6] = ["--set", "groups=5", "--set", "reference_rollouts=2000", "--set", "calibration_rollouts=500"];

#[test]
fn run_writes_every_output() {
    let dir = tmpdir("run");
    let (json, csv, trace) = (dir.join("cert.json"), dir.join("r.csv"), dir.join("t.csv"));
    let mut args = vec!["run", "--backend", "cpu", "--preset", "crossing", "--set", "agents=3", "-q"];
    args.extend(SMALL);
    let paths = [json.to_str().unwrap(), csv.to_str().unwrap(), trace.to_str().unwrap()];
    args.extend(["--out", paths[0], "--rollouts-csv", paths[1], "--trace", "2", paths[2]]);
    let out = psicert(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    for col in ["w̄", "p̂", "ε_B", "ε_H", "ε_S", "B_sat", "H_sat", "S_sat", "CP", "CP_sat", "p_ref"] {
        assert!(stdout.contains(col), "table lacks {col}:\n{stdout}");
    }

    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(cert["psicert_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(cert["backend"], "cpu");
    assert!(cert["adapter"].as_str().unwrap().contains("CPU"));
    assert_eq!(cert["seed"], 1);
    assert_eq!(cert["config"]["agents"], 3);
    assert_eq!(cert["config"]["init"], "circle");
    assert_eq!(cert["config"].as_object().unwrap().len(), psicert::scenario::KEYS.len());
    assert_eq!(cert["groups"].as_array().unwrap().len(), 5);
    for key in ["p_hat", "eps_b", "eps_h", "eps_s", "cp", "plugin", "b_sat", "h_sat", "s_sat", "cp_sat", "p_ref"] {
        assert!(cert["summary"][key].is_number(), "summary.{key}");
    }
    for key in ["solver_failures", "nonfinite", "init_failed"] {
        assert!(cert["counts"][key].is_number(), "counts.{key}");
    }
    assert_eq!(cert["counts"]["rollouts"], 5 * 50 + 2000 + 500);
    assert_eq!(cert["normalizer_values"].as_array().unwrap().len(), 3);

    let rows = std::fs::read_to_string(&csv).unwrap();
    assert!(rows.starts_with("# psicert "), "provenance line");
    let mut lines = rows.lines().filter(|l| !l.starts_with('#'));
    assert_eq!(
        lines.next().unwrap(),
        "rollout,group,hmin_0_1,hmax_0_1,hmin_0_2,hmax_0_2,hmin_1_2,hmax_1_2,min_distance,violated,collided,solver_failures,nonfinite,init_failed,z"
    );
    let body: Vec<&str> = lines.collect();
    assert_eq!(body.len(), 250);
    assert!(body[249].starts_with("249,4,"));
    // Floats round-trip and the events in the CSV reproduce the certificate's counts.
    let z_col = 14;
    let theta = cert["config"]["theta"].as_f64().unwrap();
    let events: usize =
        body.iter().filter(|l| l.split(',').nth(z_col).unwrap().parse::<f64>().unwrap() < theta).count();
    let cert_events: u64 = cert["groups"].as_array().unwrap().iter().map(|g| g["events"].as_u64().unwrap()).sum();
    assert_eq!(events as u64, cert_events);

    let tr = std::fs::read_to_string(&trace).unwrap();
    let tl: Vec<&str> = tr.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(tl[0], "rollout,step,agent,x0,x1,u0,u1,unom0,unom1");
    assert_eq!(tl.len(), 1 + 2 * 51 * 3);
    assert!(tl.last().unwrap().starts_with("1,50,2,") && tl.last().unwrap().ends_with(",,,,"));

    // Atomic writes leave no temp files behind.
    let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().filter_map(|e| e.ok()).map(|e| e.file_name()).collect();
    assert_eq!(leftovers.len(), 3, "{leftovers:?}");
}

fn assert_fails(args: &[&str], needles: &[&str]) {
    let out = psicert(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = String::from_utf8_lossy(&out.stderr);
    for n in needles {
        assert!(err.contains(n), "{args:?}: stderr lacks {n:?}:\n{err}");
    }
}

#[test]
fn bad_input_is_rejected_clearly() {
    let dir = tmpdir("bad");
    let out = dir.join("never.json");
    let o = out.to_str().unwrap();
    assert_fails(&["run", "--set", "w_bar=-0.1", "--out", o], &["w_bar = -0.1", "≥ 0"]);
    assert_fails(&["run", "--set", "wbar=0.1"], &["unknown key `wbar`", "w_bar"]);
    assert_fails(&["run", "--set", "dt=nan"], &["dt = NaN", "finite"]);
    assert_fails(&["run", "--set", "theta=1.5"], &["theta = 1.5", "(0, 1)"]);
    assert_fails(&["run", "--set", "agents=1"], &["agents = 1", "2..=32"]);
    assert_fails(&["run", "--backend", "cpu", "--set", "agents=33", "--out", o], &["agents = 33", "2..=32"]);
    assert_fails(&["run", "--set", "nominal=fast"], &["nominal", "\"goal\", \"zero\""]);
    assert_fails(&["run", "--set", "alpha=20"], &["alpha = 20", "1/dt"]);
    assert_fails(&["run", "--set", "groups"], &["--set groups", "key=value"]);
    assert_fails(&["run", "--config", "/nonexistent/psicert.toml"], &["/nonexistent/psicert.toml"]);
    assert_fails(&["run", "--trace", "0", o], &["--trace 0"]);
    assert_fails(&["run", "--preset", "nope"], &["nope"]);
    let bad_toml = dir.join("bad.toml");
    std::fs::write(&bad_toml, "w_bar = 0.01\nsteps = -3\n").unwrap();
    assert_fails(&["run", "--config", bad_toml.to_str().unwrap()], &["steps = -3"]);
    assert!(!out.exists(), "a failed run left an output file");
}

#[test]
fn config_round_trips_and_keys_are_listed() {
    let dir = tmpdir("config");
    let out = psicert(&["config", "--preset", "crossing", "--set", "psi=4"]);
    assert!(out.status.success());
    let toml = String::from_utf8(out.stdout).unwrap();
    assert!(toml.contains("psi = 4.0") && toml.contains("init = \"circle\""), "{toml}");
    let file = dir.join("c.toml");
    std::fs::write(&file, &toml).unwrap();
    let again = psicert(&["config", "--config", file.to_str().unwrap()]);
    assert_eq!(String::from_utf8(again.stdout).unwrap(), toml);

    let keys = String::from_utf8(psicert(&["keys"]).stdout).unwrap();
    let every = || psicert::scenario::KEYS.iter().chain(psicert::scenario::SCENE_KEYS);
    for k in every() {
        assert!(keys.contains(k.key), "keys lacks {}", k.key);
    }
    // The guide's key table is the one `psicert keys --markdown` prints from the declarations.
    let table = String::from_utf8(psicert(&["keys", "--markdown"]).stdout).unwrap();
    assert_eq!(table.lines().count(), every().count() + 2);
    let guide = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/guide.md")).unwrap();
    assert!(guide.contains(&table), "docs/guide.md's key table differs from `psicert keys --markdown`:\n{table}");
}

#[test]
fn help_documents_every_flag() {
    let help = String::from_utf8(psicert(&["run", "--help"]).stdout).unwrap();
    let top = String::from_utf8(psicert(&["--help"]).stdout).unwrap();
    for cmd in
        ["run", "reproduce", "plot-trace", "certify", "plan", "merge", "replay", "bench", "keys", "config", "adapters"]
    {
        assert!(top.contains(cmd), "--help lacks {cmd}");
    }
    for flag in
        ["--preset", "--config", "--set", "--backend", "--threads", "--out", "--rollouts-csv", "--trace", "--quiet"]
    {
        assert!(help.contains(flag), "run --help lacks {flag}");
    }
}

#[test]
fn without_an_adapter_gpu_fails_and_auto_falls_back() {
    let dir = tmpdir("noadapter");
    let out = dir.join("never.json");
    let mut args = vec!["run", "--backend", "gpu", "--out", out.to_str().unwrap()];
    args.extend(SMALL);
    let o = psicert_without_adapter(&args);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no wgpu adapter"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.exists(), "a failed run left an output file");

    let mut args = vec!["run", "--backend", "auto", "--out", out.to_str().unwrap()];
    args.extend(SMALL);
    let o = psicert_without_adapter(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--backend auto: cpu backend"));
    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(cert["backend"], "cpu");

    let o = psicert_without_adapter(&["adapters"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("no wgpu adapter found"));
}

/// With an adapter, `auto` takes it only if it is hardware: a software one (lavapipe, as in CI)
/// is slower than the cpu backend, so auto runs cpu and says why.
#[test]
fn auto_takes_hardware_gpus_only() {
    let dir = tmpdir("auto");
    let out = dir.join("auto.json");
    let mut args = vec!["run", "--backend", "auto", "--out", out.to_str().unwrap()];
    args.extend(SMALL);
    let o = psicert(&args);
    ok(&o);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    if stderr.contains("gpu on the hardware adapter") {
        assert_eq!(cert["backend"], "gpu");
    } else if stderr.contains("is a software one") {
        assert_eq!(cert["backend"], "cpu", "{stderr}");
    } else {
        assert!(stderr.contains("--backend auto: cpu backend ("), "{stderr}");
        assert_eq!(cert["backend"], "cpu");
        assert!(std::env::var("PSICERT_REQUIRE_GPU").as_deref() != Ok("1"), "no adapter, yet PSICERT_REQUIRE_GPU=1");
    }
}

#[test]
fn gpu_run_records_its_adapter() {
    let Some(listing) = adapter_listing(&["--check"]) else { return };
    assert!(listing.contains("known answers: ok"), "{listing}");
    let dir = tmpdir("gpu");
    let out = dir.join("cert.json");
    let mut args = vec!["run", "--backend", "gpu", "-q", "--out", out.to_str().unwrap()];
    args.extend(SMALL);
    let o = psicert(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cert: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(cert["backend"], "gpu");
    let adapter = cert["adapter"].as_str().unwrap();
    assert!(listing.lines().next().unwrap().contains(adapter), "{adapter} not in {listing}");
    let o = psicert(&["run", "--backend", "gpu", "--set", "agents=33", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("agents = 33: must be an integer in 2..=32"));
}

/// `psicert bench --json` times the backends asked for, in one run, with ratios to cpu.
#[test]
fn bench_times_the_backends_asked_for() {
    let o = psicert(&[
        "bench",
        "--backend",
        "cpu",
        "--backend",
        "reference",
        "--rollouts",
        "64",
        "--reps",
        "1",
        "--agents",
        "2",
        "--preset",
        "paper",
        "--json",
    ]);
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["rows"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["backend"].as_str().unwrap()).collect();
    assert_eq!(names, ["cpu", "reference"]);
    assert_eq!(rows[0]["vs_cpu"], 1.0);
    assert!(rows[1]["vs_cpu"].as_f64().unwrap() > 0.0);
    assert!(rows.iter().all(|r| r["rollouts_per_s"].as_f64().unwrap() > 0.0 && r["steps"] == 50));
    // Asking for the gpu where there is none is an error, not a silent skip.
    let o = psicert_without_adapter(&["bench", "--backend", "gpu", "--rollouts", "64", "--reps", "1"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no wgpu adapter"));
}

/// The small run the file tests use: quick, every output kind.
const QUICK: [&str; 10] = [
    "--backend",
    "cpu",
    "--set",
    "groups=5",
    "--set",
    "reference_rollouts=200",
    "--set",
    "calibration_rollouts=50",
    "--set",
    "steps=5",
];

fn run_with(extra: &[&str]) -> Output {
    let mut args = vec!["run"];
    args.extend(QUICK);
    args.extend(extra);
    psicert(&args)
}

/// A symlink is written through to its target (the link stays a link); a device and a FIFO
/// are written in place, never replaced by a regular file.
#[test]
fn outputs_go_through_symlinks_and_into_devices() {
    use std::os::unix::fs::FileTypeExt;
    let dir = tmpdir("links");
    let (target, link) = (dir.join("target.json"), dir.join("link.json"));
    std::fs::write(&target, "old").unwrap();
    std::os::unix::fs::symlink("target.json", &link).unwrap();
    ok(&run_with(&["-q", "--out", link.to_str().unwrap()]));
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link was replaced");
    assert!(std::fs::read_to_string(&target).unwrap().contains("\"psicert_version\""), "the target was not written");

    ok(&run_with(&["-q", "--out", "/dev/null", "--rollouts-csv", "/dev/null"]));
    assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device(), "/dev/null was replaced");

    let fifo = dir.join("out.fifo");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    ok(&run_with(&["-q", "--out", fifo.to_str().unwrap()]));
    assert!(reader.join().unwrap().contains("\"psicert_version\""));
    assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo(), "the FIFO was replaced");
}

/// Two outputs that are one file, or an output that is an input, are refused before any work.
#[test]
fn output_collisions_are_refused_before_any_work() {
    let dir = tmpdir("collide");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let (x, cfg) = (p("x"), p("c.toml"));
    std::fs::write(&cfg, "w_bar = 0.02\n").unwrap();
    for extra in [
        vec!["--out", &x, "--rollouts-csv", &x],
        vec!["--out", &x, "--checkpoint", &x],
        vec!["--out", &x, "--trace", "2", &x],
        vec!["--rollouts-csv", &x, "--trace", "2", &x],
        vec!["--out", &x, "--groups-csv", &x],
        vec!["--config", &cfg, "--out", &cfg],
    ] {
        let o = run_with(&extra);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains("are the same file"), "{extra:?}: {err}");
        assert!(!err.contains("rollouts on backend"), "{extra:?}: refused only after starting: {err}");
    }
    assert!(!std::path::Path::new(&x).exists());
    assert_eq!(std::fs::read_to_string(&cfg).unwrap(), "w_bar = 0.02\n");
    // A hard link is the same file under another name (and one with other links is refused
    // on its own: replacing it would split them).
    std::fs::write(p("a"), "a").unwrap();
    std::fs::hard_link(p("a"), p("b")).unwrap();
    let o = run_with(&["--out", &p("a"), "--rollouts-csv", &p("b")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && (err.contains("are the same file") || err.contains("hard links")), "{err}");
    // merge may not overwrite a part.
    let parts: Vec<String> = (1..=2).map(|i| p(&format!("part{i}.json"))).collect();
    for (i, part) in parts.iter().enumerate() {
        let shard = format!("{}/2", i + 1);
        ok(&run_with(&["-q", "--shard", &shard, "--out", part]));
    }
    let before = std::fs::read(&parts[0]).unwrap();
    let o = psicert(&["merge", &parts[0], &parts[1], "--out", &parts[0]]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("are the same file"));
    assert_eq!(std::fs::read(&parts[0]).unwrap(), before, "merge overwrote its input");
}

/// Every output's folder is checked before the first rollout, and a failed command leaves no
/// output behind: not the outputs that could be written, not on a full stdout, not a folder.
#[test]
fn a_failed_command_leaves_no_outputs() {
    let dir = tmpdir("allornone");
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let okj = p("ok.json");
    let o = run_with(&["--out", &okj, "--rollouts-csv", &p("nodir/r.csv")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--rollouts-csv") && err.contains("nodir"), "{err}");
    assert!(!err.contains("done in"), "checked only after the run: {err}");
    assert!(!std::path::Path::new(&okj).exists());

    let full = std::fs::File::options().write(true).open("/dev/full").unwrap();
    let mut args = vec!["run", "-q", "--out", &okj];
    args.extend(QUICK);
    let o = bin().args(&args).stdout(full).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("stdout"), "{err}");
    assert!(!std::path::Path::new(&okj).exists(), "--out written although stdout failed");

    // One of reproduce's files blocked (a folder in its place): none of them is written.
    let rp = p("rp");
    std::fs::create_dir_all(dir.join("rp/table2.csv")).unwrap();
    let mut args = vec!["reproduce", "all", "-q", "--out-dir", &rp, "--rollouts", "10"];
    args.extend(QUICK);
    let o = psicert(&args);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("table2.csv"));
    assert_eq!(std::fs::read_dir(&rp).unwrap().count(), 1, "reproduce wrote some of its files");
    // A missing --out-dir is made, and removed again when the command fails.
    let full = std::fs::File::options().write(true).open("/dev/full").unwrap();
    let fresh = p("fresh/sub");
    let mut args = vec!["reproduce", "table2", "-q", "--out-dir", &fresh, "--rollouts", "10"];
    args.extend(QUICK);
    let o = bin().args(&args).stdout(full).output().unwrap();
    assert!(!o.status.success());
    assert!(!dir.join("fresh").exists(), "a failed reproduce left its folder");
    // No temporary files anywhere.
    let names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.contains("tmp")), "{names:?}");
}

/// An interrupted run (SIGINT) removes the temporary files of its streamed outputs.
#[test]
fn an_interrupted_run_leaves_nothing() {
    let dir = tmpdir("sigint");
    let csv = dir.join("r.csv");
    let mut args = vec!["run", "-q", "--rollouts-csv", csv.to_str().unwrap(), "--set", "groups=100000"];
    args.extend(&QUICK[..2]);
    let mut child = bin().args(&args).spawn().unwrap();
    // Wait until the CSV's temporary file exists (the run is streaming into it).
    let start = std::time::Instant::now();
    while std::fs::read_dir(&dir).unwrap().count() == 0 {
        assert!(child.try_wait().unwrap().is_none(), "the run ended too soon");
        assert!(start.elapsed().as_secs() < 60);
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert!(Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.is_empty(), "{left:?}");
}

/// A closed stdout (`| head -1`) ends any command quietly, with status 0.
#[test]
fn a_closed_pipe_is_a_quiet_exit() {
    use std::io::{BufRead, BufReader};
    for args in [
        vec!["replay", "--set", "steps=5000", "--rollout", "5"],
        vec!["keys"],
        vec!["plan", "--target", "0.1", "--delta", "0.1"],
    ] {
        let mut child = bin()
            .args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut first = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap();
        // The reader is dropped here: the pipe is closed with output still to come.
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success() && !err.contains("panicked"), "{args:?}: {:?} {err}", o.status);
    }
}

/// Messages name the key, the value and the range, in the cases that used to be vague.
#[test]
fn messages_say_what_is_wrong() {
    let dir = tmpdir("messages");
    assert_fails(&["run", "--set", "w_bar=1e309"], &["w_bar = 1e309", "overflows f64"]);
    assert_fails(&["run", "--set", "seed=9223372036854775808"], &["seed = 9223372036854775808", "0..=2^63−1"]);
    let dup = dir.join("dup.toml");
    std::fs::write(&dup, "w_bar = 0.1\npsi = 2\nw_bar = 0.2\n").unwrap();
    assert_fails(&["run", "--config", dup.to_str().unwrap()], &["line 3", "`w_bar` is set twice"]);
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "w_bar = 0.1\npsi = = 2\n").unwrap();
    assert_fails(&["run", "--config", bad.to_str().unwrap()], &["line 2, column 7"]);
    assert_fails(&["replay", "--rollout", "1", "--backend", "gpu"], &["--backend gpu:"]);
    let o = psicert(&["replay", "--rollout", "9223372036854775808"]);
    ok(&o);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("reference rollout 0 "),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let part = dir.join("part.json");
    let o = run_with(&["--shard", "2/4", "--out", part.to_str().unwrap()]);
    ok(&o);
    // Shard 2/4 of 5 groups × 50 and 200 reference rollouts: 50 calibration + 1 group + 50.
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("150 rollouts (shard 2/4)"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = bin().args(["plan", "--target", "0.1", "--delta", "0.1"]).env("PSICERT_SIMD", "avx9").output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("PSICERT_SIMD=avx9"));
    let o = run_with(&["-q", "--set", "psi=1e300"]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).lines().all(|l| l.chars().count() < 200));
    // The noise is drawn in f32 on every backend: a bound beyond its range is refused.
    assert_fails(&["run", "--set", "w_bar=1e300"], &["w_bar = 1e300", "f32"]);
}

/// Range errors read alike however the value arrived (a negative count fails when it is read, a
/// large one when the scenario is checked), name the key the user gave (not one a preset derived
/// from it), print extreme numbers in scientific form, and say their reason once.
#[test]
fn range_errors_read_alike() {
    let stderr = |args: &[&str]| {
        let o = psicert(args);
        assert!(!o.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&o.stderr).trim().to_string()
    };
    for (key, low, high) in [("agents", "-3", "40"), ("dim", "-2", "4"), ("steps", "-1", "2000000")] {
        let (a, b) =
            (stderr(&["run", "--set", &format!("{key}={low}")]), stderr(&["run", "--set", &format!("{key}={high}")]));
        let reason = |e: &str| e.split_once(": must be").map(|(_, r)| r.to_string()).unwrap_or_default();
        assert!(!reason(&a).is_empty() && reason(&a) == reason(&b), "{a}\n{b}");
        assert!(a.contains(&format!("{key} = {low}: must be")), "{a}");
    }
    let e = stderr(&["run", "--preset", "swarm", "--set", "min_separation=0"]);
    assert!(e.contains("min_separation = 0: must be ≥ d_safe = 1") && !e.contains("v_max"), "{e}");
    let e = stderr(&["run", "--preset", "swarm", "--set", "min_separation=1e-300"]);
    assert!(e.contains("min_separation = 1e-300:") && e.chars().count() < 120, "{e}");
    let e = stderr(&["sweep", "--grid", "w_bar=-1,2", "--out-dir", "/nonexistent/never"]);
    assert_eq!(e.matches("must be ≥ 0").count(), 1, "{e}");
}

/// δ below 1e-308, where 2/δ overflows: every deviation is finite in the certificate (JSON
/// null is what an infinity becomes).
#[test]
fn a_tiny_delta_gives_finite_bounds() {
    let dir = tmpdir("tiny-delta");
    let out = dir.join("c.json");
    ok(&run_with(&["-q", "--set", "delta=1e-320", "--out", out.to_str().unwrap()]));
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    for key in ["eps_b", "eps_h", "eps_s", "cp"] {
        let v = j["summary"][key].as_f64().unwrap_or_else(|| panic!("{key} = {}", j["summary"][key]));
        assert!(v.is_finite() && v > 0.0, "{key} = {v}");
    }
}

/// Starts that cannot exist are refused before any work, naming the key and the least value
/// (the packing bounds of docs/design.md §3), in `run`, `certify` and `bench`; starts that exist
/// but that the sampler rarely draws stop the run with an error once more than 1% of a batch
/// failed; a range the f32 sampler cannot hold is refused on every backend.
#[test]
fn impossible_starts_are_refused() {
    let quick = ["--set", "groups=2", "--set", "reference_rollouts=200", "--set", "calibration_rollouts=100"];
    let cases: [(&[&str], &[&str]); 5] = [
        (&["--preset", "swarm", "--set", "radius=0.1"], &["radius = 0.1", "≥ 1.307", "circle"]),
        (&["--preset", "swarm", "--set", "agents=32", "--set", "radius=1"], &["radius = 1", "≥ 5.102"]),
        (&["--preset", "swarm", "--set", "agents=32", "--set", "dim=3", "--set", "radius=1"], &["sphere"]),
        (&["--set", "agents=32", "--set", "box_hi=3"], &["min_separation = 1", "at most 17 fit"]),
        (&["--set", "init=box", "--set", "box_hi=1e39"], &["box_hi = 1e39", "f32"]),
    ];
    for (set, needles) in cases {
        for cmd in [&["run", "-q"][..], &["certify", "-q", "--target", "0.1", "--delta", "0.1"]] {
            let mut a = cmd.to_vec();
            a.extend(quick);
            a.extend(set);
            let o = psicert(&a);
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(!o.status.success(), "{a:?} succeeded");
            assert!(needles.iter().all(|n| err.contains(n)), "{a:?}: {err}");
        }
        // bench takes N from --agents; the rest as given.
        let mut a = vec!["bench", "--rollouts", "100", "--reps", "1", "--backend", "cpu"];
        for pair in set.chunks(2) {
            match pair[1].strip_prefix("agents=") {
                Some(n) => a.extend(["--agents", n]),
                None => a.extend(pair),
            }
        }
        let o = psicert(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needles[0].split(" = ").next().unwrap()), "bench {a:?}: {err}");
        assert!(!String::from_utf8_lossy(&o.stdout).contains("rollouts/s"), "bench {a:?}");
    }
    // Possible (15 balls of diameter 1 fit the cube grown by ½), but never drawn.
    let rare = ["--set", "agents=8", "--set", "dim=3", "--set", "box_hi=1"];
    for cmd in
        [&["run", "-q"][..], &["certify", "-q", "--target", "0.1", "--delta", "0.1"], &["bench", "--rollouts", "100"]]
    {
        let mut a = cmd.to_vec();
        if cmd[0] == "bench" {
            // bench takes N from --agents.
            a.extend(["--agents", "8", "--set", "dim=3", "--set", "box_hi=1"]);
        } else {
            a.extend(quick);
            a.extend(rare);
        }
        let o = psicert(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains("init failed in") && err.contains("more than 1%"), "{a:?}: {err}");
        assert!(err.contains("min_separation") && err.contains("box_lo"), "{err}");
    }
}

/// A batch scored whole (a group, the reference batch under the group normaliser, Table II's
/// rollouts) is held in memory: beyond 2 GiB of records it is refused before any work, with the
/// limit at that N (P = 10⁹ once tried to allocate 104 GB).
#[test]
fn batches_held_whole_are_bounded() {
    let cases: [(&[&str], &str); 4] = [
        (&["run", "--set", "groups=1", "--set", "per_group=1000000000"], "per_group = 1000000000: must be at most"),
        (&["run", "--preset", "swarm", "--set", "agents=32", "--set", "per_group=1000000"], "at N = 32"),
        (
            &["run", "--set", "normalizer=group", "--set", "reference_rollouts=10000000000"],
            "reference_rollouts = 10000000000: must be at most",
        ),
        (&["reproduce", "table2", "--rollouts", "18446744073709551615", "--out-dir", "/nonexistent/x"], "--rollouts"),
    ];
    for (args, needle) in cases {
        let o = psicert(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle) && err.contains("memory"), "{args:?}: {err}");
    }
}

/// Inputs beside the config are bounded too: a trace whose agent index is 2³² (it once asked
/// for 103 GB), a `--d-safe` whose window overflows (it hung), `--threads` beyond what a machine
/// runs (5 000 spawned ~2 900 threads and went on).
#[test]
fn trace_plots_and_threads_are_bounded() {
    let dir = tmpdir("bounded");
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "rollout,step,agent,x0,x1,u0,u1,unom0,unom1\n0,0,4294967296,0,0,0,0,0,0\n").unwrap();
    assert_fails(&["plot-trace", bad.to_str().unwrap()], &["agent 4294967296", "0..31"]);
    let far = dir.join("far.csv");
    std::fs::write(&far, "rollout,step,agent,x0,x1,u0,u1,unom0,unom1\n0,0,0,1e308,0,0,0,0,0\n").unwrap();
    assert_fails(&["plot-trace", far.to_str().unwrap()], &["position"]);
    let trace = dir.join("t.csv");
    ok(&run_with(&["-q", "--trace", "1", trace.to_str().unwrap()]));
    assert_fails(&["plot-trace", trace.to_str().unwrap(), "--d-safe", "1e308"], &["--d-safe 1e308", "at most 1e18"]);
    assert_fails(&["run", "--threads", "5000"], &["--threads 5000", "1..="]);
    assert_fails(&["run", "--threads", "18446744073709551615"], &["--threads"]);
}

/// The library refuses what the command line refuses, with an error naming the key: the runs
/// and the backends take only a validated scenario, which an invalid one cannot become.
#[test]
fn the_library_validates_its_scenario() {
    use psicert::Scenario;
    for (sc, key) in [
        (Scenario { agents: 1, ..Scenario::default() }, "agents = 1"),
        (Scenario { per_group: 1, ..Scenario::default() }, "per_group = 1"),
        (Scenario { dt: f64::NAN, ..Scenario::default() }, "dt = NaN"),
    ] {
        let err = psicert::Error::from(sc.valid().unwrap_err());
        assert!(matches!(err, psicert::Error::Scenario(_)) && err.to_string().starts_with(key), "{err}");
    }
}

/// Every command on every backend at N = 2, 3, 4 and 8, at small sizes: exit 0 with its output,
/// or a clear error (status 2, "psicert: error: …") — never a panic. (The gpu backend's trace at
/// N = 4 once panicked: it took the closed form's trace, written for N ≤ 3.) One test a backend,
/// so that they run side by side.
#[test]
fn every_command_on_the_cpu_backend_exits_cleanly() {
    every_command_exits_cleanly_on("cpu");
}

/// See [`every_command_on_the_cpu_backend_exits_cleanly`].
#[test]
fn every_command_on_the_reference_backend_exits_cleanly() {
    every_command_exits_cleanly_on("reference");
}

/// See [`every_command_on_the_cpu_backend_exits_cleanly`].
#[test]
fn every_command_on_the_gpu_backend_exits_cleanly() {
    every_command_exits_cleanly_on("gpu");
}

fn every_command_exits_cleanly_on(backend: &str) {
    let dir = tmpdir(&format!("matrix-{backend}"));
    let gpu = adapter_listing(&[]).is_some();
    if !gpu {
        eprintln!("NOTE: no wgpu adapter: the gpu column is the error it gives");
    }
    let small = [
        "--set",
        "groups=1",
        "--set",
        "per_group=4",
        "--set",
        "steps=6",
        "--set",
        "reference_rollouts=8",
        "--set",
        "calibration_rollouts=4",
    ];
    let mut failures = Vec::new();
    for n in [2, 3, 4, 8] {
        let agents = format!("agents={n}");
        let at = |f: &str| dir.join(format!("{backend}-{n}-{f}")).to_str().unwrap().to_string();
        let (trace, csv) = (at("trace.csv"), at("rollouts.csv"));
        let mut common: Vec<String> =
            ["--preset", "swarm", "--backend", backend, "--set", &agents].map(String::from).to_vec();
        common.extend(small.iter().map(|s| s.to_string()));
        let commands: Vec<(&str, Vec<String>)> = vec![
            (
                "run",
                [&["run", "-q", "--trace", "2", &trace, "--rollouts-csv", &csv][..]]
                    .concat()
                    .iter()
                    .map(|s| s.to_string())
                    .collect(),
            ),
            ("replay", vec!["replay".into(), "--rollout".into(), "3".into()]),
            (
                "certify",
                ["certify", "-q", "--target", "0.5", "--delta", "0.1", "--max-rollouts", "64"]
                    .map(String::from)
                    .to_vec(),
            ),
            (
                "sweep",
                vec!["sweep".into(), "-q".into(), "--grid".into(), "psi=0,1".into(), "--out-dir".into(), at("sweep")],
            ),
        ];
        for (name, head) in commands {
            let mut a = head.clone();
            a.extend(common.iter().cloned());
            let o = bin().args(&a).output().unwrap();
            let err = String::from_utf8_lossy(&o.stderr).to_string();
            let clean = match o.status.code() {
                Some(0) => true,
                Some(2) => err.contains("psicert: error: "),
                _ => false,
            };
            // A run, certify and sweep must work on every backend there is; replay runs in
            // f64 (cpu or reference) and refuses the gpu by name.
            let must_work = backend != "gpu" || (gpu && name != "replay");
            if err.contains("panicked") || !clean || (must_work && o.status.code() != Some(0)) {
                failures.push(format!("{name} --backend {backend} N = {n}: {:?}\n{err}", o.status));
            }
        }
        // bench times the backends asked for, N from --agents.
        let n_text = n.to_string();
        let o = bin()
            .args([
                "bench",
                "--preset",
                "swarm",
                "--agents",
                &n_text,
                "--backend",
                backend,
                "--rollouts",
                "8",
                "--reps",
                "1",
            ])
            .args(small)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        if err.contains("panicked")
            || !(o.status.success() || (backend == "gpu" && !gpu && err.contains("psicert: error: ")))
        {
            failures.push(format!("bench --backend {backend} N = {n}: {:?}\n{err}", o.status));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

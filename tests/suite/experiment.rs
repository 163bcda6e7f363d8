//! `psicert reproduce` and `psicert plot-trace` on a reduced size: every file, the expected
//! columns, the formula-determined numbers exact, and figures that are valid PNGs.

use crate::common::*;

use std::path::Path;

/// Data rows of a CSV (provenance `#` lines skipped), split on commas, and its header.
fn csv(path: &Path) -> (String, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.starts_with("# psicert "), "{}: no provenance line", path.display());
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header = lines.next().unwrap().to_string();
    (header, lines.map(|l| l.split(',').map(String::from).collect()).collect())
}

/// Width and height of a PNG, after checking that it decodes.
fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    // A blank image would mean nothing was drawn.
    assert!(buf.iter().any(|&b| b < 128), "{}: no dark pixel", path.display());
    (info.width, info.height)
}

#[test]
fn reproduce_writes_every_file() {
    let dir = tmpdir("all");
    let d = dir.to_str().unwrap();
    let out = psicert(&[
        "reproduce",
        "all",
        "--backend",
        "cpu",
        "--out-dir",
        d,
        "--rollouts",
        "40",
        "--set",
        "groups=4",
        "--set",
        "reference_rollouts=2000",
        "--set",
        "calibration_rollouts=500",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(stdout.contains("Two Agents") && stdout.contains("Three Agents"), "{stdout}");
    // stderr is a pipe here: no progress bar may be drawn on it.
    assert!(!String::from_utf8_lossy(&out.stderr).contains("ETA"));

    for f in
        ["table1.txt", "table1.md", "table1.csv", "table1.json", "table2.txt", "table2.md", "table2.csv", "table2.json"]
    {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let (header, rows) = csv(&dir.join("table1.csv"));
    assert_eq!(header, psicert::report::tables::TABLE1_CSV_HEADER);
    assert_eq!(rows.len(), 6);
    let col = |name: &str| header.split(',').position(|c| c == name).unwrap();
    let (eps_h, eps_s) = (col("eps_h"), col("eps_s"));
    for (r, (n, w)) in rows.iter().zip([(2, 0.01), (2, 0.03), (2, 0.05), (3, 0.01), (3, 0.03), (3, 0.05)]) {
        assert_eq!(r[0], n.to_string());
        assert_eq!(r[1].parse::<f64>().unwrap(), w);
        // Formula-determined: ε_H = sqrt(ln(2/δ)/(2P)) exactly; ε_S between its d_k = 0 and 1 values.
        assert_eq!(r[eps_h].parse::<f64>().unwrap(), psicert::stats::hoeffding_eps(50, 0.1));
        let s: f64 = r[eps_s].parse().unwrap();
        assert!(s >= 10f64.ln() / 50.0 - 1e-15 && s <= (1.0 + 10f64.ln()) / 50.0 + 1e-15);
    }
    let t1: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("table1.json")).unwrap()).unwrap();
    assert_eq!(t1["certificates"].as_array().unwrap().len(), 6);
    for c in t1["certificates"].as_array().unwrap() {
        for g in c["groups"].as_array().unwrap() {
            if g["support"] == 0 {
                assert_eq!(g["eps_s"].as_f64().unwrap(), psicert::stats::scenario_eps(0, 50, 0.1));
                assert!((psicert::stats::scenario_eps(0, 50, 0.1) - 10f64.ln() / 50.0).abs() < 1e-17);
            }
            assert_eq!(g["eps_h"].as_f64().unwrap(), 0.17308183826022852);
        }
    }

    let (header, rows) = csv(&dir.join("table2.csv"));
    assert_eq!(header, psicert::report::tables::TABLE2_CSV_HEADER);
    assert_eq!(rows.len(), 12);
    for r in &rows {
        assert_eq!(r[2], "40");
        if r[1] == "0.0" {
            assert_eq!(r[11].parse::<f64>().unwrap(), 0.0, "ψ = 0 differs from itself");
            // No discordant rollout: the conservative paired interval is ±(1 − a^(1/R)),
            // a = 0.05/4 (a t-interval would be [0, 0]).
            let half = -(0.0125f64.ln() / 40.0).exp_m1();
            let (lo, hi): (f64, f64) = (r[12].parse().unwrap(), r[13].parse().unwrap());
            assert!((hi - half).abs() < 1e-12 && (lo + half).abs() < 1e-12, "[{lo}, {hi}] vs ±{half}");
        }
    }
    let md = std::fs::read_to_string(dir.join("table2.md")).unwrap();
    assert!(md.contains("| ψ | p̂_v") && md.contains("_Made by psicert"));

    for f in ["fig_table1_bounds.png", "fig_z_distribution.png", "fig_psi_sensitivity.png"] {
        assert_eq!(png_size(&dir.join(f)), FIG_SIZE, "{f}");
    }
}

#[test]
fn plot_trace_draws_a_png() {
    let dir = tmpdir("trace");
    let trace = dir.join("t.csv");
    let out = psicert(&[
        "run",
        "--backend",
        "cpu",
        "-q",
        "--preset",
        "crossing",
        "--set",
        "agents=3",
        "--set",
        "groups=1",
        "--set",
        "reference_rollouts=100",
        "--set",
        "calibration_rollouts=100",
        "--trace",
        "4",
        trace.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let png = dir.join("t.png");
    let o = psicert(&["plot-trace", trace.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(png_size(&png), TRACE_SIZE);

    std::fs::write(dir.join("bad.csv"), "a,b,c\n1,2,3\n").unwrap();
    let o = psicert(&["plot-trace", dir.join("bad.csv").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a psicert trace"));
}

/// The pixel sizes of the figures (the command line's `plot` module draws them at these).
const FIG_SIZE: (u32, u32) = (1200, 560);
const TRACE_SIZE: (u32, u32) = (1200, 800);

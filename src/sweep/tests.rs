use super::*;
use crate::backend::CpuBackend;
use crate::scenario::Scenario;
use rand::prelude::*;
use rand::rngs::StdRng;

/// A small crossing scenario: events at a rate a few hundred rollouts see.
fn small() -> Scenario {
    Scenario {
        groups: 4,
        per_group: 50,
        reference_rollouts: 600,
        calibration_rollouts: 100,
        ..Scenario::preset("crossing").unwrap()
    }
}

fn point_of(base: &Scenario) -> impl Fn(&[(String, String)]) -> Result<ValidScenario, ScenarioError> + '_ {
    move |values| {
        let mut sc = base.clone();
        for (k, v) in values {
            sc.apply_assignment(&format!("{k}={v}"))?;
        }
        sc.valid()
    }
}

fn scenarios(base: &Scenario, axes: &[Axis]) -> Vec<ValidScenario> {
    points(axes).iter().map(|p| point_of(base)(p).unwrap()).collect()
}

fn axes(specs: &[&str]) -> Vec<Axis> {
    specs.iter().map(|s| parse_axis(s).unwrap()).collect()
}

#[test]
fn grid_specs_parse_and_bad_ones_are_named() {
    assert_eq!(
        parse_axis("w_bar=0, 0.05,0.1").unwrap(),
        Axis { key: "w_bar".into(), values: vec!["0".into(), "0.05".into(), "0.1".into()] }
    );
    for bad in ["w_bar", "w_bar=", "=1,2", "w_bar=0,,1", "psi=1,"] {
        let e = parse_axis(bad).unwrap_err().to_string();
        assert!(e.contains(bad) && e.contains("KEY=V1,V2"), "{bad}: {e}");
    }
}

#[test]
fn bad_grids_are_refused_before_any_work() {
    let base = small();
    let point = point_of(&base);
    let check = |specs: &[&str], fixed: &[&str]| {
        let fixed: Vec<String> = fixed.iter().map(|s| s.to_string()).collect();
        check_grid(&axes(specs), &fixed, &point).map_err(|e| e.to_string())
    };
    assert_eq!(check(&["w_bar=0,0.05", "psi=0.5,1,2"], &[]), Ok(6));
    let err = |specs: &[&str], fixed: &[&str], wanted: &[&str]| {
        let e = check(specs, fixed).unwrap_err();
        for w in wanted {
            assert!(e.contains(w), "{specs:?}: {e} (wanted {w})");
        }
    };
    err(&["w_bar=0,0.05", "w_bar=0.1"], &[], &["w_bar is given twice", "two axes"]);
    err(&["psi=1,2"], &["psi"], &["psi is given twice", "as a fixed key"]);
    err(&["seed=1,2"], &[], &["seed cannot be an axis", "common random numbers"]);
    err(&["per_group=10,20"], &[], &["per_group cannot be an axis", "same rollouts"]);
    err(&["groups=1,2"], &[], &["groups cannot be an axis"]);
    err(&["reference_rollouts=10,20"], &[], &["reference_rollouts cannot be an axis"]);
    err(&["wbar=0,1"], &[], &["unknown key `wbar`"]);
    err(&["w_bar=0,-1"], &[], &["w_bar", "-1"]);
    err(&["dt=0.1,nan"], &[], &["dt", "NaN"]);
    err(&["agents=2,99"], &[], &["agents", "99"]);
    err(&[], &[], &["at least one axis"]);
    err(
        &[
            "psi=1,2,3,4,5,6,7,8,9,10",
            "w_bar=0,0.01,0.02,0.03,0.04,0.05,0.06,0.07,0.08,0.09",
            "kp=1,2,3,4,5,6,7,8,9,10,11",
            "theta=0.01,0.02,0.03,0.04,0.05,0.06,0.07,0.08,0.09,0.1",
        ],
        &[],
        &["11000 points"],
    );
}

#[test]
fn points_run_the_first_axis_slowest() {
    let p = points(&axes(&["a=1,2", "b=x,y,z"]));
    let flat: Vec<String> =
        p.iter().map(|q| q.iter().map(|(k, v)| format!("{k}{v}")).collect::<Vec<_>>().join(" ")).collect();
    assert_eq!(flat, ["a1 bx", "a1 by", "a1 bz", "a2 bx", "a2 by", "a2 bz"]);
}

/// The interval of a paired difference covers the true q₁₀ − q₀₁ at least 95% of the time,
/// at rates near 0, in the middle and near 1, simulated pair by pair.
#[test]
fn paired_interval_coverage() {
    let mut rng = StdRng::seed_from_u64(11);
    for (q10, q01, n) in
        [(0.0, 0.0, 500), (1e-3, 0.0, 2_000), (2e-3, 1e-3, 5_000), (0.2, 0.1, 400), (0.45, 0.5, 300), (0.97, 0.0, 200)]
    {
        let trials = 2_000;
        let mut covered = 0;
        for _ in 0..trials {
            let mut p = Paired { rollouts: n, ..Paired::default() };
            for _ in 0..n {
                let u: f64 = rng.random();
                if u < q10 {
                    p.point_only += 1;
                } else if u < q10 + q01 {
                    p.base_only += 1;
                }
            }
            let (lo, hi) = p.interval(PAIRED_CONFIDENCE);
            assert!(lo <= p.difference() && p.difference() <= hi);
            covered += usize::from(lo <= q10 - q01 && q10 - q01 <= hi);
        }
        // 95% less three standard errors of the simulation.
        let floor = 0.95 - 3.0 * (0.95f64 * 0.05 / trials as f64).sqrt();
        let rate = covered as f64 / trials as f64;
        assert!(rate >= floor, "q10 = {q10}, q01 = {q01}, n = {n}: coverage {rate}");
    }
}

/// With no discordant pair among n, the interval is ±(1 − a^(1/n)), a = 0.0125: the exact
/// Clopper–Pearson bound of zero events, computed here independently as −expm1(ln a / n), up to
/// n = 10¹².
#[test]
fn paired_interval_without_discordance_is_exact_at_large_n() {
    for n in [10u64, 1_000, 10_000_000_000, 1_000_000_000_000] {
        let (lo, hi) = Paired { rollouts: n, point_only: 0, base_only: 0 }.interval(0.95);
        let exact = -(0.0125f64.ln() / n as f64).exp_m1();
        assert!((hi - exact).abs() <= 1e-12 * exact, "n = {n}: {hi} vs {exact}");
        assert!((lo + exact).abs() <= 1e-12 * exact, "n = {n}: {lo} vs {exact}");
    }
}

/// Common random numbers: a point equal to the base has no discordant rollout at all, and the
/// paired difference of any point is exactly the difference of the two reference rates.
#[test]
fn points_are_paired_rollout_by_rollout() {
    let base = small();
    let ax = axes(&["psi=1,1,0.2", "w_bar=0.03,0.3"]);
    let scs = scenarios(&base, &ax);
    let st = run_sweep(&CpuBackend, &ax, &scs, Shard::WHOLE, None, 1 << 16, SweepHooks::default()).unwrap();
    let pts = merge(&[("the sweep".into(), st)]).unwrap();
    assert_eq!(pts.len(), 6);
    let p0 = pts[0].certificate.reference.events as i64;
    for (k, p) in pts.iter().enumerate() {
        assert_eq!(p.paired.rollouts, 600);
        let e = p.certificate.reference.events as i64;
        assert_eq!(p.paired.point_only as i64 - p.paired.base_only as i64, e - p0, "point {k}");
    }
    // psi = 1 twice at w_bar = 0.03: the same rollouts, the same events, no discordance.
    assert_eq!((pts[2].paired.point_only, pts[2].paired.base_only), (0, 0));
    assert_eq!(pts[2].certificate.reference.events, pts[0].certificate.reference.events);
    // The larger disturbance changes the outcome of some rollouts.
    assert!(pts[1].paired.point_only + pts[1].paired.base_only > 0, "{:?}", pts[1].paired);
    // Each point is the certificate `certify` gives alone.
    let alone = crate::run::run_fixed(&CpuBackend, &scs[5]).unwrap();
    assert_eq!(crate::report::certificate_json(&alone), crate::report::certificate_json(&pts[5].certificate));
}

fn json(points: &[SweepPoint]) -> String {
    serde_json::to_string(points).unwrap()
}

/// Three shards merged (in any order) give exactly the unsharded sweep; a checkpoint taken
/// midway and resumed gives it too.
#[test]
fn shards_merge_and_checkpoints_resume_to_the_same_sweep() {
    let base = small();
    let ax = axes(&["w_bar=0.03,0.3", "alpha=1,2"]);
    let scs = scenarios(&base, &ax);
    let whole = merge(&[(
        "whole".into(),
        run_sweep(&CpuBackend, &ax, &scs, Shard::WHOLE, None, 100, SweepHooks::default()).unwrap(),
    )])
    .unwrap();
    let mut parts: Vec<(String, SweepState)> = (0..3)
        .map(|i| {
            let sh = Shard { index: i, count: 3 };
            (format!("part {i}"), run_sweep(&CpuBackend, &ax, &scs, sh, None, 1 << 16, SweepHooks::default()).unwrap())
        })
        .collect();
    parts.reverse();
    assert_eq!(json(&merge(&parts).unwrap()), json(&whole));
    // A missing shard is an error, not a smaller sweep.
    assert!(merge(&parts[..2]).is_err());

    let mut snapshots: Vec<SweepState> = Vec::new();
    let mut keep = |s: &SweepState| {
        snapshots.push(s.clone());
        Ok(())
    };
    let hooks = SweepHooks { checkpoint: Some(&mut keep), progress: None };
    run_sweep(&CpuBackend, &ax, &scs, Shard::WHOLE, None, 100, hooks).unwrap();
    assert!(snapshots.len() > 8, "{} checkpoints", snapshots.len());
    // Mid-base (its reference events half recorded), and mid-way through a later point.
    for at in [snapshots.len() / 6, snapshots.len() / 2, snapshots.len() - 2] {
        let mid = snapshots[at].clone();
        assert!(!mid.complete());
        let file = std::env::temp_dir().join(format!("psicert-sweep-test-{}-{at}.json", std::process::id()));
        std::fs::write(&file, mid.to_json()).unwrap();
        let back = SweepState::read(&file).unwrap();
        std::fs::remove_file(&file).unwrap();
        assert_eq!(back, mid);
        let done =
            run_sweep(&CpuBackend, &ax, &scs, Shard::WHOLE, Some(("ckpt".into(), back)), 100, SweepHooks::default())
                .unwrap();
        assert_eq!(json(&merge(&[("resumed".into(), done)]).unwrap()), json(&whole), "resumed from checkpoint {at}");
    }
    // A changed grid does not resume.
    let other = axes(&["w_bar=0.03,0.2", "alpha=1,2"]);
    let e = run_sweep(
        &CpuBackend,
        &other,
        &scenarios(&base, &other),
        Shard::WHOLE,
        Some(("ckpt".into(), snapshots[3].clone())),
        100,
        SweepHooks::default(),
    );
    assert!(e.unwrap_err().to_string().contains("the grid or a fixed key differs"));
}

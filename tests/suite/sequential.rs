//! Sequential certification and planning: the error rate at and near the target, at low and at
//! high rates, early stopping, and `plan` at the extremes.

use crate::common::*;

use psicert::sequential::{self, Decision};
use rand::prelude::*;
use rand::rngs::StdRng;

/// Bernoulli(p) event counts over index ranges, reproducibly.
fn bernoulli(p: f64, seed: u64) -> impl FnMut(u64, u64) -> Result<u64, ()> {
    let mut rng = StdRng::seed_from_u64(seed);
    move |from, to| Ok((from..to).filter(|_| rng.random::<f64>() < p).count() as u64)
}

#[test]
fn sequential_errors_stay_below_delta() {
    let (target, delta, trials) = (0.02, 0.1, 1500);
    // At p = target exactly "certified" is an error; just above, "certified" is too; below it,
    // "refuted" is. Allow three standard errors of the observed rate.
    for (p, wrong) in [(0.02, Decision::Certified), (0.025, Decision::Certified), (0.015, Decision::Refuted)] {
        let errors = (0..trials)
            .filter(|&t| sequential::decide(target, delta, 200_000, bernoulli(p, t)).unwrap().decision == wrong)
            .count();
        let rate = errors as f64 / trials as f64;
        let slack = 3.0 * (delta * (1.0 - delta) / trials as f64).sqrt();
        assert!(rate <= delta + slack, "p = {p}: error rate {rate}");
    }
}

/// At high rates, where the old binomial sum underflowed and certified 0.8 at p = 0.8 in 99.9%
/// of streams: at p = ε both decisions are wrong, at p = 1.03 ε "certified" is; each at most δ
/// of 2 000 streams, within three standard errors.
#[test]
fn sequential_errors_stay_below_delta_at_high_rates() {
    let (delta, trials) = (0.1, 2000u64);
    let slack = 3.0 * (delta * (1.0 - delta) / trials as f64).sqrt();
    for target in [0.5, 0.8, 0.95] {
        for p in [target, 1.03 * target] {
            let wrong = (0..trials)
                .filter(|&t| {
                    let d = sequential::decide(target, delta, 20_000, bernoulli(p, 1000 + t)).unwrap().decision;
                    d == Decision::Certified || (p == target && d == Decision::Refuted)
                })
                .count();
            let rate = wrong as f64 / trials as f64;
            assert!(rate <= delta + slack, "ε = {target}, p = {p}: wrong decisions {rate}");
        }
    }
}

/// The run that certified P < 0.8 with a true rate of about 0.82: now refuted.
#[test]
fn certify_does_not_certify_a_rate_above_the_target() {
    let o = psicert(&[
        "certify",
        "-q",
        "--backend",
        "cpu",
        "--preset",
        "paper",
        "--set",
        "theta=0.36",
        "--target",
        "0.8",
        "--delta",
        "0.1",
    ]);
    ok(&o);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(!text.contains("decision: Certified"), "{text}");
    assert!(text.contains("decision: Refuted"), "{text}");
}

/// A controller whose QP fails at every step is not certified: each rollout with a solver
/// failure is an event, whatever the event type (here the swarm's collision event, which no
/// rollout has). The decision's rollouts and the calibration batch are reported apart, and the
/// collision event runs no calibration batch at all.
#[test]
fn certify_refutes_a_controller_whose_solves_fail() {
    let dir = tmpdir("certify-failures");
    let out = dir.join("seq.json");
    let o = psicert(&[
        "certify",
        "-q",
        "--backend",
        "cpu",
        "--preset",
        "swarm",
        "--set",
        "psi=1e160",
        "--target",
        "0.3",
        "--delta",
        "0.1",
        "--out",
        out.to_str().unwrap(),
    ]);
    ok(&o);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("decision: Refuted"), "{text}");
    assert!(!text.contains("calibration batch"), "{text}");
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let used = j["sequential"]["rollouts_used"].as_u64().unwrap();
    assert_eq!(j["sequential"]["events"].as_u64(), Some(used), "every rollout failed, every one is an event");
    assert_eq!(j["counts"]["rollouts"].as_u64(), Some(used), "the counts are the decision's rollouts");
    assert_eq!(j["counts"]["rollouts_with_solver_failures"].as_u64(), Some(used));
    assert_eq!(j["calibration_counts"]["rollouts"].as_u64(), Some(0), "no calibration batch for collisions");
    assert!(text.contains(&format!("in the {used} rollouts decided on: solver failures")), "{text}");
    // The margin event reads the normaliser: its calibration batch is run and reported apart.
    let o = psicert(&[
        "certify",
        "-q",
        "--backend",
        "cpu",
        "--preset",
        "paper",
        "--set",
        "calibration_rollouts=300",
        "--target",
        "0.9",
        "--delta",
        "0.1",
    ]);
    ok(&o);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("in the calibration batch of 300 rollouts (not part of the decision)"), "{text}");
}

/// `plan` at the extremes: the exact counts of two high-rate cases (from 40-digit arithmetic),
/// "more than 10^15" where the count is beyond it, and δ printed, not rounded into the confidence.
#[test]
fn plan_at_the_extremes() {
    assert_eq!(sequential::n_clopper_pearson(450, 0.9, 0.1), Some(511));
    assert_eq!(sequential::n_clopper_pearson(400, 0.8, 0.1), Some(516));
    assert_eq!(sequential::n_clopper_pearson(u64::MAX, 0.5, 0.1), None);
    assert_eq!(sequential::n_bernstein(u64::MAX, 0.5, 0.1), None);
    assert_eq!(sequential::first_look(1e-15, 0.1), None);
    assert_eq!(sequential::first_look(1e-300, 0.1), None);
    let o = psicert(&["plan", "--target", "1e-300", "--delta", "1e-300", "--allow", "18446744073709551615"]);
    ok(&o);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("P[event] < 1e-300") && text.contains("delta = 1e-300"), "{text}");
    assert_eq!(text.matches("more than 10^15").count(), 4, "{text}");
    assert!(!text.contains("confidence 1 and") && !text.contains("00000000000"), "{text}");
    // A target no budget reaches: one look, at the budget.
    let r = sequential::decide(1e-15, 0.1, 1000, bernoulli(0.5, 7)).unwrap();
    assert_eq!(r.looks.len(), 1);
    assert_eq!((r.looks[0].rollouts, r.decision), (1000, Decision::Refuted));
}

/// `plan` and the first look against exact sample sizes (scripts/plan_fixture.py, 60-digit
/// sums): never fewer rollouts than the exact count, at most round-off more, over k ∈ {0, 1, 5,
/// 100}, ε from 1e-15 to 1 − 2⁻⁵³ and δ from the smallest double to 1 − 1e-12 — the strict rule
/// P[Bin(n, ε) ≤ k] < δ, so an exact tie (ε = δ = ½ at n = 1) does not certify.
#[test]
fn plan_against_exact_sample_sizes() {
    let text = include_str!("../fixtures/plan.csv");
    let parse = |x: &str| (x != "none").then(|| x.parse::<u64>().unwrap());
    // Exact or larger, by at most round-off; "more than 10^15" only where the exact count is there.
    let check = |ours: Option<u64>, exact: Option<u64>, what: &str| match (ours, exact) {
        (Some(a), Some(b)) => assert!(a >= b && a - b <= 1 + b / 1_000_000_000_000, "{what}: {a} vs exact {b}"),
        (None, Some(b)) => {
            assert!(b >= sequential::PLAN_LIMIT - sequential::PLAN_LIMIT / 1_000_000_000_000, "{what}: none vs {b}")
        }
        (Some(a), None) => panic!("{what}: {a}, exactly more than 10^15"),
        (None, None) => {}
    };
    let mut cases = 0;
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.starts_with("k,")) {
        let f: Vec<&str> = line.split(',').collect();
        let (k, eps, delta): (u64, f64, f64) = (f[0].parse().unwrap(), f[1].parse().unwrap(), f[2].parse().unwrap());
        let what = format!("k = {k}, ε = {eps:e}, δ = {delta:e}");
        check(sequential::n_clopper_pearson(k, eps, delta), parse(f[3]), &what);
        check(sequential::first_look(eps, delta), parse(f[4]), &format!("{what}: first look"));
        cases += 1;
    }
    assert!(cases >= 160, "{cases} cases");
    assert_eq!(sequential::n_clopper_pearson(0, 0.5, 0.5), Some(2), "the tie at n = 1 does not certify");
    // Bernstein and Hoeffding from ln δ: finite at the smallest double (2/δ overflows there).
    assert_eq!(sequential::n_hoeffding(0, 0.5, 5e-324), Some(1491));
    assert!(sequential::n_bernstein(0, 0.5, 5e-324).is_some());
}

#[test]
fn sequential_stops_early_when_p_is_far_from_the_target() {
    let r = sequential::decide(0.01, 0.001, 10_000_000, bernoulli(0.0001, 1)).unwrap();
    assert_eq!(r.decision, Decision::Certified);
    assert!(r.rollouts_used <= 4 * sequential::first_look(0.01, 0.001).unwrap(), "{}", r.rollouts_used);
    let r = sequential::decide(0.01, 0.001, 10_000_000, bernoulli(0.2, 2)).unwrap();
    assert_eq!(r.decision, Decision::Refuted);
    assert!(r.rollouts_used <= sequential::first_look(0.01, 0.001).unwrap());
    // The δ spent over all looks stays below δ.
    let r = sequential::decide(0.01, 0.001, 10_000_000, bernoulli(0.0099, 3)).unwrap();
    assert!(r.looks.iter().map(|l| l.delta).sum::<f64>() < 0.001);
    assert!(r.looks.windows(2).all(|w| w[1].rollouts == 2 * w[0].rollouts || w[1].rollouts == 10_000_000));
}

#[test]
fn certify_command_records_its_looks() {
    let dir = tmpdir("certify");
    let out = dir.join("seq.json");
    let o = psicert(&[
        "certify",
        "--backend",
        "cpu",
        "-q",
        "--preset",
        "crossing",
        "--set",
        "event=violation",
        "--set",
        "calibration_rollouts=200",
        "--target",
        "0.01",
        "--delta",
        "0.001",
        "--out",
        out.to_str().unwrap(),
    ]);
    ok(&o);
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(j["sequential"]["decision"], "certified");
    assert!(!j["sequential"]["looks"].as_array().unwrap().is_empty());
    assert_eq!(
        j["sequential"]["rollouts_used"],
        j["sequential"]["looks"].as_array().unwrap().last().unwrap()["rollouts"]
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("decision: Certified"));
    let o = psicert(&["certify", "--target", "2", "--delta", "0.1"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--target 2"));
}

#[test]
fn plan_matches_the_closed_form_at_zero_events() {
    for (eps, delta) in [(1e-4, 1e-6), (0.01, 0.05), (0.1, 0.1)] {
        let n = sequential::n_clopper_pearson(0, eps, delta).unwrap();
        let exact = (delta.ln() / (1.0 - eps).ln()).ceil() as u64;
        assert!(n.abs_diff(exact) <= 1, "ε = {eps}, δ = {delta}: {n} vs {exact}");
        assert!(psicert::stats::clopper_pearson_upper(0, n, delta) < eps);
        assert!(psicert::stats::clopper_pearson_upper(0, n - 1, delta) >= eps);
        // Clopper–Pearson needs the fewest, Hoeffding the most.
        let b = sequential::n_bernstein(0, eps, delta).unwrap();
        let h = sequential::n_hoeffding(0, eps, delta).unwrap();
        assert!(n < b && b < h, "{n} {b} {h}");
    }
    let o = psicert(&["plan", "--target", "1e-4", "--delta", "1e-6", "--allow", "2"]);
    ok(&o);
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.contains("Clopper-Pearson") && text.contains("Bernstein") && text.contains("Hoeffding"));
}

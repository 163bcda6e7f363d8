//! Replay: one rollout step by step, and the replay check's sample of distinct rollouts.

use crate::common::*;

/// The replay check replays distinct rollouts, never more than the run has, spread over the
/// groups and the reference batch, and its bound counts what it replayed.
#[test]
fn replay_check_samples_distinct_rollouts() {
    use psicert::{replay::replay_blocks, run::REFERENCE_BASE};
    for (groups, refs, wanted) in
        [(5000u64, 100_000u64, 256u64), (2200, 500, 10_000), (100, 37, 99_999_999_999), (31, 0, 5), (64, 64, 128)]
    {
        let blocks = replay_blocks(1, groups, refs, wanted);
        let mut all: Vec<u64> = blocks.iter().flat_map(|r| r.clone()).collect();
        assert_eq!(all.len() as u64, wanted.min(groups + refs), "({groups}, {refs}, {wanted})");
        assert!(all.iter().all(|&p| p < groups || (REFERENCE_BASE..REFERENCE_BASE + refs).contains(&p)));
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len() as u64, wanted.min(groups + refs), "({groups}, {refs}, {wanted}): a rollout twice");
    }
    // Spread: a small sample of a large run reaches both batches, and another seed picks others.
    let a = replay_blocks(1, 5000, 100_000, 2048);
    assert!(a.iter().any(|r| r.start < 5000) && a.iter().any(|r| r.start >= REFERENCE_BASE));
    assert_ne!(a, replay_blocks(2, 5000, 100_000, 2048));

    // A request beyond the run's size replays each of its rollouts once.
    let sc = psicert::Scenario { groups: 4, per_group: 10, reference_rollouts: 30, ..psicert::Scenario::default() }
        .valid()
        .unwrap();
    let cert = psicert::run_fixed(&psicert::CpuBackend, &sc).unwrap();
    let plan = psicert::replay::ReplayPlan { sample: 10_000, strict: false };
    let check = psicert::replay::replay_check(&psicert::CpuBackend, &cert, plan).unwrap();
    assert_eq!((check.requested, check.sample), (10_000, 70));
    assert_eq!(check.disagreement_upper, psicert::stats::clopper_pearson_upper(check.disagreements, 70, sc.delta));
}

/// A replay check whose sample differed from f64 by more than the band the run's re-simulation
/// assumed says so in the report (and `exceeds_band`); within the band, nothing is said.
#[test]
fn a_sample_beyond_the_band_is_reported() {
    let sc = psicert::Scenario { groups: 2, per_group: 10, reference_rollouts: 30, ..psicert::Scenario::default() }
        .valid()
        .unwrap();
    let mut cert = psicert::run_fixed(&psicert::CpuBackend, &sc).unwrap();
    let plan = psicert::replay::ReplayPlan { sample: 8, strict: false };
    let mut check = psicert::replay::replay_check(&psicert::CpuBackend, &cert, plan).unwrap();
    // The cpu backend's band is 0 (nothing is re-simulated): no claim to exceed.
    assert_eq!(check.band, 0.0);
    for (difference, band, warned) in
        [(3e-2, 2e-2, true), (1e-3, 2e-2, false), (f64::NAN, 1e-4, true), (5e-5, 1e-4, false)]
    {
        (check.max_margin_difference, check.band) = (difference, band);
        cert.replay_check = Some(check.clone());
        let text = psicert::report::table(&cert);
        assert_eq!(check.exceeds_band(), warned, "{difference} vs {band}");
        assert_eq!(text.contains("WARNING: the largest margin difference"), warned, "{text}");
        assert!(!warned || text.contains("--replay-check strict"), "{text}");
    }
}

#[test]
fn replay_shows_the_first_event() {
    let dir = tmpdir("replay");
    let csv = dir.join("r.csv");
    // A violating rollout: no disturbance margin, large noise.
    let o = psicert(&[
        "replay",
        "--preset",
        "crossing",
        "--set",
        "robust_margin=false",
        "--set",
        "w_bar=0.3",
        "--set",
        "calibration_rollouts=100",
        "--rollout",
        "5",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    ok(&o);
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.contains("rollout 5 (group 0"), "{text}");
    assert_eq!(text.lines().filter(|l| l.trim_start().starts_with(char::is_numeric)).count(), 51);
    assert!(text.contains("violation (h̃ < 0):           first at step 20, pair 0-1"), "{text}");
    assert!(text.contains("collision (distance < 1):   first at step 20, pair 0-1"));
    assert!(text.contains("Z = 0.000000"));
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(rows.lines().filter(|l| !l.starts_with('#')).count(), 1 + 51 * 2);
    // Any index, the reference batch's included.
    ok(&psicert(&["replay", "--rollout", "9223372036854775808", "--set", "calibration_rollouts=100"]));
}

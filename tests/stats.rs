//! The bounds of SPEC §5: formula-determined values, the pairwise variance, Clopper–Pearson
//! reference values, and coverage on synthetic data of known probability.

use psicert::stats::*;
use rand::prelude::*;
use rand::rngs::StdRng;

#[test]
fn formula_determined_numbers() {
    // Hoeffding at P = 50, δ = 0.1: sqrt(ln 20 / 100) = 0.173082 (the paper prints 0.173).
    let eps_h = hoeffding_eps(50, 0.1);
    assert!((eps_h - (20f64.ln() / 100.0).sqrt()).abs() < 1e-15);
    assert!((eps_h - 0.17308).abs() < 5e-6, "{eps_h}");
    // Scenario bound at d_k = 0: ln 10 / 50 = 0.04605 (the paper prints 0.046).
    let eps_s = scenario_eps(0, 50, 0.1);
    assert!((eps_s - 0.04605).abs() < 5e-6, "{eps_s}");
    assert!((scenario_eps(1, 50, 0.1) - eps_s - 0.02).abs() < 1e-15);
    // Empirical Bernstein with σ̂² = 0: 7 ln 20 / (3 · 49).
    assert!((bernstein_eps(0.0, 50, 0.1) - 7.0 * 20f64.ln() / 147.0).abs() < 1e-15);
}

/// σ̂² by its definition (paper eq. 11): the sum over unordered pairs.
fn pairwise_by_definition(x: &[f64]) -> f64 {
    let p = x.len() as f64;
    let mut s = 0.0;
    for i in 0..x.len() {
        for j in i + 1..x.len() {
            s += (x[i] - x[j]).powi(2);
        }
    }
    s / (p * (p - 1.0))
}

#[test]
fn pairwise_variance_closed_form() {
    let mut rng = StdRng::seed_from_u64(5);
    for c in 0..=50usize {
        let mut x: Vec<f64> = (0..50).map(|i| f64::from(u8::from(i < c))).collect();
        x.shuffle(&mut rng);
        let direct = pairwise_by_definition(&x);
        assert!((direct - pairwise_variance(c as u64, 50)).abs() < 1e-15, "c = {c}");
    }
}

#[test]
fn clopper_pearson_reference_values() {
    // ../shared/DEPS.md: (c, n, δ) → one-sided upper bound.
    for (c, n, delta, expected) in [
        (1u64, 50u64, 0.1, 0.075580598845331),
        (1, 1_000_000, 0.05, 4.74385563820681e-6),
        (5, 1_000_000, 0.1, 9.274654070255773e-6),
    ] {
        let got = clopper_pearson_upper(c, n, delta);
        assert!(((got - expected) / expected).abs() < 1e-9, "({c}, {n}, {delta}): {got:e} vs {expected:e}");
        // Never anti-conservative beyond round-off.
        assert!(got >= expected * (1.0 - 1e-12), "({c}, {n}, {delta}): {got:e} < {expected:e}");
    }
}

#[test]
fn clopper_pearson_edges() {
    for p in [1u64, 2, 50, 1000, 1_000_000] {
        for delta in [0.01, 0.1, 0.5] {
            let cp0 = clopper_pearson_upper(0, p, delta);
            assert!((cp0 - (1.0 - delta.powf(1.0 / p as f64))).abs() < 1e-15);
            assert_eq!(clopper_pearson_upper(p, p, delta), 1.0);
            assert_eq!(clopper_pearson_lower(0, p, delta), 0.0);
        }
    }
    // Lower ≤ p̂ ≤ upper, and the bound rises with c.
    let mut last = 0.0;
    for c in 0..=50u64 {
        let (lo, hi) = clopper_pearson_interval(c, 50, 0.05);
        let u = clopper_pearson_upper(c, 50, 0.1);
        assert!(lo <= c as f64 / 50.0 && c as f64 / 50.0 <= hi, "c = {c}");
        assert!(u > last || c == 50);
        last = u;
    }
    // The defining equation at an interior point: P[Bin(50, u) ≤ 3] = δ.
    let u = clopper_pearson_upper(3, 50, 0.1);
    let cdf: f64 = (0..=3).map(|k| binom(50, k) * u.powi(k as i32) * (1.0 - u).powi(50 - k as i32)).sum();
    assert!((cdf - 0.1).abs() < 1e-12, "{cdf}");
}

fn binom(n: u64, k: u64) -> f64 {
    (0..k).map(|i| (n - i) as f64 / (i + 1) as f64).product()
}

/// Fraction of groups whose bound covers the true p must be ≥ 1 − δ up to sampling error
/// (three standard errors of the fraction over `groups`).
#[test]
fn coverage_on_bernoulli_data() {
    let (p_size, delta, groups) = (50u64, 0.1, 4000usize);
    let slack = 3.0 * (delta * (1.0 - delta) / groups as f64).sqrt();
    let mut rng = StdRng::seed_from_u64(11);
    for p_true in [0.005, 0.02, 0.1, 0.3, 0.6] {
        let (mut b, mut h, mut cp, mut lo_ok) = (0, 0, 0, 0);
        for _ in 0..groups {
            let c = (0..p_size).filter(|_| rng.random::<f64>() < p_true).count() as u64;
            let p_hat = c as f64 / p_size as f64;
            b += usize::from(p_hat + bernstein_eps(pairwise_variance(c, p_size), p_size, delta) >= p_true);
            h += usize::from(p_hat + hoeffding_eps(p_size, delta) >= p_true);
            cp += usize::from(clopper_pearson_upper(c, p_size, delta) >= p_true);
            lo_ok += usize::from(clopper_pearson_lower(c, p_size, delta) <= p_true);
        }
        for (name, n) in [("Bernstein", b), ("Hoeffding", h), ("Clopper-Pearson", cp), ("CP lower", lo_ok)] {
            let frac = n as f64 / groups as f64;
            assert!(frac >= 1.0 - delta - slack, "{name} at p = {p_true}: coverage {frac}");
        }
    }
}

/// The scenario bound bounds the probability that a new rollout falls below the scenario
/// optimum γ* = min(θ, min_p Z_p): with Z uniform on [0, 1] that probability is γ* itself.
#[test]
fn scenario_bound_coverage() {
    let (p_size, delta, theta, groups) = (50usize, 0.1, 0.1, 4000usize);
    let slack = 3.0 * (delta * (1.0 - delta) / groups as f64).sqrt();
    let mut rng = StdRng::seed_from_u64(12);
    let mut covered = 0;
    for _ in 0..groups {
        let z: Vec<f64> = (0..p_size).map(|_| rng.random::<f64>()).collect();
        let gamma = z.iter().copied().fold(theta, f64::min);
        covered += usize::from(scenario_eps(support_constraints(&z, theta), p_size as u64, delta) >= gamma);
    }
    assert!(covered as f64 / groups as f64 >= 1.0 - delta - slack);
}

#[test]
fn support_constraints_definition() {
    assert_eq!(support_constraints(&[0.5, 0.05, 0.3], 0.1), 1);
    assert_eq!(support_constraints(&[0.5, 0.05, 0.05], 0.1), 0); // tie: removing one changes nothing
    assert_eq!(support_constraints(&[0.5, 0.2, 0.3], 0.1), 0); // optimum is θ itself
}

#[test]
fn margin_score_definition() {
    assert_eq!(margin_score(true, [5.0], [10.0]), 0.0);
    assert_eq!(margin_score(false, [5.0, 2.0], [10.0, 10.0]), 0.2);
    assert_eq!(margin_score(false, [5.0], [2.0]), 1.0); // clamped
    assert_eq!(margin_score(false, [5.0], [0.0]), 1.0); // normaliser floored at ε_n
    assert_eq!(margin_score(false, [-1.0], [10.0]), 0.0);
}

#[test]
fn theorem2_bound_shape() {
    assert_eq!(theorem2_bound(0.0, 1.0, 1.0, 50, 1), 1.0);
    assert_eq!(theorem2_bound(-1.0, 1.0, 1.0, 50, 1), 1.0);
    let one = theorem2_bound(2.0, 0.01, 0.1, 50, 1);
    assert!((one - (-4.0f64 / (2.0 * 50.0 * 0.01 + (2.0 / 3.0) * 0.1 * 2.0)).exp()).abs() < 1e-15);
    assert!((theorem2_bound(2.0, 0.01, 0.1, 50, 3) - 3.0 * one).abs() < 1e-15);
    assert_eq!(theorem2_bound(2.0, 0.0, 0.0, 50, 3), 0.0);
}

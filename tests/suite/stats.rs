//! The bounds of docs/design.md §5: formula-determined values, the pairwise variance, Clopper–Pearson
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

/// ε_B, ε_H and ε_S from ln δ: finite down to the smallest double, where 2/δ and 1/δ overflow.
#[test]
fn deviations_hold_at_the_smallest_delta() {
    for delta in [1e-300f64, 1e-320, 5e-324] {
        let l2 = std::f64::consts::LN_2 - delta.ln();
        assert!((hoeffding_eps(50, delta) - (l2 / 100.0).sqrt()).abs() < 1e-15, "δ = {delta:e}");
        assert!((scenario_eps(1, 50, delta) - (1.0 - delta.ln()) / 50.0).abs() < 1e-15, "δ = {delta:e}");
        let b = bernstein_eps(0.25, 50, delta);
        assert!(b.is_finite() && (b - ((0.5 * l2 / 50.0).sqrt() + 7.0 * l2 / 147.0)).abs() < 1e-12, "δ = {delta:e}");
    }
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

/// The committed fixture (scripts/clopper_pearson_fixture.py, 50-digit arithmetic): psicert's
/// bounds are never on the wrong side of the exact value and within 1e-11 relative of it (in
/// absolute terms below the normal range), δ from 5e-324 to 1 − 1e-12.
#[test]
fn clopper_pearson_against_high_precision_values() {
    let text = include_str!("../fixtures/clopper_pearson.csv");
    let (mut cases, mut worst_upper, mut worst_lower) = (0, (0.0f64, String::new()), (0.0f64, String::new()));
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.starts_with("c,")) {
        let f: Vec<&str> = line.split(',').collect();
        let (c, n, delta): (u64, u64, f64) = (f[0].parse().unwrap(), f[1].parse().unwrap(), f[2].parse().unwrap());
        let (upper, lower): (f64, f64) = (f[3].parse().unwrap(), f[4].parse().unwrap());
        let (upper_ceil, lower_floor): (f64, f64) = (f[5].parse().unwrap(), f[6].parse().unwrap());
        let (u, l) = (clopper_pearson_upper(c, n, delta), clopper_pearson_lower(c, n, delta));
        let case = format!("(c, n, δ) = ({c}, {n}, {delta:e})");
        assert!(u >= upper_ceil, "{case}: upper {u:e} below the exact {upper:e}");
        assert!(l <= lower_floor, "{case}: lower {l:e} above the exact {lower:e}");
        let ru = (u - upper) / upper;
        assert!(ru <= 1e-11, "{case}: upper {u:e} vs exact {upper:e} ({ru:e} relative)");
        // Below the normal range (δ near 5e-324 gives lower bounds there) a double has no
        // relative precision to speak of: there the error is judged in absolute terms.
        let rl = if lower == 0.0 {
            l
        } else if lower < 1e-290 {
            assert!(lower - l <= 1e-300, "{case}: lower {l:e} vs exact {lower:e}");
            0.0
        } else {
            (lower - l) / lower
        };
        assert!(rl <= 1e-11, "{case}: lower {l:e} vs exact {lower:e} ({rl:e} relative)");
        if ru > worst_upper.0 {
            worst_upper = (ru, case.clone());
        }
        if rl > worst_lower.0 {
            worst_lower = (rl, case);
        }
        cases += 1;
    }
    assert!(cases >= 200, "{cases} cases");
    eprintln!(
        "{cases} cases; largest relative error: upper {:.2e} at {}, lower {:.2e} at {}",
        worst_upper.0, worst_upper.1, worst_lower.0, worst_lower.1
    );
}

/// ln of an exact binomial coefficient (u128 products, exact for n ≤ 60).
fn ln_choose(n: u64, k: u64) -> f64 {
    let mut c: u128 = 1;
    for i in 0..k {
        c = c * u128::from(n - i) / u128::from(i + 1);
    }
    (c as f64).ln()
}

/// ln Σ eˣ over the terms, without overflow.
fn ln_sum(terms: impl Iterator<Item = f64>) -> f64 {
    let t: Vec<f64> = terms.collect();
    let m = t.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + t.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Both tails against the direct sum of exact terms (small n, every k, p from 1e-300 to
/// 1 − 1e-12): each tail is a sum of positive terms there, so no cancellation on either side.
#[test]
fn binomial_tails_match_direct_sums() {
    let mut ps: Vec<f64> = (1..100).map(|i| f64::from(i) / 100.0).collect();
    ps.extend([1e-300, 1e-100, 1e-20, 1e-12, 1e-6, 1e-3, 0.999, 1.0 - 1e-6, 1.0 - 1e-12]);
    for n in [1u64, 2, 3, 7, 20, 60] {
        for &p in &ps {
            let term = |i: u64| ln_choose(n, i) + i as f64 * p.ln() + (n - i) as f64 * (-p).ln_1p();
            for k in 0..n {
                let t = ln_tails(k, n, p);
                let le = ln_sum((0..=k).map(term));
                let gt = ln_sum((k + 1..=n).map(term));
                // Direct sums carry ~n ulps per term: compare to 1e-12 absolute in the log.
                let tol = 1e-12 * (1.0 + le.abs().max(gt.abs()));
                assert!((t.ln_le - le).abs() <= tol, "P[Bin({n}, {p:e}) ≤ {k}]: ln {} vs {le}", t.ln_le);
                assert!((t.ln_gt - gt).abs() <= tol, "P[Bin({n}, {p:e}) > {k}]: ln {} vs {gt}", t.ln_gt);
            }
        }
    }
}

/// Shape over the whole domain, n to 10¹²: lower ≤ c/n ≤ upper for δ ≤ ½, and the upper bound
/// rises with c and falls with n.
#[test]
fn clopper_pearson_shape_at_large_n() {
    let mut rng = StdRng::seed_from_u64(21);
    for _ in 0..300 {
        let n = 10f64.powf(rng.random_range(0.0..12.0)) as u64 + 1;
        let c = match rng.random_range(0..4) {
            0 => rng.random_range(0..=n.min(5)),
            1 => n - rng.random_range(0..=n.min(5)),
            _ => rng.random_range(0..=n),
        };
        let delta = 10f64.powf(rng.random_range(-15.0..-0.31));
        let (l, u) = (clopper_pearson_lower(c, n, delta), clopper_pearson_upper(c, n, delta));
        let p_hat = c as f64 / n as f64;
        assert!(l <= p_hat && p_hat <= u, "({c}, {n}, {delta:e}): [{l:e}, {u:e}] misses {p_hat:e}");
        // (Where the bound rounds to 1 it can rise no further.)
        if c < n && u < 1.0 {
            assert!(clopper_pearson_upper(c + 1, n, delta) > u, "({c}, {n}, {delta:e}): not rising in c");
            assert!(clopper_pearson_upper(c, n + n / 2 + 1, delta) < u, "({c}, {n}, {delta:e}): not falling in n");
        }
    }
}

/// The cases where the old direct sum underflowed: 491 of 500 (CP was 0.7747) and the p_ref
/// interval of 548 of 1000 (it excluded 0.548).
#[test]
fn clopper_pearson_where_the_sum_underflowed() {
    let u = clopper_pearson_upper(491, 500, 0.1);
    assert!(u >= 0.989_106_977_770_989_2 && u - 0.989_106_977_770_989_2 < 1e-12, "{u}");
    let (lo, hi) = clopper_pearson_interval(548, 1000, 0.05);
    assert!(lo < 0.548 && 0.548 < hi, "[{lo}, {hi}]");
    // At 10¹⁰ rollouts and a rate near ½ (where (1 − p)ⁿ is 10^(−3·10⁹)).
    let (lo, hi) = clopper_pearson_interval(5_000_000_000, 10_000_000_000, 1e-6);
    assert!(lo < 0.5 && 0.5 < hi && hi - lo < 1e-4, "[{lo}, {hi}]");
}

/// The σ² of Theorem 2 takes ‖∇h_ij‖² over the whole state: checked against a numerical
/// gradient of h_ij(x) = ‖x_i − x_j‖² − d_s² for three agents in R³.
#[test]
fn theorem2_sigma2_uses_the_full_state_gradient() {
    let mut rng = StdRng::seed_from_u64(31);
    let x: Vec<f64> = (0..9).map(|_| rng.random_range(-3.0..3.0)).collect();
    let h = |x: &[f64]| (0..3).map(|d| (x[d] - x[3 + d]).powi(2)).sum::<f64>() - 1.0; // pair (0, 1)
    let mut grad2 = 0.0;
    for v in 0..9 {
        let (mut up, mut down) = (x.clone(), x.clone());
        up[v] += 1e-6;
        down[v] -= 1e-6;
        grad2 += ((h(&up) - h(&down)) / 2e-6).powi(2);
    }
    let r2 = h(&x) + 1.0;
    let (w_bar, dt) = (0.03, 0.1);
    let expected = 4.0 * w_bar * w_bar * grad2 * dt * dt;
    let got = theorem2_sigma2(w_bar, r2, dt);
    assert!(((got - expected) / expected).abs() < 1e-8, "{got} vs {expected}");
    assert!((grad2 / r2 - 8.0).abs() < 1e-8);
}

#[test]
fn clopper_pearson_edges() {
    for p in [1u64, 2, 50, 1000, 1_000_000] {
        for delta in [0.01, 0.1, 0.5] {
            let cp0 = clopper_pearson_upper(0, p, delta);
            let exact = -(delta.ln() / p as f64).exp_m1();
            assert!(cp0 >= exact && cp0 - exact < 1e-14 * exact, "{cp0} vs {exact}");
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
    // The defining equation at an interior point: P[Bin(50, u) ≤ 3] = δ, from just above.
    let u = clopper_pearson_upper(3, 50, 0.1);
    let cdf: f64 = (0..=3).map(|k| ln_choose(50, k).exp() * u.powi(k as i32) * (1.0 - u).powi(50 - k as i32)).sum();
    assert!(cdf <= 0.1 && cdf > 0.1 - 1e-12, "{cdf}");
}

/// Fraction of groups whose bound covers the true p must be ≥ 1 − δ up to sampling error
/// (three standard errors of the fraction over `groups`).
#[test]
fn coverage_on_bernoulli_data() {
    let (delta, groups) = (0.1, 4000usize);
    let slack = 3.0 * (delta * (1.0 - delta) / groups as f64).sqrt();
    let mut rng = StdRng::seed_from_u64(11);
    for (p_size, p_true) in
        [(50u64, 0.005), (50, 0.02), (50, 0.1), (50, 0.3), (50, 0.6), (50, 0.9), (50, 0.99), (500, 0.002), (500, 0.95)]
    {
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

/// Table II's paired interval on Δp̂_v at its own size, R = 100 rollouts a ψ, where
/// discordance is rare (a t-interval covered 80–86% there) and where it is not: at least 95%
/// coverage, simulated pair by pair.
#[test]
fn paired_interval_covers_at_table2_size() {
    let mut rng = StdRng::seed_from_u64(13);
    let trials = 4000;
    let floor = 0.95 - 3.0 * (0.95f64 * 0.05 / trials as f64).sqrt();
    for (q10, q01) in [(0.01, 0.0), (0.02, 0.0), (0.01, 0.01), (0.03, 0.01), (0.2, 0.1), (0.5, 0.0)] {
        let mut covered = 0;
        for _ in 0..trials {
            let (mut a, mut b) = (0u64, 0u64);
            for _ in 0..100 {
                let u: f64 = rng.random();
                a += u64::from(u < q10);
                b += u64::from(u >= q10 && u < q10 + q01);
            }
            let (lo, hi) = paired_difference_interval(a, b, 100, 0.95);
            covered += usize::from(lo <= q10 - q01 && q10 - q01 <= hi);
        }
        let rate = covered as f64 / trials as f64;
        assert!(rate >= floor, "q10 = {q10}, q01 = {q01}: coverage {rate}");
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

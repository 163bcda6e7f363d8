//! Margins, events and bounds of SPEC §5 — pure functions, each citing its source.

use statrs::distribution::{Beta, ContinuousCDF};

/// ε_n, the floor of the normaliser in Z_p (SPEC §5).
pub const EPS_N: f64 = 1e-9;

/// The margin-aware score Z_p (paper eq. 9): 0 for a violating rollout, else
/// clamp(min_ij hmin_ij / max(H_ij, ε_n), 0, 1).
pub fn margin_score(violated: bool, hmin: impl IntoIterator<Item = f64>, norm: impl IntoIterator<Item = f64>) -> f64 {
    if violated {
        return 0.0;
    }
    let z = hmin.into_iter().zip(norm).map(|(h, n)| h / n.max(EPS_N)).fold(f64::INFINITY, f64::min);
    if z.is_nan() {
        0.0
    } else {
        z.clamp(0.0, 1.0)
    }
}

/// σ̂² = (1/(P(P−1))) Σ_{i<j} (X_i − X_j)² = c (P − c) / (P (P − 1)) for c events in P
/// Bernoulli trials (paper eq. 11; the pair sum counts the c (P − c) unlike pairs).
pub fn pairwise_variance(c: u64, p: u64) -> f64 {
    let (c, p) = (c as f64, p as f64);
    c * (p - c) / (p * (p - 1.0))
}

/// Empirical Bernstein deviation (paper Theorem 3; Maurer & Pontil 2009, Thm 11):
/// ε_B = sqrt(2 σ̂² ln(2/δ) / P) + 7 ln(2/δ) / (3 (P − 1)).
pub fn bernstein_eps(variance: f64, p: u64, delta: f64) -> f64 {
    let l = (2.0 / delta).ln();
    let p = p as f64;
    (2.0 * variance * l / p).sqrt() + 7.0 * l / (3.0 * (p - 1.0))
}

/// Hoeffding deviation ε_H = sqrt(ln(2/δ) / (2P)) (as printed in the paper's Table I).
pub fn hoeffding_eps(p: u64, delta: f64) -> f64 {
    ((2.0 / delta).ln() / (2.0 * p as f64)).sqrt()
}

/// Scenario bound ε_S = (d_k + ln(1/δ)) / P (Campi & Garatti 2008, as used in the paper).
pub fn scenario_eps(support: usize, p: u64, delta: f64) -> f64 {
    (support as f64 + (1.0 / delta).ln()) / p as f64
}

/// Support constraints of "maximise γ s.t. γ ≤ Z_p ∀p, γ ≤ θ": removing a rollout changes the
/// optimum only when it alone attains the minimum and that minimum is below θ.
pub fn support_constraints(z: &[f64], theta: f64) -> usize {
    let min = z.iter().copied().fold(f64::INFINITY, f64::min);
    let at_min = z.iter().filter(|&&v| v == min).count();
    usize::from(at_min == 1 && min < theta)
}

/// Finds the root of a monotone `f` on [0, 1] by bisection to adjacent floats, returning the end
/// of the bracket on the side `keep_upper` asks for (so a bound never errs anti-conservatively).
fn bisect(f: impl Fn(f64) -> f64, increasing: bool, keep_upper: bool) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..2000 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        let above = f(mid) > 0.0;
        if above == increasing {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    if keep_upper {
        hi
    } else {
        lo
    }
}

/// P[Bin(n, p) ≤ k]. Where n·p is moderate the pmf is summed by its recurrence from
/// (1 − p)^n, accurate to ~k ulps; elsewhere it is the survival function of Beta(k + 1, n − k)
/// at p, whose relative error reaches ~1e-10 at n = 10⁶ (enough to be anti-conservative in the
/// tenth digit, hence the direct sum where it is feasible).
pub fn binomial_cdf(k: u64, n: u64, p: f64) -> f64 {
    if k >= n || p <= 0.0 {
        return 1.0;
    }
    if p >= 1.0 {
        return 0.0;
    }
    let (nf, ratio) = (n as f64, p / (1.0 - p));
    if nf * p < 600.0 && k < 100_000 {
        let mut term = (nf * (-p).ln_1p()).exp();
        let mut sum = term;
        for i in 0..k {
            term *= (nf - i as f64) / (i as f64 + 1.0) * ratio;
            sum += term;
        }
        return sum.min(1.0);
    }
    Beta::new((k + 1) as f64, (n - k) as f64).expect("valid Beta parameters").sf(p)
}

/// One-sided Clopper–Pearson upper bound: the p at which P[Bin(n, p) ≤ c] = δ; 1 when c = n;
/// the closed form 1 − δ^(1/n) at c = 0. Solved by bisection on the forward CDF (statrs'
/// inverse Beta is anti-conservative for large n: ../shared/DEPS.md), keeping the upper end.
pub fn clopper_pearson_upper(c: u64, n: u64, delta: f64) -> f64 {
    if c >= n {
        return 1.0;
    }
    if c == 0 {
        return 1.0 - delta.powf(1.0 / n as f64);
    }
    bisect(|p| binomial_cdf(c, n, p) - delta, false, true)
}

/// One-sided Clopper–Pearson lower bound: the p at which P[Bin(n, p) ≥ c] = δ; 0 when c = 0.
pub fn clopper_pearson_lower(c: u64, n: u64, delta: f64) -> f64 {
    if c == 0 {
        return 0.0;
    }
    if c >= n {
        return delta.powf(1.0 / n as f64);
    }
    bisect(|p| (1.0 - binomial_cdf(c - 1, n, p)) - delta, true, false)
}

/// Two-sided Clopper–Pearson interval of confidence 1 − δ (δ/2 in each tail).
pub fn clopper_pearson_interval(c: u64, n: u64, delta: f64) -> (f64, f64) {
    (clopper_pearson_lower(c, n, delta / 2.0), clopper_pearson_upper(c, n, delta / 2.0))
}

/// The paper's Theorem 2 bound, union over the pairs:
/// min(1, pairs · exp(−h_min² / (2 K σ² + (2/3) c h_min))); 1 (vacuous) when h_min ≤ 0.
pub fn theorem2_bound(h_min: f64, sigma2: f64, c: f64, steps: usize, pairs: usize) -> f64 {
    if h_min.is_nan() || h_min <= 0.0 {
        return 1.0;
    }
    let denom = 2.0 * steps as f64 * sigma2 + (2.0 / 3.0) * c * h_min;
    if denom <= 0.0 {
        return 0.0;
    }
    (pairs as f64 * (-h_min * h_min / denom).exp()).min(1.0)
}

//! Margins, events and bounds of docs/design.md §5 — pure functions, each citing its source.

mod binomial;

pub use binomial::{certifies_ln, clopper_pearson_lower_ln, clopper_pearson_upper_ln, ln_tails, refutes_ln, Tails};

/// ε_n, the floor of the normaliser in Z_p (docs/design.md §5).
pub(crate) const EPS_N: f64 = 1e-9;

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

/// ln(2/δ) = ln 2 − ln δ, which stays finite for every δ > 0 (2/δ overflows below ~1e-308).
fn ln_two_over(delta: f64) -> f64 {
    std::f64::consts::LN_2 - delta.ln()
}

/// Empirical Bernstein deviation (paper Theorem 3; Maurer & Pontil 2009, Thm 11):
/// ε_B = sqrt(2 σ̂² ln(2/δ) / P) + 7 ln(2/δ) / (3 (P − 1)).
pub fn bernstein_eps(variance: f64, p: u64, delta: f64) -> f64 {
    let l = ln_two_over(delta);
    let p = p as f64;
    (2.0 * variance * l / p).sqrt() + 7.0 * l / (3.0 * (p - 1.0))
}

/// Hoeffding deviation ε_H = sqrt(ln(2/δ) / (2P)) (as printed in the paper's Table I).
pub fn hoeffding_eps(p: u64, delta: f64) -> f64 {
    (ln_two_over(delta) / (2.0 * p as f64)).sqrt()
}

/// Scenario bound ε_S = (d_k + ln(1/δ)) / P (Campi & Garatti 2008, as used in the paper), with
/// ln(1/δ) = −ln δ.
pub fn scenario_eps(support: usize, p: u64, delta: f64) -> f64 {
    (support as f64 - delta.ln()) / p as f64
}

/// Support constraints of "maximise γ s.t. γ ≤ Z_p ∀p, γ ≤ θ": removing a rollout changes the
/// optimum only when it alone attains the minimum and that minimum is below θ.
pub fn support_constraints(z: &[f64], theta: f64) -> usize {
    let min = z.iter().copied().fold(f64::INFINITY, f64::min);
    let at_min = z.iter().filter(|&&v| v == min).count();
    usize::from(at_min == 1 && min < theta)
}

/// One-sided Clopper–Pearson upper bound at level δ ∈ (0, 1): the p at which
/// P[Bin(n, p) ≤ c] = δ, never below the exact value (1 when c = n).
pub fn clopper_pearson_upper(c: u64, n: u64, delta: f64) -> f64 {
    clopper_pearson_upper_ln(c, n, delta.ln())
}

/// One-sided Clopper–Pearson lower bound at level δ ∈ (0, 1): the p at which
/// P[Bin(n, p) ≥ c] = δ, never above the exact value (0 when c = 0).
pub fn clopper_pearson_lower(c: u64, n: u64, delta: f64) -> f64 {
    clopper_pearson_lower_ln(c, n, delta.ln())
}

/// Two-sided Clopper–Pearson interval of confidence 1 − δ (δ/2 in each tail, ln δ − ln 2).
pub fn clopper_pearson_interval(c: u64, n: u64, delta: f64) -> (f64, f64) {
    let side = delta.ln() - std::f64::consts::LN_2;
    (clopper_pearson_lower_ln(c, n, side), clopper_pearson_upper_ln(c, n, side))
}

/// A two-sided interval on a paired difference of two rates over the same n trials,
/// p_a − p_b = q₁₀ − q₀₁ (q₁₀: the probability of the event under a and not b, q₀₁ the reverse),
/// at `confidence`, conservative: the exact Clopper–Pearson bounds on q₁₀ and q₀₁ at
/// (1 − confidence)/4 each side, so that all four hold together with probability at least
/// `confidence` (union bound), and then the difference lies in
/// [lower(q₁₀) − upper(q₀₁), upper(q₁₀) − lower(q₀₁)]. (A t-interval on the ±1/0 differences
/// covers far less where discordance is rare.) `a_only`, `b_only`: the two discordant counts.
pub fn paired_difference_interval(a_only: u64, b_only: u64, n: u64, confidence: f64) -> (f64, f64) {
    if n == 0 {
        return (-1.0, 1.0);
    }
    let side = (1.0 - confidence).ln() - 2.0 * std::f64::consts::LN_2;
    let (lo10, hi10) = (clopper_pearson_lower_ln(a_only, n, side), clopper_pearson_upper_ln(a_only, n, side));
    let (lo01, hi01) = (clopper_pearson_lower_ln(b_only, n, side), clopper_pearson_upper_ln(b_only, n, side));
    ((lo10 - hi01).max(-1.0), (hi10 - lo01).min(1.0))
}

/// σ² of the paper's Theorem 2 (eq. 18), σ² = 4 w̄² sup‖∇h_ij‖² s², with the gradient taken over
/// the whole state x ∈ R^{Nn} as the paper does: h_ij depends on x_i and x_j only, with ∂h/∂x_i =
/// 2d and ∂h/∂x_j = −2d, so ‖∇h_ij‖² = 8 r² and σ² = 32 w̄² r²_max s². `step` s is Δt in the
/// velocity noise form and 1 in the displacement form. It bounds the conditional variance of the
/// noise increment s·2dᵀ(w_i − w_j), whose square is at most 16 w̄² r² s² (docs/design.md).
pub fn theorem2_sigma2(w_bar: f64, max_r2: f64, step: f64) -> f64 {
    let grad2 = 8.0 * max_r2;
    4.0 * w_bar * w_bar * grad2 * step * step
}

/// The paper's Theorem 2 bound, union over the pairs:
/// min(1, pairs · exp(−h_min² / (2 K σ² + (2/3) c h_min))); 1 (vacuous) when h_min ≤ 0 or a
/// constant is not finite.
pub fn theorem2_bound(h_min: f64, sigma2: f64, c: f64, steps: usize, pairs: usize) -> f64 {
    if !h_min.is_finite() || h_min <= 0.0 || !sigma2.is_finite() || !c.is_finite() {
        return 1.0;
    }
    let denom = 2.0 * steps as f64 * sigma2 + (2.0 / 3.0) * c * h_min;
    if denom <= 0.0 {
        return 0.0;
    }
    (pairs as f64 * (-h_min * h_min / denom).exp()).min(1.0)
}

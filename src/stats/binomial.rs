//! The binomial tail P[Bin(n, p) ≤ k] over the whole domain (n up to 2⁵³, any k, any p in
//! (0, 1)), and the Clopper–Pearson bounds solved from it (docs/design.md §5.2).
//!
//! Everything is carried as a logarithm, so nothing underflows: the tail that lies away from the
//! mean is the probability mass at its first point — Loader's saddle-point form, exact to a few
//! ulps for any n — times Didonato and Morris's continued fraction of the incomplete beta
//! function (or, where that tail has few terms, their direct sum); the other tail is its
//! complement, computed without cancellation because the first is at most about 2/3. Each
//! evaluation carries a bound on its own rounding error, and every bound is taken on the
//! conservative side of it.

/// ln 2π.
const LN_2PI: f64 = 1.837_877_066_409_345_5;
const EPS: f64 = f64::EPSILON;

/// Stirling's error ln n! − ln(√(2πn) (n/e)ⁿ) for an integer n ≥ 1 (Loader 2000): a table to
/// n = 15 (computed to 25 digits), the asymptotic series beyond, each accurate to an ulp.
fn stirlerr(n: f64) -> f64 {
    const TABLE: [f64; 16] = [
        0.0,
        0.081_061_466_795_327_26,
        0.041_340_695_955_409_3,
        0.027_677_925_684_998_34,
        0.020_790_672_103_765_093,
        0.016_644_691_189_821_193,
        0.013_876_128_823_070_748,
        0.011_896_709_945_891_77,
        0.010_411_265_261_972_096,
        0.009_255_462_182_712_733,
        0.008_330_563_433_362_87,
        0.007_573_675_487_951_841,
        0.006_942_840_107_209_53,
        0.006_408_994_188_004_207,
        0.005_951_370_112_758_847_5,
        0.005_554_733_551_962_801,
    ];
    const S0: f64 = 1.0 / 12.0;
    const S1: f64 = 1.0 / 360.0;
    const S2: f64 = 1.0 / 1260.0;
    const S3: f64 = 1.0 / 1680.0;
    const S4: f64 = 1.0 / 1188.0;
    if n <= 15.0 {
        return TABLE[n as usize];
    }
    let nn = n * n;
    if n > 500.0 {
        (S0 - S1 / nn) / n
    } else if n > 80.0 {
        (S0 - (S1 - S2 / nn) / nn) / n
    } else if n > 35.0 {
        (S0 - (S1 - (S2 - S3 / nn) / nn) / nn) / n
    } else {
        (S0 - (S1 - (S2 - (S3 - S4 / nn) / nn) / nn) / nn) / n
    }
}

/// The deviance term x ln(x/m) + m − x (Loader 2000), given d = x − m exactly as the caller
/// knows it and ln m: near x = m by the series in v = d/(x + m), which does not cancel.
fn bd0(x: f64, m: f64, d: f64, ln_m: f64) -> f64 {
    if d.abs() < 0.1 * (x + m) {
        let v = d / (x + m);
        let mut s = d * v;
        let mut ej = 2.0 * x * v;
        let v2 = v * v;
        for j in 1..1000u32 {
            ej *= v2;
            let next = s + ej / f64::from(2 * j + 1);
            if next == s {
                break;
            }
            s = next;
        }
        s
    } else if m > 0.0 && (d / m).is_finite() {
        // x ln(x/m) − d with ln(x/m) = ln(1 + d/m): relative accuracy in each term.
        x * (d / m).ln_1p() - d
    } else {
        // m underflowed: only the logarithm stays finite.
        x * (x.ln() - ln_m) - d
    }
}

/// A probability p with the numbers every evaluation needs: q = 1 − p and both logarithms,
/// each accurate to an ulp (q from p by Sterbenz's lemma when p ≥ ½, ln q by ln_1p below).
#[derive(Clone, Copy, Debug)]
struct Prob {
    p: f64,
    q: f64,
    ln_p: f64,
    ln_q: f64,
}

impl Prob {
    fn new(p: f64) -> Self {
        let q = 1.0 - p;
        let ln_q = if p < 0.5 { (-p).ln_1p() } else { q.ln() };
        Self { p, q, ln_p: p.ln(), ln_q }
    }

    /// From q = 1 − p, exact where p is near 1 and p itself cannot carry q's digits (p then off
    /// by at most half an ulp of itself: a relative perturbation, which every evaluation allows).
    fn from_q(q: f64) -> Self {
        if q > 0.5 {
            return Self::new(1.0 - q);
        }
        Self { p: 1.0 - q, q, ln_p: (-q).ln_1p(), ln_q: q.ln() }
    }

    /// `x` moved outwards by `ulps` units of the smaller of p and q (`up`: towards 1): where p
    /// is above ½ the move is made on q, which holds the digits there.
    fn nudged(x: f64, ulps: u64, up: bool) -> Self {
        if x < 0.5 {
            Self::new(nudge(x, ulps, up))
        } else {
            Self::from_q(nudge(1.0 - x, ulps, !up))
        }
    }
}

/// ln P[Bin(n, p) = k] by Loader's saddle-point form (exact in the log to a few ulps of its
/// terms, for every n).
fn ln_pmf(k: u64, n: u64, pr: Prob) -> f64 {
    if k == 0 {
        return n as f64 * pr.ln_q;
    }
    if k == n {
        return n as f64 * pr.ln_p;
    }
    let (nf, kf, rf) = (n as f64, k as f64, (n - k) as f64);
    let (np, nq) = (nf * pr.p, nf * pr.q);
    // k − np = nq − (n − k): the two deviances share one difference, taken from the smaller of
    // p and q (so its rounding is a perturbation of p by well under an ulp).
    let d = if pr.p < 0.5 { kf - np } else { nq - rf };
    let ln_n = nf.ln();
    let lc =
        stirlerr(nf) - stirlerr(kf) - stirlerr(rf) - bd0(kf, np, d, ln_n + pr.ln_p) - bd0(rf, nq, -d, ln_n + pr.ln_q);
    // ln(2π k (n − k) / n), from integers (no 1 − k/n to cancel).
    let lf = LN_2PI + kf.ln() + rf.ln() - ln_n;
    lc - 0.5 * lf
}

/// Didonato and Morris's continued fraction for I_x(a, b) (ACM TOMS 708, `bfrac`), written with
/// λ = (a + b)y − b ≥ 0 given by the caller from the accurate y = 1 − x, so that no partial
/// denominator cancels near the mean: I_x(a, b) = xᵃ yᵇ / B(a, b) · r. Returns r and the steps;
/// r is NaN if it has not settled after `MAX_STEPS` (about √n steps are needed near the mean, so
/// that takes n far beyond 2⁵³), which every caller treats as "not shown to hold".
fn beta_frac(a: f64, b: f64, x: f64, y: f64, lambda: f64) -> (f64, u64) {
    let c = lambda + 1.0;
    let c0 = b / a;
    let c1 = 1.0 / a + 1.0;
    let yp1 = y + 1.0;
    let (mut n, mut p, mut s) = (0.0f64, 1.0f64, a + 1.0);
    let (mut an, mut bn, mut anp1, mut bnp1) = (0.0f64, 1.0f64, 1.0f64, c / c1);
    let mut r = c1 / c;
    loop {
        n += 1.0;
        let t = n / a;
        let w = n * (b - n) * x;
        let e = a / s;
        let alpha = p * (p + c0) * e * e * (w * x);
        let e = (1.0 + t) / (c1 + t + t);
        let beta = n + w / s + e * (c + n * yp1);
        p = 1.0 + t;
        s += 2.0;
        let t = alpha * an + beta * anp1;
        an = anp1;
        anp1 = t;
        let t = alpha * bn + beta * bnp1;
        bn = bnp1;
        bnp1 = t;
        let r0 = r;
        r = anp1 / bnp1;
        if (r - r0).abs() <= EPS * r || !r.is_finite() {
            return (r, n as u64);
        }
        if n >= MAX_STEPS {
            return (f64::NAN, n as u64);
        }
        an /= bnp1;
        bn /= bnp1;
        anp1 = r;
        bnp1 = 1.0;
    }
}

/// Steps after which the continued fraction gives up (about a second).
const MAX_STEPS: f64 = (1u64 << 27) as f64;

/// ln(1 − eˡ) for l ≤ 0, without cancellation on either side of l = −ln 2.
fn ln_1m_exp(l: f64) -> f64 {
    if l > -std::f64::consts::LN_2 {
        (-l.exp_m1()).ln()
    } else {
        (-l.exp()).ln_1p()
    }
}

/// Both tails of Bin(n, p) at k, as logarithms, with a bound on the rounding error of each.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tails {
    /// ln P[X ≤ k].
    pub ln_le: f64,
    /// ln P\[X > k\].
    pub ln_gt: f64,
    /// A bound on |error| of either logarithm (absolute, so a relative bound on the tails). Where
    /// the rounding inside an evaluation amounts to evaluating at p(1 + η), |η| a few ulps (n·p,
    /// for one), it is not counted here: the bounds cover it by moving outwards by more ulps.
    pub err: f64,
}

/// Σᵢ pmf(i)/pmf(first) for i from `first` away from the mode (`down`: first, first − 1, …, 0;
/// else first, first + 1, …, n), and the terms summed. The caller starts on the far side of the
/// mode, so the ratio r of successive terms is below 1 and falls further: the sum stops once what
/// is left (at most t·r/(1 − r)) is below an ulp of it.
fn tail_sum(first: u64, n: u64, pr: Prob, down: bool) -> (f64, u64) {
    let (mut sum, mut t, mut i, mut terms) = (1.0f64, 1.0f64, first, 1u64);
    loop {
        let r = if down {
            if i == 0 {
                break;
            }
            i as f64 * pr.q / ((n - i + 1) as f64 * pr.p)
        } else {
            if i == n {
                break;
            }
            (n - i) as f64 * pr.p / ((i + 1) as f64 * pr.q)
        };
        t *= r;
        sum += t;
        terms += 1;
        i = if down { i - 1 } else { i + 1 };
        if t * r <= 0.25 * EPS * sum * (1.0 - r) {
            break;
        }
    }
    (sum, terms)
}

/// Below this value of 1 − x the tail is summed term by term rather than by the continued
/// fraction: the sum then has few terms (about n(1 − x) at most) and is exact to an ulp a term.
const DIRECT_BELOW: f64 = 0.01;

/// ln P[Bin(n, p) ≤ k] and ln P[Bin(n, p) > k] for any n ≥ 1, k and p ∈ [0, 1].
pub fn ln_tails(k: u64, n: u64, p: f64) -> Tails {
    assert!((0.0..=1.0).contains(&p), "binomial tail at p = {p}: p must be in [0, 1]");
    tails_at(k, n, Prob::new(p))
}

fn tails_at(k: u64, n: u64, pr: Prob) -> Tails {
    let certain = |below: bool| Tails {
        ln_le: if below { 0.0 } else { f64::NEG_INFINITY },
        ln_gt: if below { f64::NEG_INFINITY } else { 0.0 },
        err: 0.0,
    };
    if k >= n || pr.p == 0.0 {
        return certain(true);
    }
    if pr.q == 0.0 {
        return certain(false);
    }
    let p = pr.p;
    let (kf, nf) = (k as f64, n as f64);
    // The tail away from the mean is computed; the other is its complement. With λ = (n + 1)p −
    // (k + 1): P[X > k] = I_p(k + 1, n − k) when λ ≤ 0, P[X ≤ k] = I_q(n − k, k + 1) when λ > 0.
    let lambda = (nf + 1.0) * p - (kf + 1.0);
    let upper_small = lambda <= 0.0;
    let (first, x, y) = if upper_small { (k + 1, p, pr.q) } else { (k, pr.q, p) };
    let lpmf = ln_pmf(first, n, pr);
    let (ln_ratio, work) = if y < DIRECT_BELOW {
        let (sum, terms) = tail_sum(first, n, pr, !upper_small);
        (sum.ln(), terms)
    } else {
        // xᵃ yᵇ / B(a, b) = a · y · pmf(first) for both (a = first's distance from its end + 1).
        let (a, b) = if upper_small { (kf + 1.0, (n - k) as f64) } else { ((n - k) as f64, kf + 1.0) };
        let (r, steps) = beta_frac(a, b, x, y, lambda.abs());
        (a.ln() + y.ln() + r.ln(), steps)
    };
    let small = lpmf + ln_ratio;
    // Rounding: a few ulps per term of the log pmf (which grow with its size), one per step of
    // the fraction or term of the sum; doubled for the complement (the small tail is below about
    // 2/3, so ln(1 − T) moves by at most twice what ln T does).
    let err = 2.0 * EPS * (64.0 + 16.0 * lpmf.abs() + 8.0 * work as f64);
    let other = ln_1m_exp(small.min(0.0));
    if upper_small {
        Tails { ln_le: other, ln_gt: small, err }
    } else {
        Tails { ln_le: small, ln_gt: other, err }
    }
}

/// `x` moved `ulps` floats up (towards 1) or down (towards 0), within [0, 1].
fn nudge(x: f64, ulps: u64, up: bool) -> f64 {
    if up {
        if x >= 1.0 {
            1.0
        } else {
            f64::from_bits(x.to_bits() + ulps).min(1.0)
        }
    } else if x <= 0.0 {
        0.0
    } else {
        f64::from_bits(x.to_bits().saturating_sub(ulps))
    }
}

/// Ulps every bound is moved outwards: the round-off of the closed forms (≤ 3 ulps) and the
/// relative perturbation of p or q inside an evaluation (a few ulps; see [`Tails::err`]).
const OUTWARD_ULPS: u64 = 8;

/// A bound p moved `OUTWARD_ULPS` + `extra` ulps outwards (`up`: towards 1), the move made on
/// q = 1 − p where p is above ½ and rounded outwards back to p, so that a bound near 1 does not
/// jump to 1.
fn outward(pr: Prob, up: bool, extra: u64) -> f64 {
    let ulps = OUTWARD_ULPS + extra;
    if pr.p < 0.5 {
        return nudge(pr.p, ulps, up);
    }
    let q = nudge(pr.q, ulps, !up);
    let p = 1.0 - q;
    // 1 − p is exact here (Sterbenz): step p once more where the rounding went inwards.
    match (up, 1.0 - p) {
        (true, r) if r > q => nudge(p, 1, true),
        (false, r) if r < q => nudge(p, 1, false),
        _ => p,
    }
}

/// Ulps of relative error that e^x carries beyond its own rounding when x = ln δ / n comes with a
/// few ulps of its own (from ln δ): an absolute error of about 5ε|x| in x, so 5|x| ulps of e^x
/// (at ln δ = −690, δ = 1e-300, some 3 500), taken as 6|x|.
fn exp_ulps(x: f64) -> u64 {
    (6.0 * x.abs()).ceil() as u64
}

/// ln δ as the tests below compare with it, moved by its own rounding (a few ulps of itself,
/// from the caller's ln) to the strict side, and ln(1 − δ) from it for the complement form.
#[derive(Clone, Copy, Debug)]
struct Level {
    ln_delta: f64,
    /// ln(1 − δ), and whether the condition is tested on the complementary tail: where δ > ½ the
    /// tail at the root is 1 − (1 − δ), whose rounding is relative to 1 and not to 1 − δ, so
    /// P[tail] ≤ δ is tested as P[other tail] ≥ 1 − δ, which keeps the error relative to 1 − δ.
    ln_one_minus: f64,
    complement: bool,
}

impl Level {
    fn new(ln_delta: f64) -> Self {
        let complement = ln_delta > -std::f64::consts::LN_2;
        let ln_one_minus = if complement { ln_1m_exp(ln_delta) } else { f64::NAN };
        Self { ln_delta: ln_delta * (1.0 + 4.0 * EPS), ln_one_minus: ln_one_minus * (1.0 - 4.0 * EPS), complement }
    }

    /// f ≤ 0 exactly where the tail with logarithm `tail` (its complement `other`, both off by at
    /// most `err`) is surely at most δ: ln tail + err − ln δ, or ln(1 − δ) − (ln other − err).
    fn excess(&self, tail: f64, other: f64, err: f64) -> f64 {
        if self.complement {
            self.ln_one_minus - (other - err)
        } else {
            tail + err - self.ln_delta
        }
    }
}

/// The boundary of a monotone condition on p ∈ [0, 1]: `f(p)` (with its derivative in ln p) is
/// ≤ 0 exactly on the valid side of the root — above it when `f` decreases, below it when it
/// increases. Returns the point of the valid side nearest to the root that was evaluated:
/// Newton steps in ln p, bisection of the bracket's bit patterns when a step leaves the bracket
/// or stalls, until Newton's step or the bracket is below 1e-15 relative.
fn conservative_root(f: impl Fn(f64) -> (f64, f64), decreasing: bool, guess: f64) -> f64 {
    // f(bad) > 0 ≥ f(good); the ends are valid by the caller's choice of f.
    let (mut bad, mut good) = if decreasing { (0.0f64, 1.0f64) } else { (1.0f64, 0.0f64) };
    let between = |x: f64, a: f64, b: f64| x > a.min(b) && x < a.max(b);
    let mid = |a: f64, b: f64| f64::from_bits(a.to_bits() / 2 + b.to_bits() / 2 + (a.to_bits() & b.to_bits() & 1));
    let mut p = if between(guess, bad, good) { guess } else { mid(bad, good) };
    let mut width = f64::INFINITY;
    for _ in 0..300 {
        let (v, slope) = f(p);
        if v <= 0.0 {
            good = p;
        } else {
            bad = p;
        }
        let step = -v / slope;
        if good > 0.0 && good < 1.0 && (good - bad).abs() <= 1e-15 * good.max(bad) {
            break;
        }
        let newton = p * step.exp();
        // (A tiny step far from the root — where the condition is steep, as the complementary
        // tail's is far out — is no convergence: the bracket's bisection takes over.)
        let converged = step.is_finite() && step.abs() < 1e-15 && v.abs() < 1e-3;
        let next = if converged {
            // Newton has the root to round-off: step just past it into the valid side.
            let past = if decreasing { p * (1.0 + 4e-15) } else { p * (1.0 - 4e-15) };
            if v <= 0.0 {
                break;
            }
            past
        } else if step.is_finite() && between(newton, bad, good) && (good - bad).abs() < 0.75 * width {
            newton
        } else {
            mid(bad, good)
        };
        width = (good - bad).abs();
        if !between(next, bad, good) {
            break;
        }
        p = next;
    }
    good
}

/// One-sided Clopper–Pearson upper bound from ln δ: the p at which P[Bin(n, p) ≤ c] = δ,
/// rounded up past the error of the tail; 1 when c ≥ n.
pub fn clopper_pearson_upper_ln(c: u64, n: u64, ln_delta: f64) -> f64 {
    assert!(ln_delta < 0.0, "Clopper-Pearson bound at ln delta = {ln_delta}: delta must be in (0, 1)");
    if c >= n {
        return 1.0;
    }
    if c == 0 {
        // (1 − p)ⁿ = δ: q = δ^(1/n), p = −expm1(ln δ / n), each exact to an ulp of itself.
        let x = ln_delta / n as f64;
        let q = x.exp();
        let pr = if q < 0.5 { Prob::from_q(q) } else { Prob::new(-x.exp_m1()) };
        return outward(pr, true, exp_ulps(x));
    }
    let level = Level::new(ln_delta);
    let f = |p: f64| {
        let t = ln_tails(c, n, p);
        // d ln P[X ≤ c] / d ln p = −n p pmf_{n−1}(c) / P[X ≤ c]; that of −ln P[X > c] is
        // P[X ≤ c] / P[X > c] times it.
        let slope = -(((n as f64).ln() + p.ln() + ln_pmf(c, n - 1, Prob::new(p))) - t.ln_le).exp();
        let slope = if level.complement { slope * (t.ln_le - t.ln_gt).exp() } else { slope };
        (level.excess(t.ln_le, t.ln_gt, t.err), slope)
    };
    let guess = ((c + 1) as f64 / (n + 1) as f64).min(0.5 + 0.5 * c as f64 / n as f64);
    outward(Prob::new(conservative_root(f, true, guess)), true, 0)
}

/// One-sided Clopper–Pearson lower bound from ln δ: the p at which P[Bin(n, p) ≥ c] = δ,
/// rounded down past the error of the tail; 0 when c = 0.
pub fn clopper_pearson_lower_ln(c: u64, n: u64, ln_delta: f64) -> f64 {
    assert!(ln_delta < 0.0, "Clopper-Pearson bound at ln delta = {ln_delta}: delta must be in (0, 1)");
    if c == 0 {
        return 0.0;
    }
    if c >= n {
        // pⁿ = δ: p = δ^(1/n), q = −expm1(ln δ / n), each exact to an ulp of itself.
        let x = ln_delta / n as f64;
        let p = x.exp();
        let pr = if p < 0.5 { Prob::new(p) } else { Prob::from_q(-x.exp_m1()) };
        return outward(pr, false, exp_ulps(x));
    }
    let level = Level::new(ln_delta);
    let f = |p: f64| {
        let t = ln_tails(c - 1, n, p);
        // d ln P[X ≥ c] / d ln p = n p pmf_{n−1}(c − 1) / P[X ≥ c]; that of −ln P[X < c] is
        // P[X ≥ c] / P[X < c] times it.
        let slope = (((n as f64).ln() + p.ln() + ln_pmf(c - 1, n - 1, Prob::new(p))) - t.ln_gt).exp();
        let slope = if level.complement { slope * (t.ln_gt - t.ln_le).exp() } else { slope };
        (level.excess(t.ln_gt, t.ln_le, t.err), slope)
    };
    let guess = c as f64 / (n + 1) as f64;
    outward(Prob::new(conservative_root(f, false, guess)), false, 0)
}

/// Whether c events in n trials certify P < ε at level δ: the exact test P_ε[X ≤ c] < δ,
/// decided on the strict side of the tail's error (so a tie, or a case within round-off of one,
/// does not certify) — the condition under which the Clopper–Pearson upper bound is below ε, at
/// the cost of one tail instead of a root.
pub fn certifies_ln(c: u64, n: u64, target: f64, ln_delta: f64) -> bool {
    if c >= n {
        return false;
    }
    if c == 0 {
        // (1 − ε)ⁿ < δ, in logarithms: n ln(1 − ε) carries at most 3 ulps of rounding.
        let v = n as f64 * Prob::new(target).ln_q;
        return v * (1.0 - 4.0 * EPS) < ln_delta * (1.0 + 4.0 * EPS);
    }
    // Below ε by the perturbation an evaluation may carry, so that P at ε itself is covered.
    let t = tails_at(c, n, Prob::nudged(target, OUTWARD_ULPS, false));
    Level::new(ln_delta).excess(t.ln_le, t.ln_gt, t.err) < 0.0
}

/// Whether c events in n trials refute P < ε at level δ: the exact test P_ε[X ≥ c] < δ, on the
/// strict side of the tail's error — the condition under which the Clopper–Pearson lower bound
/// is above ε.
pub fn refutes_ln(c: u64, n: u64, target: f64, ln_delta: f64) -> bool {
    if c == 0 {
        return false;
    }
    if c >= n {
        // εⁿ < δ.
        let v = n as f64 * Prob::new(target).ln_p;
        return v * (1.0 - 4.0 * EPS) < ln_delta * (1.0 + 4.0 * EPS);
    }
    // Above ε by the perturbation an evaluation may carry.
    let t = tails_at(c - 1, n, Prob::nudged(target, OUTWARD_ULPS, true));
    Level::new(ln_delta).excess(t.ln_gt, t.ln_le, t.err) < 0.0
}

//! exp in f64, written so that it vectorises over rollout lanes (no libm call, no branch),
//! and used by every f64 path, so the scalar loop and the lane-batched loop agree bit for bit.
//!
//! Cody–Waite reduction x = k ln 2 + r, |r| ≤ ln 2 / 2, then the Taylor series of e^r to degree
//! 13 (truncation below 5e-18 relative) by Estrin's scheme, then 2^k through the exponent bits. Accuracy: a few
//! ulp. Results below 2^−1022 (x < −708) are flushed to 0; x > 709.7 gives +∞; NaN stays NaN.

const LOG2E: f64 = std::f64::consts::LOG2_E;
/// ln 2 split so that k · LN2_HI is exact for |k| < 2²¹ (fdlibm's constants).
const LN2_HI: f64 = 0.693_147_180_369_123_8;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// 2⁵² + 2⁵¹: adding it rounds to an integer (ties to even) and leaves k in the low bits.
const ROUNDER: f64 = 6_755_399_441_055_744.0;
/// Below this e^x is subnormal: flushed to zero.
const UNDERFLOW: f64 = -708.0;
/// Above this e^x overflows.
const OVERFLOW: f64 = 709.782_712_893_384;

/// 1/j! for j = 0 … 13.
const INV_FACT: [f64; 14] = [
    1.0,
    1.0,
    0.5,
    0.16666666666666666,
    0.041666666666666664,
    0.008333333333333333,
    0.001388888888888889,
    0.0001984126984126984,
    2.48015873015873e-05,
    2.7557319223985893e-06,
    2.755731922398589e-07,
    2.505210838544172e-08,
    2.08767569878681e-09,
    1.6059043836821613e-10,
];

/// e^x of one value (`exp_lanes` on one lane): a scene's barriers, the tests of accuracy.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    exp_lanes(&[x])[0]
}

/// e^x of each lane. Every stage is its own loop over the lanes, free of branches, so that each
/// compiles to one vector instruction.
#[inline(always)]
pub fn exp_lanes<const L: usize>(x: &[f64; L]) -> [f64; L] {
    // Loops rather than `array::map`, which is not always inlined.
    let mut xc = [0.0; L];
    let mut t = [0.0; L];
    for l in 0..L {
        xc[l] = x[l].clamp(UNDERFLOW, OVERFLOW);
        t[l] = xc[l] * LOG2E + ROUNDER;
    }
    let mut r = [0.0; L];
    for l in 0..L {
        let k = t[l] - ROUNDER;
        r[l] = (xc[l] - k * LN2_HI) - k * LN2_LO;
    }
    // Estrin's scheme: a tree of depth 4 instead of Horner's chain of 13 dependent steps (the
    // exp is on the critical path of every step).
    let c = &INV_FACT;
    let mut p = [0.0; L];
    for l in 0..L {
        let r1 = r[l];
        let r2 = r1 * r1;
        let r4 = r2 * r2;
        let r8 = r4 * r4;
        let q0 = c[0] + c[1] * r1;
        let q1 = c[2] + c[3] * r1;
        let q2 = c[4] + c[5] * r1;
        let q3 = c[6] + c[7] * r1;
        let q4 = c[8] + c[9] * r1;
        let q5 = c[10] + c[11] * r1;
        let q6 = c[12] + c[13] * r1;
        let s0 = q0 + q1 * r2;
        let s1 = q2 + q3 * r2;
        let s2 = q4 + q5 * r2;
        p[l] = (s0 + s1 * r4) + (s2 + q6 * r4) * r8;
    }
    let mut y = [0.0; L];
    for l in 0..L {
        // The low bits of t hold k (two's complement); shifted into the exponent field they
        // give 2^k.
        let scale = f64::from_bits((t[l].to_bits() << 52).wrapping_add(1023 << 52));
        y[l] = p[l] * scale;
    }
    for l in 0..L {
        y[l] = if x[l] < UNDERFLOW {
            0.0
        } else if x[l] > OVERFLOW {
            f64::INFINITY
        } else {
            y[l]
        };
    }
    y
}

#[cfg(test)]
mod tests {
    use super::exp;

    #[test]
    fn matches_libm_to_a_few_ulp() {
        let mut worst = 0.0f64;
        let mut x = -708.0;
        while x < 709.0 {
            let (a, b) = (exp(x), x.exp());
            worst = worst.max(((a - b) / b).abs());
            x += 0.013_7;
        }
        for i in 0..100_000 {
            let x = -(i as f64) * 1e-4;
            let (a, b) = (exp(x), x.exp());
            worst = worst.max(((a - b) / b).abs());
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
    }

    #[test]
    fn lanes_match_libm() {
        // Against the platform's exp (an independent implementation), lane by lane: within two
        // ulps where libm's result is normal, flushed to 0 below e^(−708).
        let x = [-0.0, -1e-300, -0.5, -3.7, -100.0, -707.99, -708.01, -1e4];
        let y = super::exp_lanes(&x);
        for l in 0..8 {
            let want = x[l].exp();
            if x[l] < -708.0 {
                assert_eq!(y[l], 0.0, "lane {l}");
            } else {
                assert!((y[l] - want).abs() <= 2.0 * f64::EPSILON * want, "lane {l}: {} vs {want}", y[l]);
            }
        }
        assert!(super::exp_lanes(&[f64::NAN; 8])[3].is_nan());
    }

    #[test]
    fn edges() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-0.0), 1.0);
        assert_eq!(exp(-709.0), 0.0);
        assert_eq!(exp(-1e300), 0.0);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp(710.0), f64::INFINITY);
        assert_eq!(exp(f64::INFINITY), f64::INFINITY);
        assert!(exp(f64::NAN).is_nan());
        assert!(exp(-707.9) > 0.0);
        assert!((exp(1.0) - std::f64::consts::E).abs() <= 2.0 * f64::EPSILON * std::f64::consts::E);
    }
}

//! Lane arrays: one f64 per rollout of a batch, `[f64; L]`. Every helper is a loop over the
//! lanes with a straight-line body, so that once inlined and unrolled it is one vector
//! instruction (AVX-512, AVX2, or scalar code at L = 1) — and the same IEEE operations in the
//! same order at every width, which is what keeps the lane-batched and scalar loops identical.

/// A lane array from a per-lane expression.
#[inline(always)]
pub fn lanes<const L: usize>(f: impl Fn(usize) -> f64) -> [f64; L] {
    let mut r = [0.0; L];
    for l in 0..L {
        r[l] = f(l);
    }
    r
}

/// A per-lane condition as a bit mask (bit l for lane l; L ≤ 32).
#[inline(always)]
pub fn mask<const L: usize>(f: impl Fn(usize) -> bool) -> u32 {
    let mut m = 0u32;
    for l in 0..L {
        m |= u32::from(f(l)) << l;
    }
    m
}

/// One lane array per dimension (a loop: `array::from_fn` is not always inlined).
#[inline(always)]
pub fn per_dim<const D: usize, const L: usize>(f: impl Fn(usize) -> [f64; L]) -> [[f64; L]; D] {
    let mut r = [[0.0; L]; D];
    for e in 0..D {
        r[e] = f(e);
    }
    r
}

/// Σ_e a_e b_e per lane, summed from e = 0 like `qp::dot`.
#[inline(always)]
pub fn dot<const D: usize, const L: usize>(a: &[[f64; L]; D], b: &[[f64; L]; D]) -> [f64; L] {
    let mut s = lanes(|l| a[0][l] * b[0][l]);
    for e in 1..D {
        s = lanes(|l| s[l] + a[e][l] * b[e][l]);
    }
    s
}

/// a − b per dimension and lane.
#[inline(always)]
pub fn sub<const D: usize, const L: usize>(a: &[[f64; L]; D], b: &[[f64; L]; D]) -> [[f64; L]; D] {
    per_dim(|e| lanes(|l| a[e][l] - b[e][l]))
}

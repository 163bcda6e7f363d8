#!/usr/bin/env python3
"""Reference values of the one-sided Clopper-Pearson bounds, computed at 50 significant digits.

Writes tests/fixtures/clopper_pearson.csv: for each (c, n, delta), the exact upper bound (the p at
which P[Bin(n, p) <= c] = delta) and lower bound (the p at which P[Bin(n, p) >= c] = delta), and
the nearest doubles on the conservative side (the smallest double >= upper, the largest double
<= lower), which the tests compare with psicert's bounds.

Method, independent of psicert's (which uses Loader's saddle-point pmf and a continued fraction
in double precision): the tail away from the mode is summed term by term in mpmath at 50 digits,
starting from the pmf computed by loggamma; the other tail is its complement. The bound is solved
by Newton's method in ln p, guarded by a bracket, to 35 digits. Where mpmath's own incomplete beta
converges (tried for n <= 10^4, or c <= 10 or n - c <= 10), the tail at the root is recomputed with
it and must equal delta to 20 digits; the count of such checks is printed on stderr.

Usage: pip install mpmath==1.3.0; python3 scripts/clopper_pearson_fixture.py > tests/fixtures/clopper_pearson.csv
"""

import math
import sys

import mpmath as mp

mp.mp.dps = 50


def ln_pmf(i, n, p):
    return (mp.loggamma(n + 1) - mp.loggamma(i + 1) - mp.loggamma(n - i + 1)
            + i * mp.log(p) + (n - i) * mp.log1p(-p))


def tails(c, n, p):
    """(P[X <= c], P[X > c]) for 0 <= c < n: the tail away from the mode summed, the other 1 - it."""
    q = 1 - p
    mode = mp.floor((n + 1) * p)
    stop = mp.mpf(10) ** (-mp.mp.dps - 5)
    if c < mode:
        # P[X <= c]: terms i = c, c - 1, ..., 0 decrease.
        term = mp.exp(ln_pmf(c, n, p))
        total, i = term, c
        while i > 0:
            term *= i * q / ((n - i + 1) * p)
            total += term
            i -= 1
            if term < stop * total:
                break
        return total, 1 - total
    # P[X > c]: terms i = c + 1, ..., n decrease.
    i = c + 1
    term = mp.exp(ln_pmf(i, n, p))
    total = term
    while i < n:
        term *= (n - i) * p / ((i + 1) * q)
        total += term
        i += 1
        if term < stop * total:
            break
    return 1 - total, total


def solve(c, n, delta, upper, mirrored=False):
    """(p, q = 1 - p) of a bound: Newton in t = ln p on ln(tail) - ln(delta), with a bracket
    (lo, hi) kept in t. A bound
    above 1/2 is solved as 1 minus the other bound of the mirrored count (n - c events of
    probability q = 1 - p), so that a bound within 1e-50 of 1 keeps its digits in q."""
    ln_d = mp.log(delta)

    def g(t):
        p = mp.exp(t)
        le, gt = tails(c if upper else c - 1, n, p)
        tail = le if upper else gt
        # d tail / dp = -+ n pmf_{n-1}(c or c-1); in ln p: p * that / tail.
        k = c if upper else c - 1
        dens = n * mp.exp(ln_pmf(k, n - 1, p))
        slope = (-1 if upper else 1) * p * dens / tail
        return mp.log(tail) - ln_d, slope

    # A normal quantile for the first guess (|z|: for delta > 1/2 the bound lies on the other
    # side of c/n, and the bracket finds it from there).
    with mp.workdps(400):  # 1 - 2 delta keeps delta's digits down to 5e-324
        z = abs(float(mp.sqrt(2) * mp.erfinv(1 - 2 * delta)))
    phat = c / n
    centre = (c + z * z / 2) / (n + z * z)
    half = z * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) * n / (n + z * z)
    guess = centre + half if upper else centre - half
    if guess > 0.5 and not mirrored:
        q, p = solve(n - c, n, delta, not upper, True)
        return p, q
    guess = min(max(guess, 1e-300), 1 - 1e-16)
    lo, hi = mp.mpf(-2000), mp.mpf(0)  # ln p bracket; the root lies inside for these cases
    t = mp.log(mp.mpf(guess))
    for _ in range(400):
        v, s = g(t)
        # the tail decreases in p for the upper bound, increases for the lower
        if (v > 0) == upper:
            lo = t
        else:
            hi = t
        step = -v / s
        nt = t + step
        if not (lo < nt < hi):
            nt = (lo + hi) / 2
        if abs(nt - t) < mp.mpf(10) ** -36 or hi - lo < mp.mpf(10) ** -36:
            p = mp.exp(nt)
            return p, -mp.expm1(nt)
        t = nt
    raise RuntimeError(f"no convergence at {(c, n, delta, upper)}")


CHECKED = [0, 0]  # bounds recomputed with betainc, and those where betainc did not converge


def check_with_betainc(c, n, delta, pq, upper):
    p, q = pq
    try:
        if upper:
            tail = mp.betainc(n - c, c + 1, 0, q, regularized=True)
        else:
            tail = mp.betainc(c, n - c + 1, 0, p, regularized=True)
    except (ValueError, mp.libmp.NoConvergence):
        CHECKED[1] += 1
        return
    rel = abs(tail / delta - 1)
    assert rel < mp.mpf(10) ** -20, (c, n, delta, upper, rel)
    CHECKED[0] += 1


def as_double(x, up):
    f = float(x)
    if up and mp.mpf(f) < x:
        f = math.nextafter(f, math.inf)
    if not up and mp.mpf(f) > x:
        f = math.nextafter(f, -math.inf)
    return f


def bounds(c, n, delta):
    d = mp.mpf(delta)  # the double's exact value
    small = n <= 10**4 or c <= 10 or n - c <= 10  # where mpmath's betainc converges
    if c == n:
        upper = mp.mpf(1)
    elif c == 0:
        upper = -mp.expm1(mp.log(d) / n)
    else:
        pq = solve(c, n, d, True)
        upper = pq[0]
        if small:
            check_with_betainc(c, n, d, pq, True)
    if c == 0:
        lower = mp.mpf(0)
    elif c == n:
        lower = mp.exp(mp.log(d) / n)
    else:
        pq = solve(c, n, d, False)
        lower = pq[0]
        if small:
            check_with_betainc(c, n, d, pq, False)
    return upper, lower


def cases():
    ns = [1, 2, 3, 5, 10, 30, 50, 100, 777, 1000, 10**4, 10**5, 123456, 10**6, 10**7, 98765432,
          10**8, 10**9, 10**10, 10**12]
    deltas = [0.5, 0.1, 1e-3, 1e-6, 1e-9, 1e-15]
    # The edges of the level: delta above 1/2 up to 1 - 1e-12 (the bound then lies on the other
    # side of c/n) and down to the smallest double.
    edges = [0.9, 0.999, 1 - 1e-6, 1 - 1e-12, 1e-100, 1e-300, 5e-324]
    out = []
    for n in ns:
        cs = sorted({c for c in [0, 1, 2, 5, n // 2, (9 * n) // 10, (99 * n) // 100, n - 1, n] if 0 <= c <= n})
        for c in cs:
            interior = 10 < c < n - 10
            if n > 10**10 and interior:
                continue
            heavy = n >= 10**9 and interior
            for delta in ([0.5, 1e-3, 1e-15] if heavy else deltas + (edges if n <= 10**6 or not interior else [])):
                out.append((c, n, delta))
    return out


def main():
    w = sys.stdout.write
    w("# One-sided Clopper-Pearson bounds to 30 digits; made by scripts/clopper_pearson_fixture.py\n")
    w("# upper: P[Bin(n, p) <= c] = delta; lower: P[Bin(n, p) >= c] = delta; *_ceil / *_floor: the\n")
    w("# nearest double on the conservative side of the exact value\n")
    w("c,n,delta,upper,lower,upper_ceil,lower_floor\n")
    for c, n, delta in cases():
        upper, lower = bounds(c, n, delta)
        w(f"{c},{n},{delta!r},{mp.nstr(upper, 30)},{mp.nstr(lower, 30)},"
          f"{as_double(upper, True)!r},{as_double(lower, False)!r}\n")
        sys.stdout.flush()
    sys.stderr.write(f"{CHECKED[0]} bounds re-checked with mpmath.betainc, {CHECKED[1]} where it does not converge\n")


if __name__ == "__main__":
    main()

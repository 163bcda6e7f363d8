#!/usr/bin/env python3
"""Exact sample sizes of `psicert plan` (Clopper-Pearson) and of the first look of `certify`.

Writes tests/fixtures/plan.csv: for each (k, eps, delta), the smallest n with
P[Bin(n, eps) <= k] < delta (the strict rule of docs/design.md section 6), and the smallest n with
(1 - eps)^n < delta / 4 (the first look: zero events certifying at delta_0 / 2 = delta / 4), or
"none" where that n is beyond 10^15 (where psicert prints "more than 10^15").

Method, independent of psicert's: eps and delta are the doubles' exact values; the tail is the
direct sum of its k + 1 terms in mpmath at 60 significant digits (no term underflows there), and
n is found by doubling and bisection on that sum, which falls as n grows. An exact tie (the tail
equal to delta, as at eps = delta = 1/2, n = 1) is decided by the strict rule, and mpmath's binary
arithmetic sees such ties exactly.

Usage: pip install mpmath==1.3.0; python3 scripts/plan_fixture.py > tests/fixtures/plan.csv
"""

import sys

import mpmath as mp

mp.mp.dps = 60

LIMIT = 10**15


def tail(k, n, eps):
    """P[Bin(n, eps) <= k] as the sum of its terms."""
    if k >= n:
        return mp.mpf(1)
    q = 1 - eps
    term = q**n  # i = 0
    total = term
    for i in range(1, k + 1):
        term *= mp.mpf(n - i + 1) / i * eps / q
        total += term
    return total


def smallest_n(k, certifies):
    """The smallest n > k with certifies(n), or None beyond LIMIT (certifies is monotone)."""
    hi = max(k + 1, 2)
    while not certifies(hi):
        if hi >= LIMIT:
            return None
        hi = min(2 * hi, LIMIT)
    lo = max(hi // 2, k + 1)
    if certifies(lo):
        return lo
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if certifies(mid):
            hi = mid
        else:
            lo = mid
    return hi


def cases():
    ks = [0, 1, 5, 100]
    epss = [1e-15, 1e-6, 0.01, 0.5, 0.9, 0.9999999999999999]
    deltas = [5e-324, 1e-300, 1e-15, 0.1, 0.5, 0.999, 1 - 1e-12]
    return [(k, e, d) for k in ks for e in epss for d in deltas]


def main():
    w = sys.stdout.write
    w("# Exact Clopper-Pearson sample sizes; made by scripts/plan_fixture.py\n")
    w("# n: the smallest n with P[Bin(n, eps) <= k] < delta; first_look: the smallest n with\n")
    w("# (1 - eps)^n < delta / 4; none: beyond 10^15\n")
    w("k,eps,delta,n,first_look\n")
    first = {}
    for k, eps, delta in cases():
        e, d = mp.mpf(eps), mp.mpf(delta)
        n = smallest_n(k, lambda n: tail(k, n, e) < d)
        if (eps, delta) not in first:
            first[(eps, delta)] = smallest_n(0, lambda n: (1 - e) ** n < d / 4)
        show = lambda x: "none" if x is None else str(x)
        w(f"{k},{eps!r},{delta!r},{show(n)},{show(first[(eps, delta)])}\n")


if __name__ == "__main__":
    main()

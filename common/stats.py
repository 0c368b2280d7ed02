"""Intervals for evaluation figures: a rate out of n episodes, and two drivers' paired difference.

Ten or a hundred episodes give a rate with a wide interval; the evaluation reports say how wide.

- `wilson`: the Wilson score interval for a binomial proportion (Wilson 1927). Unlike the
  normal approximation p +- z sqrt(p(1-p)/n) it stays inside [0, 1] and does not collapse to a
  point at 0/n or n/n, the common cases for a good or a bad policy on a short evaluation.
- `paired_difference`: two drivers on the *same* episodes, success or not on each: the difference
  of their success rates with Newcombe's interval for paired proportions, method 10 of
  Newcombe (1998), "Improving the confidence interval for the difference between two binomial
  proportions based on paired data", Statistics in Medicine 17:2635-2650 (the "square-and-add"
  interval built from the Wilson intervals of the two margins, with the correlation estimate
  phi of the paired table; as in Fagerland, Lydersen & Laake, "Statistical Analysis of
  Contingency Tables", 2017, chapter 8). Pairing is what makes it narrow: episodes both drivers
  pass or both fail carry no information about the difference, only the discordant ones do.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Sequence


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence} must be in (0, 1)")
    return NormalDist().inv_cdf(0.5 + 0.5 * confidence)  # 0.95 -> 1.959964


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (lo, hi) for `successes` out of `n`:
    (k + z^2/2 -+ z sqrt(k (n - k) / n + z^2 / 4)) / (n + z^2)."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"successes={successes} out of n={n}: need n >= 1 and 0 <= successes <= n")
    z = _z(confidence)
    centre, half = successes + 0.5 * z * z, z * math.sqrt(successes * (n - successes) / n + 0.25 * z * z)
    lo = 0.0 if successes == 0 else (centre - half) / (n + z * z)  # exact ends: no rounding below 0 / above 1
    hi = 1.0 if successes == n else (centre + half) / (n + z * z)
    return lo, hi


def paired_table(first: Sequence[bool], second: Sequence[bool]) -> tuple[int, int, int, int]:
    """(both, first only, second only, neither) succeeded, episode by episode."""
    if len(first) != len(second) or not first:
        raise ValueError(f"paired outcomes need the same episodes: {len(first)} and {len(second)} given")
    both = sum(bool(a) and bool(b) for a, b in zip(first, second))
    only1 = sum(bool(a) and not b for a, b in zip(first, second))
    only2 = sum(bool(b) and not a for a, b in zip(first, second))
    return both, only1, only2, len(first) - both - only1 - only2


def paired_difference(first: Sequence[bool], second: Sequence[bool], confidence: float = 0.95) -> dict:
    """Success rate of `first` minus that of `second` on the same episodes, with Newcombe's
    method-10 interval. With the paired table a = both, b = first only, c = second only,
    d = neither, n = a+b+c+d: p1 = (a+b)/n, p2 = (a+c)/n, D = p1 - p2 = (b-c)/n; (l1, u1), (l2, u2)
    the Wilson intervals of p1 and p2; phi = C / sqrt((a+b)(c+d)(a+c)(b+d)) with C = ad - bc - n/2
    when ad - bc > n/2, 0 when 0 <= ad - bc <= n/2, ad - bc when negative (0 when a margin is 0);
      lo = D - sqrt((p1-l1)^2 - 2 phi (p1-l1)(u2-p2) + (u2-p2)^2)
      hi = D + sqrt((p2-l2)^2 - 2 phi (p2-l2)(u1-p1) + (u1-p1)^2)."""
    a, b, c, d = paired_table(first, second)
    n = a + b + c + d
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson(a + b, n, confidence)
    l2, u2 = wilson(a + c, n, confidence)
    margins = (a + b) * (c + d) * (a + c) * (b + d)
    cross = a * d - b * c
    corrected = cross - 0.5 * n if cross > 0.5 * n else 0.0 if cross >= 0 else cross
    phi = corrected / math.sqrt(margins) if margins else 0.0
    diff = (b - c) / n
    lo = diff - math.sqrt(max((p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2, 0.0))
    hi = diff + math.sqrt(max((p2 - l2) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1) + (u1 - p1) ** 2, 0.0))
    return {"diff": diff, "lo": max(lo, -1.0), "hi": min(hi, 1.0), "episodes": n, "both": a, "first_only": b,
            "second_only": c, "neither": d, "method": "newcombe-1998-10"}

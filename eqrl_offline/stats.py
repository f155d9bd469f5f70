"""Statistics shared by eval, the reports and the experiment drivers (no project imports)."""

from __future__ import annotations

import math


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion; it always holds successes / n (no rounding past it).

        centre = (p + z²/2n) / (1 + z²/n),  half = z √(p(1−p)/n + z²/4n²) / (1 + z²/n)
    """
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half)))


def relative_pct(value: float, ref: float) -> float:
    """100 · (value − ref) / ref, the "(−45.4 %)" of every table; 0 when ref is 0."""
    return 100.0 * (value - ref) / ref if ref else 0.0

"""Distribution quantiles the gates and the consistency checks share."""

from __future__ import annotations

import math
from statistics import NormalDist


def chi2_quantile(probability: float, dof: float) -> float:
    """The χ²(dof) quantile of ``probability`` (inf for 1), by Wilson-Hilferty; dof may be real.

    ``χ²_α(k) ≈ k (1 - 2/(9k) + z_α sqrt(2/(9k)))³`` with ``z_α`` the standard normal
    quantile. Upper tail: within 1 % for k >= 6 up to α = 0.999, 3.5 % for χ²₃(0.9999)
    (slightly large, i.e. a gate built on it lets a little more in). Lower tail, worse for
    few degrees of freedom: χ²₆(0.025) 1.206 against 1.237 (2.5 % low), χ²₃(0.025) 0.181
    against 0.216 (16 % low); the band of a mean over many samples (k in the tens and
    more) is within 1 %. 0 where the cube's base goes negative (tiny α).
    """
    if probability >= 1.0:
        return math.inf
    z = NormalDist().inv_cdf(probability)
    c = 2.0 / (9.0 * dof)
    return float(dof * max(1.0 - c + z * math.sqrt(c), 0.0) ** 3)

"""The statistics every comparison in docs/experiments/README.md uses, in one place
(tests/test_stats.py checks them against hand-computed values).

    wilson(k, n)             95 % Wilson score interval of a success rate k / n
    paired(a, b)             two policies on the same instances: step difference, who solved what
    mcnemar_exact(b, c)      two-sided exact McNemar p from the discordant counts
    paired_seeds(a, b)       two arms over the same seeds: mean difference, t interval, exact p
"""
import math

import numpy as np


def wilson(k: int, n: int, z: float = 1.96) -> tuple:
    """95 % Wilson score interval (lo, hi) of a binomial proportion k / n."""
    if n <= 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k = {k}, n = {n}")
    p, d = k / n, 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar test on the discordant pairs: b instances
    solved only by one policy, c only by the other; under no difference
    each discordant pair goes either way with probability 1/2."""
    n, k = b + c, min(b, c)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def paired(a: dict, b: dict) -> dict:
    """B against A on the same instances (evaluation rows with per-instance
    `steps` and `solved`): mean step difference B - A (a failed episode
    counts the limit, as average steps does) with its 95 % half-width, the
    instances only B / only A / both solved, and the exact McNemar p."""
    sa, sb = np.array(a["steps"]), np.array(b["steps"])
    ka, kb = np.array(a["solved"], bool), np.array(b["solved"], bool)
    if len(sa) != len(sb):
        raise ValueError(f"paired rows need the same instances, got {len(sa)} and {len(sb)}")
    d = sb - sa
    half = 1.96 * d.std(ddof=1) / math.sqrt(len(d)) if len(d) > 1 else float("nan")
    only_b, only_a = int((kb & ~ka).sum()), int((ka & ~kb).sum())
    return dict(steps_diff=float(d.mean()), steps_diff_ci=float(half), only_b=only_b,
                only_a=only_a, both=int((ka & kb).sum()), mcnemar_p=mcnemar_exact(only_b, only_a))


T_975 = {1: 12.706205, 2: 4.302653, 3: 3.182446, 4: 2.776445, 5: 2.570582, 6: 2.446912,
         7: 2.364624, 8: 2.306004, 9: 2.262157, 10: 2.228139, 11: 2.200985, 12: 2.178813,
         13: 2.160369, 14: 2.144787, 15: 2.131450, 16: 2.119905, 17: 2.109816, 18: 2.100922,
         19: 2.093024, 20: 2.085963, 21: 2.079614, 22: 2.073873, 23: 2.068658, 24: 2.063899,
         25: 2.059539, 26: 2.055529, 27: 2.051831, 28: 2.048407, 29: 2.045230, 30: 2.042272}
"""Student's t, 97.5 % quantile, by degrees of freedom, to six decimals (tests/test_stats.py
integrates the density to check every row)"""


def t_975(df: int) -> float:
    if df < 1:
        raise ValueError(f"need at least 1 degree of freedom, got {df}")
    return T_975[min(df, 30)]                  # past 30: the wider 30's


def t_half_width(values) -> float:
    """The 95 % t interval's half-width of the mean of `values` (at least two)."""
    values = np.asarray(values, float)
    return t_975(len(values) - 1) * float(values.std(ddof=1)) / math.sqrt(len(values))


def paired_seeds(a, b) -> dict:
    """Arm B against arm A, one number per seed for each (the same seeds, in the same
    order): the mean difference B - A, its 95 % t interval, and the exact two-sided
    sign-flip (permutation) p over all 2^k sign patterns of the differences (a seeded
    sample of 2^16 patterns beyond 16 seeds)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1 or len(a) < 2:
        raise ValueError(f"paired seeds need two equal-length lists of >= 2, got {a.shape} "
                         f"and {b.shape}")
    d = b - a
    k, mean = len(d), float(d.mean())
    half = t_half_width(d)
    if k <= 16:                                  # every sign pattern, (2^k, k)
        signs = 1 - 2 * ((np.arange(2 ** k)[:, None] >> np.arange(k)) & 1)
    else:                                        # 2^16 seeded random patterns
        signs = np.random.default_rng(0).choice([-1, 1], (2 ** 16, k))
    flipped = np.abs((signs * d).mean(1))
    p = float((flipped >= abs(mean) - 1e-12).mean())
    return dict(seeds=k, mean_diff=mean, ci_low=mean - half, ci_high=mean + half, p=p)


def clipped_points(p: dict) -> tuple:
    """(low, high, mark) of paired_seeds' t interval of a difference of two success rates,
    in points: clipped to the ±100 such a difference can take, `mark` "*" where it was."""
    low, high = (100 * p[k] for k in ("ci_low", "ci_high"))
    clipped = (max(low, -100.0), min(high, 100.0))
    return (*clipped, "*" if clipped != (low, high) else "")


def points_cell(p: dict) -> str:
    """paired_seeds' result as one table cell, in points: the difference, its clipped t
    interval (starred where clipped) and the sign-flip p."""
    low, high, mark = clipped_points(p)
    return f"{100 * p['mean_diff']:+.1f} [{low:+.1f}, {high:+.1f}]{mark} p {p['p']:.3f}"


CLIPPED = "* the t interval clipped to ±100 points, the range of a difference of two success rates"


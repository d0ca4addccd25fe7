"""The statistics behind every comparison (experiments/stats.py) and the
best-seed rule of the CoRS-DHC experiment, against values computed by hand."""
import csv

import numpy as np
import pytest

from experiments import cors_vs_dhc, stats


@pytest.mark.parametrize("k, n, lo, hi", [
    (5, 10, 0.2366, 0.7634),      # p = 1/2: centre 1/2, half 1.96 sqrt(.025 + .009604) / 1.38416
    (0, 10, 0.0, 0.2775),         # no success: the upper bound is z^2 / (n + z^2)
    (10, 10, 0.7225, 1.0),
    (94, 100, 0.8752, 0.9722),
])
def test_wilson_interval(k, n, lo, hi):
    got = stats.wilson(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_refuses_impossible_counts():
    for k, n in ((3, 2), (-1, 5), (0, 0)):
        with pytest.raises(ValueError, match="need 0 <= k <= n"):
            stats.wilson(k, n)


@pytest.mark.parametrize("b, c, p", [
    (2, 10, 2 * (1 + 12 + 66) / 2 ** 12),   # 0.0386: the 4-agent, seed-0 pair of docs/experiments/cors_vs_dhc.md
    (10, 2, 2 * (1 + 12 + 66) / 2 ** 12),   # two-sided: symmetric
    (0, 6, 2 / 2 ** 6),
    (5, 5, 1.0),                             # the tail sum exceeds 1/2: capped at 1
    (0, 0, 1.0),                             # no discordant pair: no evidence
])
def test_mcnemar_exact(b, c, p):
    assert stats.mcnemar_exact(b, c) == pytest.approx(p)


def test_paired_counts_and_step_difference():
    a = dict(steps=[10, 20, 256, 256], solved=[1, 1, 0, 0])
    b = dict(steps=[12, 18, 30, 256], solved=[1, 1, 1, 0])
    p = stats.paired(a, b)
    assert p["steps_diff"] == pytest.approx((2 - 2 - 226 + 0) / 4)
    # differences 2, -2, -226, 0: sample std by hand, half-width 1.96 sd / sqrt(4)
    mean = -56.5
    sd = (sum((d - mean) ** 2 for d in (2, -2, -226, 0)) / 3) ** 0.5
    assert p["steps_diff_ci"] == pytest.approx(1.96 * sd / 2)
    assert (p["only_b"], p["only_a"], p["both"]) == (1, 0, 2)
    assert p["mcnemar_p"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="same instances"):
        stats.paired(a, dict(steps=[1], solved=[1]))


def test_best_seed_is_the_best_last_validation_over_the_multi_agent_settings(tmp_path,
                                                                             monkeypatch):
    monkeypatch.setattr(cors_vs_dhc, "RESULTS", tmp_path)
    last = {0: (1.0, 0.9, 0.1), 1: (0.5, 0.6, 0.6), 2: (1.0, 0.8, 0.3)}  # val1, val4, val8
    for seed, (v1, v4, v8) in last.items():
        with open(tmp_path / f"max_s{seed}_log.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["update", "val1_success", "val4_success", "val8_success"])
            w.writerow([500, 0, 0, 0])
            w.writerow([1500, v1, v4, v8])
    # means over 4 and 8 agents (1 agent left out): 0.5, 0.6, 0.55
    assert cors_vs_dhc.validation_score("max", 0) == pytest.approx(0.5)
    assert cors_vs_dhc.best_seed("max") == 1
    with open(tmp_path / "max_s3_log.csv", "w", newline="") as f:      # unfinished: ignored
        csv.writer(f).writerows([["update", "val4_success", "val8_success"], [1000, 1, 1]])
    assert cors_vs_dhc.best_seed("max") == 1


def test_paired_seeds_by_hand():
    # differences 1, 2, 3: mean 2, sd 1, half 4.302653 / sqrt(3); only the all-plus and
    # all-minus sign patterns reach |mean| 2: p = 2 / 8
    got = stats.paired_seeds([0, 0, 0], [1, 2, 3])
    assert got["mean_diff"] == pytest.approx(2)
    assert got["ci_low"] == pytest.approx(2 - 4.302653 / 3 ** 0.5)
    assert got["ci_high"] == pytest.approx(2 + 4.302653 / 3 ** 0.5)
    assert got["p"] == pytest.approx(0.25)
    same = stats.paired_seeds([0.5, 0.7], [0.5, 0.7])
    assert same["mean_diff"] == 0 and same["p"] == 1.0


def test_paired_seeds_refuses_unpaired():
    with pytest.raises(ValueError, match="equal-length"):
        stats.paired_seeds([1, 2, 3], [1, 2])
    with pytest.raises(ValueError, match="equal-length"):
        stats.paired_seeds([1], [2])


def test_t_quantiles_are_the_integrated_density_to_six_decimals():
    import math
    for df, t in stats.T_975.items():
        xs = np.linspace(0, t, 200_001)
        density = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)
        cdf = 0.5 + np.trapezoid(density * (1 + xs ** 2 / df) ** (-(df + 1) / 2), xs)
        assert abs(cdf - 0.975) < 2e-7 * max(1, t), df

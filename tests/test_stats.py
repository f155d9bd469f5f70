"""The significance statistics of the paper table (stats.py) against scipy and hand-made counts."""

from __future__ import annotations

import pytest
from scipy.stats import chi2_contingency, fisher_exact

from eqrl_offline.stats import cmh_test, fisher_p, seed_bootstrap_diff_ci, verdict


def test_fisher_p_is_scipys_two_sided_test():
    assert fisher_p(45, 50, 30, 50) == pytest.approx(fisher_exact([[45, 5], [30, 20]]).pvalue)
    assert fisher_p(20, 50, 20, 50) == pytest.approx(1.0)
    assert fisher_p(50, 50, 0, 50) < 1e-20


def test_cmh_on_one_stratum_is_the_yates_chi_square_times_t_minus_1_over_t():
    a_s, a_n, b_s, b_n = 40, 50, 28, 50
    t = a_n + b_n
    yates = chi2_contingency([[a_s, a_n - a_s], [b_s, b_n - b_s]], correction=True)[0]
    r = cmh_test([(a_s, a_n, b_s, b_n)])
    assert r["statistic"] == pytest.approx(yates * (t - 1) / t, rel=1e-9)
    assert r["odds_ratio"] == pytest.approx((40 * 22) / (10 * 28))


def test_cmh_pools_consistent_small_effects_into_significance():
    one = (38, 50, 30, 50)  # alone: Fisher p ~ 0.14
    assert fisher_p(*one) > 0.05
    assert cmh_test([one, one, one])["p_value"] < 0.05
    assert cmh_test([(38, 50, 30, 50), (30, 50, 38, 50)])["p_value"] == pytest.approx(1.0)  # opposite effects cancel
    assert cmh_test([(50, 50, 50, 50)]) == {"statistic": 0.0, "p_value": 1.0, "odds_ratio": None}  # no variance


def test_seed_bootstrap_ci_holds_the_pooled_difference_and_widens_with_seed_spread():
    steady = seed_bootstrap_diff_ci([(40, 50)] * 3, [(30, 50)] * 3)
    assert steady == pytest.approx((0.2, 0.2))
    lo, hi = seed_bootstrap_diff_ci([(50, 50), (30, 50), (40, 50)], [(30, 50)] * 3)
    assert lo < 0.2 < hi and lo >= 0.0 and hi <= 0.4
    with pytest.raises(ValueError, match="paired"):
        seed_bootstrap_diff_ci([(1, 2)], [(1, 2), (1, 2)])


def test_a_verdict_says_better_only_below_alpha():
    assert verdict(0.01, 0.1) == "better" and verdict(0.01, -0.1) == "worse"
    assert verdict(0.2, 0.3) == "within noise" and verdict(0.01, 0.0) == "within noise"

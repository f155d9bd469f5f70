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


def _simulated_table(rng, n_seeds: int, mean: float, spread: float, episodes: int) -> list[tuple[int, int]]:
    """Per-seed (successes, episodes): each training seed's own success probability drawn around ``mean`` with
    sd ``spread`` (the between-seed variance pooled-episode tests ignore), then its episodes binomial."""
    import numpy as np

    p = np.clip(rng.normal(mean, spread, n_seeds), 0.0, 1.0)
    return [(int(s), episodes) for s in rng.binomial(episodes, p)]


def test_the_seed_level_test_holds_its_false_positive_rate_where_pooled_fisher_does_not():
    """1,000 simulated tables of two rows from one distribution with a between-seed spread (sd 0.10, as push-wall's
    EQRL seeds 0.78 / 0.98 / 0.96): the seed permutation test rejects at most 5 %, Fisher on pooled episodes far more."""
    import numpy as np

    from eqrl_offline.stats import seed_permutation_p, seed_rates

    rng = np.random.default_rng(0)
    seed_rej = fisher_rej = 0
    tables = 1000
    for _ in range(tables):
        a, b = (_simulated_table(rng, 10, 0.6, 0.10, 50) for _ in range(2))
        seed_rej += seed_permutation_p(seed_rates(a), seed_rates(b), max_exact=0, draws=999,
                                       seed=int(rng.integers(2**31))) < 0.05
        sa, sb = sum(s for s, _ in a), sum(s for s, _ in b)
        fisher_rej += fisher_p(sa, 500, sb, 500) < 0.05
    assert seed_rej / tables <= 0.05
    assert fisher_rej / tables > 0.2  # the pseudo-replication the seed-level test removes


def test_the_exact_seed_test_is_level_alpha_and_3_seeds_cannot_reach_it():
    import numpy as np

    from eqrl_offline.stats import seed_permutation_p, seed_rates, smallest_seed_p

    rng = np.random.default_rng(1)
    rej = sum(seed_permutation_p(seed_rates(_simulated_table(rng, 5, 0.5, 0.1, 50)),
                                 seed_rates(_simulated_table(rng, 5, 0.5, 0.1, 50))) < 0.05 for _ in range(1000))
    assert rej / 1000 <= 0.05
    assert smallest_seed_p(3, 3) == pytest.approx(0.1) and smallest_seed_p(10, 10) == pytest.approx(2 / 184756)
    assert seed_permutation_p([1.0, 1.0, 1.0], [0.0, 0.0, 0.0]) == pytest.approx(0.1)  # all apart: still 0.1
    assert seed_permutation_p([0.5, 0.6], [0.5, 0.6]) == pytest.approx(1.0)


def test_the_seed_level_test_has_power_on_a_known_effect_and_its_mde_matches_it():
    """+0.18 at 10 vs 10 seeds, spread 0.10, 50 episodes: detected in ≥ 80 % of 300 simulated tables, and the MDE
    the reports print for that design (0.15) lies between it and the +0.05 the design cannot see."""
    import numpy as np

    from eqrl_offline.stats import min_detectable_effect, seed_permutation_p, seed_rates

    rng = np.random.default_rng(2)
    hits = sum(seed_permutation_p(seed_rates(_simulated_table(rng, 10, 0.78, 0.10, 50)),
                                  seed_rates(_simulated_table(rng, 10, 0.60, 0.10, 50)), max_exact=0, draws=999,
                                  seed=i) < 0.05 for i in range(300))
    assert hits / 300 >= 0.8
    sd = float(np.sqrt(0.10**2 + 0.69 * 0.31 / 50))
    assert 0.05 < min_detectable_effect(10, 10, sd) < 0.18
    assert min_detectable_effect(3, 3, sd) == float("inf")


def test_holm_adjusts_the_smallest_p_most_and_keeps_the_order():
    from eqrl_offline.stats import holm

    adj = holm({"a": 0.01, "b": 0.04, "c": 0.03})
    assert adj == pytest.approx({"a": 0.03, "c": 0.06, "b": 0.06})
    assert holm({"x": 0.02}) == {"x": 0.02}
    assert holm({"a": 0.5, "b": 0.9}) == pytest.approx({"a": 1.0, "b": 1.0})


def test_the_seed_level_verdict_of_the_demo_is_within_noise_at_three_seeds():
    from eqrl_offline.stats import seed_level_verdict

    v = seed_level_verdict([(47, 50), (49, 50), (48, 50)], [(42, 50), (44, 50), (47, 50)])
    assert v["a_per_seed"] == [0.94, 0.98, 0.96] and v["diff"] == pytest.approx(0.07333, abs=1e-4)
    assert v["smallest_p"] == pytest.approx(0.1) and v["p_value"] >= 0.1 and v["verdict"] == "within noise"
    assert v["mde_80"] == float("inf")


def test_the_demo_summary_states_its_verdict_at_the_seed_level_and_names_its_numerics():
    from eqrl_offline.experiments.demo_summary import families, summary_lines

    def m(success, rel_nfe):
        return {"success": success, "episodes": 50, "rel_nfe": rel_nfe, "time_s": 2.0, "mean_K": 5.0, "mean_C": 20.0}

    methods = {"base": m(0.76, 0.5), **{f"dsrl-s{i}": m(r, 0.5) for i, r in enumerate((0.84, 0.88, 0.94))},
               **{f"eqrl-s{i}": m(r, 0.3) for i, r in enumerate((0.94, 0.98, 0.96))}}
    lines = summary_lines(families(methods), 50, {"mode": "fast", "mkl_cbwr": "AUTO"})
    text = "\n".join(lines)
    assert "numerics: fast (MKL_CBWR=AUTO)" in text
    assert "per seed  DSRL 0.84 / 0.88 / 0.94   EQRL 0.94 / 0.98 / 0.96" in text
    assert "p = 0.20, within noise; the smallest p these seeds allow is 0.10" in text
    assert "pooled-episode Fisher p = 0.028 (better if episodes were independent)" in text


def test_the_smallest_p_of_unequal_seed_counts_has_no_mirror_and_one_seed_gives_no_nan():
    import math

    from eqrl_offline.stats import seed_level_verdict, seed_permutation_p, smallest_seed_p

    assert smallest_seed_p(2, 3) == pytest.approx(0.1) == seed_permutation_p([1.0, 1.0], [0.0, 0.0, 0.0])
    assert smallest_seed_p(3, 4) == pytest.approx(1 / 35) and smallest_seed_p(3, 4) < 0.05
    v = seed_level_verdict([(40, 50)], [(30, 50), (32, 50), (28, 50)])
    assert not math.isnan(v["mde_80"]) and v["smallest_p"] == pytest.approx(0.25)

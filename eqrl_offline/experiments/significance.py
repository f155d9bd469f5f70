"""The significance of a table's rows against EQRL: at the seed level (the unit of replication is the training seed),
Holm-corrected over the rows compared, recomputable from the per-seed counts a table JSON keeps; and, marked as a
pooled-episode test, a Cochran–Mantel–Haenszel test over tasks."""

from __future__ import annotations

import numpy as np

from eqrl_offline.stats import cmh_test, fisher_p, holm, seed_bootstrap_diff_ci, seed_level_verdict
from eqrl_offline.stats import verdict as sig_verdict


def counts(row: dict) -> list[tuple[int, int]]:
    """Per seed (successes, episodes) of a method's row."""
    return [(int(round(r["success"] * r["n"])), int(r["n"])) for r in row["per_seed"]]


def add_significance(ms: dict) -> None:
    """Every row but EQRL's, against EQRL on the same held-out episodes, at the seed level (the unit of replication is
    the training seed, ``stats.seed_level_verdict``): the two-sided permutation p over the seeds' success rates,
    Holm-adjusted over the rows compared (``p_holm``, the verdict's), the smallest p the seed counts allow and the
    minimum detectable effect at 80 % power. Beside them, marked as such: the pooled-episode Fisher p (as if every
    episode were independent) and the seed-bootstrap 95 % CI of success(row) − success(EQRL). Every row keeps its
    per-seed (successes, episodes), from which the verdicts recompute (:func:`recompute_significance`)."""
    e = counts(ms["eqrl"])
    ms["eqrl"]["per_seed_counts"] = [list(x) for x in e]
    e_s, e_n = sum(s for s, _ in e), sum(n for _, n in e)
    raw = {}
    for m, row in ms.items():
        if m == "eqrl":
            continue
        c = counts(row)
        sl = seed_level_verdict(c, e)
        r_s, r_n = sum(s for s, _ in c), sum(n for _, n in c)
        row.update(per_seed_counts=[list(x) for x in c], p_seed=sl["p_value"], smallest_p=sl["smallest_p"],
                   mde_80=sl["mde_80"], diff_vs_eqrl=sl["diff"], p_pooled_fisher=fisher_p(r_s, r_n, e_s, e_n),
                   diff_ci_vs_eqrl=list(seed_bootstrap_diff_ci(c, e)) if len(c) == len(e) else None,
                   test="seed permutation, Holm over the rows compared")
        raw[m] = sl["p_value"]
    for m, p in holm(raw).items():
        ms[m]["p_holm"] = p
        ms[m]["vs_eqrl"] = sig_verdict(p, ms[m]["diff_vs_eqrl"])


def recompute_significance(methods: dict) -> dict[str, dict]:
    """The seed-level verdicts of a paper-table JSON's rows from their ``per_seed_counts`` alone (what anyone can check
    without the runs): {row: {"p_seed", "p_holm", "vs_eqrl"}}."""
    e = [tuple(x) for x in methods["eqrl"]["per_seed_counts"]]
    raw, diffs = {}, {}
    for m, row in methods.items():
        if m != "eqrl" and "per_seed_counts" in row:
            sl = seed_level_verdict([tuple(x) for x in row["per_seed_counts"]], e)
            raw[m], diffs[m] = sl["p_value"], sl["diff"]
    return {m: {"p_seed": raw[m], "p_holm": p, "vs_eqrl": sig_verdict(p, diffs[m])} for m, p in holm(raw).items()}


def significance_over_tasks(tasks: dict) -> dict:
    """Per row, a Cochran–Mantel–Haenszel test against EQRL with the tasks as strata (pooled seed counts: a
    pooled-episode test, which treats every episode as independent; the per-task verdicts are the seed-level ones)."""
    names = [m for m in next(iter(tasks.values()))["methods"] if m != "eqrl" and all(m in t["methods"] for t in tasks.values())]
    out = {}
    for m in names:
        strata = []
        for t in tasks.values():
            a, b = counts(t["methods"][m]), counts(t["methods"]["eqrl"])
            strata.append((sum(s for s, _ in a), sum(n for _, n in a), sum(s for s, _ in b), sum(n for _, n in b)))
        r = cmh_test(strata)
        diff = float(np.mean([a / an - b / bn for a, an, b, bn in strata]))
        out[m] = {**r, "mean_diff_vs_eqrl": diff, "vs_eqrl": sig_verdict(r["p_value"], diff), "tasks": len(strata)}
    return out

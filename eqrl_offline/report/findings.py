"""``reports/FINDINGS.md``: what the reports found, every figure read from the report's own JSON twin.

``python -m eqrl_offline.report.findings [REPORT_DIR]`` (``make findings``) writes it; ``tests/test_findings.py`` fails
when the committed page is not what the JSONs render, so no figure on it can go stale. A section whose reports are
absent is left out.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from eqrl_offline.fsutil import write_text_atomic
from eqrl_offline.report.format import break_even_steps

NAME = "FINDINGS.md"


def _load(d: Path, name: str) -> dict | None:
    path = d / name
    return json.loads(path.read_text()) if path.is_file() else None


def _p(p: float) -> str:
    return f"{p:.0e}" if p < 0.001 else f"{p:.3f}"


def _cell(method: str) -> str:
    """``fixed:3,40`` -> ``(3, 40)``; a phase schedule stays as it is."""
    kind, _, rest = method.partition(":")
    return f"({rest.replace(',', ', ')})" if kind in ("fixed", "fixed-zero") else f"`{method}`"


def testbed(d: Path) -> list[str]:
    """Criteria (a)-(e) and the ceiling check per task and sampler (``testbed.json``)."""
    doc = _load(d, "testbed.json")
    if doc is None:
        return []
    th = doc["thresholds"]
    out = ["## Is cutting compute costly, and is there room below the ceiling? ([testbed.md](testbed.md))", "",
           f"A task is a testbed for compute allocation when (a) its base succeeds ≥ {th['a']:.2f} at (K0, C0) = "
           f"({doc['k0']}, {doc['c0']}), (b) few steps cost ≥ {th['b']:.2f}, (c) K0 is within {th['c']:.2f} of the best K, "
           f"(d) C moves success by ≥ {th['d']:.2f}, and (e) a privileged schedule beats every uniform cell at no more "
           f"NFE by ≥ {th['e']:.2f}; a headline task also has DSRL at (K0, C0) in [{th['dsrl'][0]:.2f}, {th['dsrl'][1]:.2f}].",
           "", "| task | sampler | (a) | (b) | (c) | (d) | (e) | DSRL at (K0, C0) | headline |", "|---|---|---|---|---|---|---|---|---|"]
    for task, samplers in doc["tasks"].items():
        for s, row in samplers.items():
            c = row["criteria"]

            def v(k, c=c):
                return f"{c[k]['value']:.2f}" + ("" if c[k]["pass"] else " ✗")

            e = f"{c['e']['value']:+.2f}" + ("" if c["e"]["pass"] else " ✗") if c["e"].get("measured") else "—"
            ds = f"{c['dsrl']['value']:.2f}" + ("" if c["dsrl"]["pass"] else " ✗") if c["dsrl"].get("measured") else "—"
            base = (row.get("k0", doc["k0"]), row.get("c0", doc["c0"]))
            name = task if base == (doc["k0"], doc["c0"]) else f"{task} at ({base[0]}, {base[1]})"
            out.append(f"| {name} | {s} | {v('a')} | {v('b')} | {v('c')} | {v('d')} | {e} | {ds} | "
                       f"{'**yes**' if row.get('headline') else 'no'} |")
    heads = [t for t, ss in doc["tasks"].items() for r in ss.values() if r.get("headline")]
    out += ["", "✗ marks a criterion that fails. " + (f"Headline tasks: {', '.join(heads)}." if heads else
                                                       "No task is a headline task yet."), ""]
    return out


def headroom(d: Path) -> list[str]:
    """Criterion (e) per task and latent (``headroom-<task>.json``)."""
    files = sorted(d.glob("headroom-*.json"))
    if not files:
        return []
    passed, tried = 0, 0
    out = ["## Can any schedule beat a uniform one at equal compute? (criterion (e), `headroom-<task>.md`)", "",
           "A privileged schedule reads the task's phase from the simulator (near the wall or not) and queries one cell "
           "there and another elsewhere; it is picked on calibration episodes and then run on held-out ones (n) beside "
           "every uniform cell at no more amortized NFE and their time-sharing hull.", "",
           "| task | latent | privileged: success @ NFE (n) | best uniform cell at ≤ NFE | vs that cell | vs the hull (p) | (e) |",
           "|---|---|---|---|---|---|---|"]
    for f in files:
        doc = json.loads(f.read_text())
        for lat, ld in doc["latents"].items():
            h = ld.get("held_out")
            if not h or "criterion" not in h:
                continue
            ph, un, cr = h["phase"], h["uniform"], h["criterion"]
            hull = f"{cr['value_hull']:+.2f} ({_p(cr['p_hull'])})" if "value_hull" in cr else "—"
            passed, tried = passed + bool(cr["pass"]), tried + 1
            out.append(f"| [{doc['task']}]({f.stem}.md) | {lat} | {ph['success']:.2f} @ {ph['rel_nfe']:.3f} ({ph['episodes']}) | "
                       f"{_cell(un['method'])} {un['success']:.2f} @ {un['rel_nfe']:.3f} | {cr['value']:+.2f} | {hull} | "
                       f"{'**pass**' if cr['pass'] else 'fail'} |")
    out += ["", f"(e) passes on {passed} of {tried} task–latent pairs: a learned allocator can only win where this "
            "table shows room.", ""]
    return out


def headline_table(d: Path) -> list[str]:
    """The seed-level answer on the headline task (``paper-table-headline.json``)."""
    doc = _load(d, "paper-table-headline.json")
    if doc is None:
        return []
    out = []
    for task, t in doc["tasks"].items():
        ms = t["methods"]
        e = ms["eqrl"]
        seeds = e["seeds"]
        tests = sorted({r["test"] for r in ms.values() if "test" in r})
        over = f", config overrides `{' '.join(t['overrides'])}`" if t.get("overrides") else ""
        out += [f"## Does difficulty-aware allocation beat a uniform schedule? ({task}, "
                "[paper-table-headline.md](paper-table-headline.md))", "",
                f"{seeds} training seeds per trained row, {e['episodes'] // seeds} held-out episodes each, "
                f"{t['train_steps']} offline gradient steps{over}. Against EQRL: {'; '.join(tests)}; MDE is the smallest "
                "difference the row could detect at 80 % power.", "",
                "| row | success | Rel. NFE | Δ vs EQRL | p (Holm) | verdict | MDE |", "|---|---|---|---|---|---|---|",
                f"| eqrl | {e['success']:.2f} | {e['rel_nfe']:.3f} | | | | |"]
        for m, r in ms.items():
            if m == "eqrl" or "p_holm" not in r:
                continue
            mde = "∞" if r["mde_80"] == float("inf") else f"{r['mde_80']:.2f}"
            out.append(f"| {m} | {r['success']:.2f} | {r['rel_nfe']:.3f} | {r['diff_vs_eqrl']:+.2f} | "
                       f"{_p(r['p_holm'])} | {r['vs_eqrl']} | {mde} |")
        h = t.get("headroom")
        if h:
            fr = h["fraction"].get("eqrl")
            out += ["", f"Headroom on these episodes: privileged {h['privileged']:.2f} at Rel. NFE "
                    f"{ms['privileged']['rel_nfe']:.3f} against best-uniform {h['uniform']:.2f} at "
                    f"{ms['best-uniform']['rel_nfe']:.3f}; EQRL closes "
                    + (f"{fr:+.2f} of it, at Rel. NFE {e['rel_nfe']:.3f}." if fr is not None else
                       "none: there is no headroom at its NFE.")]
        hull = t.get("uniform_hull_at_rows", {})
        if hull:
            out += ["", "Against the uniform cells' time-sharing hull at each row's own NFE (calibration episodes, no "
                    "test): " + "; ".join(f"{m} {ms[m]['success']:.2f} against {v['success']:.2f} at {v['rel_nfe']:.3f}"
                                          for m, v in hull.items()) + "."]
        out.append("")
    return out


def wall_table(d: Path) -> list[str]:
    """The 3-task wall table at 3 seeds (``paper-table.json``): pooled-episode verdicts, kept as such."""
    doc = _load(d, "paper-table.json")
    if doc is None:
        return []
    m, tasks = doc["mean_over_tasks"], doc["tasks"]
    rows = [r for r in ("dsrl", "eqrl", "steps-only", "chunks-only", "budget-only", "proxy-fixed-zero", "bid", "aac", "dvac",
                        "classifier-steps") if r in m]
    from eqrl_offline.stats import smallest_seed_p

    high = [t for t, v in tasks.items() if v["methods"]["dsrl"]["success"] > 0.9]
    n = min(v["methods"]["eqrl"]["seeds"] for v in tasks.values())
    d0 = next(iter(tasks.values()))["methods"]["dsrl"]
    out = [f"## The paper's comparison on the {len(tasks)} wall tasks ([paper-table.md](paper-table.md))", "",
           f"Mean over {', '.join(tasks)}; {n} training seeds per row. DSRL at ({d0['mean_K']:.0f}, {d0['mean_C']:.0f}) "
           f"succeeds above 0.90 on {len(high)} of the {len(tasks)} tasks (at the ceiling), and the smallest p a "
           f"seed-level test of {n} seeds against {n} can give is {smallest_seed_p(n, n):.2f}, so this table cannot "
           "tell the rows apart; its pooled-episode tests are kept in it, marked as such.", "",
           "| row | success | Rel. NFE |", "|---|---|---|"]
    out += [f"| {r} | {m[r]['success']:.2f} | {m[r]['rel_nfe']:.3f} |" for r in rows]
    return [*out, ""]


def sensitivity(d: Path) -> list[str]:
    """Does q_std track the ground truth, and what can an oracle allocator reach (``compute-sensitivity-*.json``)?"""
    files = sorted(d.glob("compute-sensitivity-*.json"))
    if not files:
        return []
    cells = json.loads(files[0].read_text())["cells"]
    out = ["## Does the critic's difficulty signal track the true compute sensitivity? (`compute-sensitivity-<task>.md`)",
           "", f"Every query of held-out base episodes branched at {len(cells)} cells "
           f"({', '.join(f'({k}, {c})' for k, c in cells.values())}), from the restored state; the Spearman of q_std "
           "with the ground-truth sensitivity to K, and the cross-fitted oracle allocator at the adaptor's NFE.",
           "", "| task | states | Spearman q_std | oracle success @ NFE | base episodes' success |", "|---|---|---|---|---|"]
    for f in files:
        doc = json.loads(f.read_text())
        o = doc["oracle"]
        out.append(f"| [{doc['task']}]({f.stem}.md) | {doc['states']} | {doc['spearman']['q_std']:+.2f} | "
                   f"{o['success']:.3f} @ {o['rel_nfe']:.3f} | {doc['base_episode_success']:.2f} |")
    rho = [json.loads(f.read_text())["spearman"]["q_std"] for f in files]
    return [*out, "", f"q_std's Spearman with the ground truth spans {min(rho):+.2f} to {max(rho):+.2f}.", ""]


def online(d: Path) -> list[str]:
    """Final success and NFE of the online runs (``online-<task>.json``)."""
    files = sorted(f for f in d.glob("online-*.json") if not f.stem.startswith(("online-bench", "online-dsrl",
                                                                                 "online-learns")))
    if not files:
        return []
    out = ["## Offline → online (`online-<task>.md`)", "", "| task | env steps per run | row | start | final success | Rel. NFE |",
           "|---|---|---|---|---|---|"]
    for f in files:
        doc = json.loads(f.read_text())
        for m, starts in doc["runs"].items():
            for start, r in starts.items():
                if "final_rel_nfe" in r:
                    out.append(f"| [{doc['task']}]({f.stem}.md) | {doc['env_steps']} | {m} | {start} | "
                               f"{r['final_success']:.2f} | {r['final_rel_nfe']:.3f} |")
    return [*out, "", "The paper trains online for 5·10⁵ env steps.", ""]


def finetune(d: Path) -> list[str]:
    """The paper's NOISE and SDE rows learn (``finetune-learns.json``)."""
    doc = _load(d, "finetune-learns.json")
    if doc is None:
        return []
    out = ["## Fine-tuning the flow weights: NOISE and SDE ([finetune-learns.md](finetune-learns.md))", "",
           "| method | task | cell | start | final, per seed | env steps |", "|---|---|---|---|---|---|"]
    by: dict[str, list[dict]] = {}
    for r in doc["runs"]:
        by.setdefault(r["method"], []).append(r)
    for m, rs in by.items():
        fin = " / ".join(f"{r['final']:.2f}" for r in rs)
        out.append(f"| {m} | {rs[0]['task']} | ({rs[0]['base'][0]}, {rs[0]['base'][1]}) | {rs[0]['start']:.2f} | {fin} | "
                   f"{min(r['env_steps'] for r in rs)}–{max(r['env_steps'] for r in rs)} |")
    return [*out, ""]


def numerics(d: Path) -> list[str]:
    """The price of the reproducible numerics (``numerics-bench.json``)."""
    doc = _load(d, "numerics-bench.json")
    if doc is None:
        return []
    one = doc["median"]["1"]
    r = {k: one["COMPATIBLE"][k] / one["AUTO"][k] for k in one["AUTO"]}
    return ["## Numbers across machines ([numerics-bench.md](numerics-bench.md), [cross-cpu.md](cross-cpu.md))", "",
            f"`--numerics reproducible` (oneMKL's COMPATIBLE branch) gives the same bits on any x86-64 CPU for the "
            f"package's own models; at 1 thread it runs SAC updates at {r['updates_per_s']:.2f}× and the sampler at "
            f"{r['nfe_per_s_batch25']:.2f}× (batch 25) of the CPU's own kernels, which stay the default.", ""]


def train_speed(d: Path) -> list[str]:
    """The SAC update against its matmul bound, eager and compiled (``train-bench.json``)."""
    doc = _load(d, "train-bench.json")
    if doc is None or "fraction_of_bmm_compiled" not in doc:
        return []
    full = doc["latents"]["full"]
    lo, hi = full["compiled_speedup_range"]
    return ["## Training speed ([train-bench.md](train-bench.md))", "",
            f"At the metaworld preset (M = 10, batch 256, 200-d latent, {doc['threads']} threads) the SAC update runs at "
            f"{doc['fraction_of_bmm_eager']:.2f} of the batched-matmul rate at its own shapes eager and "
            f"{doc['fraction_of_bmm_compiled']:.2f} compiled (median over {full['rounds']} rounds; range "
            f"{full['fraction_of_bmm_compiled_range'][0]:.2f}–{full['fraction_of_bmm_compiled_range'][1]:.2f}), "
            f"{full['compiled_speedup']:.2f}× [{lo:.2f}, {hi:.2f}] over "
            f"eager). A run of ≥ {doc['compile_min_steps']:,} steps compiles (`compile_update=auto`): the compile costs "
            f"{doc['compile_s_cold']:.0f} s on a fresh machine and {doc['compile_s_warm']:.0f} s from inductor's cache, "
            f"earned back after about {break_even_steps(doc['break_even_steps_cold'])} and {break_even_steps(doc['break_even_steps_warm'])} steps.",
            ""]


def aloha_experts(d: Path) -> list[str]:
    """The ALOHA experts per mode, and the average of the two modes' actions (``aloha-experts.json``)."""
    doc = _load(d, "aloha-experts.json")
    if doc is None:
        return []
    out = ["## ALOHA's scripted experts ([aloha-experts.md](aloha-experts.md))", "",
           f"On {doc['episodes']} held-out seeds per task: each expert mode, and the element-wise mean of the two modes' "
           "actions (what a sampler that averages the modes would execute).", "",
           "| task | modes | " + " | ".join(("mode 1", "mode 2", "their average")) + " |", "|---|---|---|---|---|"]
    for t in doc["tasks"]:
        cells = [f"{m} {r['success']:.2f}" if m != "average" else f"{r['success']:.2f}" for m, r in t["rows"].items()]
        out.append(f"| {t['task']} | `{t['modes']}` | " + " | ".join(cells) + " |")
    return out + [""]


def lerobot_envs(d: Path) -> list[str]:
    """Our loop against ``lerobot-eval``'s in LeRobot's own envs (``lerobot-eval-agreement.json``,
    ``lerobot-eval-bench.json``)."""
    agree, bench = _load(d, "lerobot-eval-agreement.json"), _load(d, "lerobot-eval-bench.json")
    if agree is None and bench is None:
        return []
    out = ["## LeRobot's own envs ([lerobot-eval-agreement.md](lerobot-eval-agreement.md), "
           "[lerobot-eval-bench.md](lerobot-eval-bench.md))", ""]
    if agree is not None:
        o, t = agree["ours"], agree["lerobot"]
        out.append(f"On {agree['task']}, {o['episodes']} episodes each from the same seeds, `eqrl eval --method base` and "
                   f"`lerobot-eval`'s rollout give success {o['success']:.2f} and {t['success']:.2f} (intervals "
                   f"{'overlap' if agree['success_intervals_overlap'] else 'do not overlap'}) and mean best reward "
                   f"{o['max_reward_mean']:.3f} and {t['max_reward_mean']:.3f} (Welch p = {agree['max_reward_p']:.2f}); "
                   f"under the same noise the first chunk differs by at most {max(agree['first_chunk_max_abs_diff']):.1e}. "
                   "The policy's demonstrations rarely succeed, so success cannot tell the loops apart there; the "
                   "reward and the first chunk can.")
    if bench is not None:
        rows = {r["task"].split("/")[0]: r for r in bench["rows"]}
        out.append("Episodes/s against `lerobot-eval`'s rollout at the policy's own cell: "
                   + ", ".join(f"{k} {r['ratio']:.2f}×" for k, r in rows.items())
                   + " (the image envs render only at query steps here).")
    return out + [""]


SECTIONS = (headline_table, testbed, aloha_experts, lerobot_envs, headroom, wall_table, sensitivity, online, finetune,
            train_speed, numerics)


def render(d: Path) -> str:
    lines = ["<!-- generated by `python -m eqrl_offline.report.findings` (make findings) from the reports' JSON; "
             "tests/test_findings.py fails when it is out of date -->", "", "# Findings", "",
             "What the reports in this folder found, each figure read from the report's JSON twin. The unit of "
             "replication is the training seed; a difference is 'better' or 'worse' only at p < 0.05 after correction, "
             "'within noise' otherwise.", ""]
    for section in SECTIONS:
        lines += section(d)
    return "\n".join(lines).rstrip() + "\n"


def write(d: Path) -> Path:
    path = Path(d) / NAME
    write_text_atomic(path, render(Path(d)))
    return path


if __name__ == "__main__":
    print(write(Path(sys.argv[1] if len(sys.argv) > 1 else "reports")))

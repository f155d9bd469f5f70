"""The ALOHA experts on held-out seeds: success of each mode, and of the average of the two modes' actions.

For every env seed s of N held-out seeds (1,000,000 upward: eval's seeds, which no recording uses) and each of the
task's two expert modes, the scripted expert (``sim/aloha_expert.py``) runs one 400-step episode in the joint-control
scene; its success is gym-aloha's reward 4 at any step. Then the element-wise mean of the two modes' 400 × 14 action
sequences is executed from the same seed, open loop: the chunk a sampler would output if it averaged the modes
(the trap the wall testbed's ``wall-side`` modes set on Meta-World). → ``reports/aloha-experts.md/.json``.

    python -m eqrl_offline.experiments.aloha_experts --episodes 50
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic
from eqrl_offline.sim.aloha_expert import EPISODE_STEPS, MODES
from eqrl_offline.stats import wilson_interval

HELD_OUT = 1_000_000


def episode(env, expert, seed: int, mode: str | None = None, actions: np.ndarray | None = None):
    """One episode from ``seed``: the expert in ``mode``, or ``actions`` replayed; (actions, success)."""
    from eqrl_offline.sim.aloha_env import reset_aloha

    obs, done, success = reset_aloha(env, seed), [], False
    if actions is None:
        expert.start_episode()
        expert.mode = mode
    for t in range(EPISODE_STEPS):
        a = expert.act(obs) if actions is None else actions[t]
        obs, _, hit, _, _ = env.step(a)
        done.append(a)
        success |= hit
    return np.array(done), success


def measure(task: str, episodes: int) -> dict:
    from eqrl_offline.sim.aloha_env import make_aloha
    from eqrl_offline.sim.aloha_expert import AlohaExpert

    (name, modes), = MODES[task].items()
    env, expert = make_aloha(task), AlohaExpert(task, np.random.default_rng(0))
    wins = {m: 0 for m in (*modes, "average")}
    t0 = time.perf_counter()
    for s in range(HELD_OUT, HELD_OUT + episodes):
        runs = [episode(env, expert, s, mode) for mode in modes]
        for mode, (_, ok) in zip(modes, runs, strict=True):
            wins[mode] += ok
        wins["average"] += episode(env, expert, s, actions=(runs[0][0] + runs[1][0]) / 2)[1]
    rows = {m: {"successes": int(w), "episodes": episodes, "success": w / episodes, "ci": list(wilson_interval(int(w), episodes))}
            for m, w in wins.items()}
    return {"task": task, "modes": name, "mode_names": list(modes), "rows": rows,
            "wall_s": time.perf_counter() - t0}


def render(doc: dict) -> str:
    lines = ["# ALOHA scripted experts on held-out seeds", "",
             f"{doc['episodes']} env seeds from {HELD_OUT:,} upward per task (eval's seeds; the recordings use 0, 1, "
             "2, ...). Each mode's expert runs one 400-step episode per seed in gym-aloha's joint-control scene "
             "(success: reward 4 at any step). *Average* executes the element-wise mean of the two modes' 400 × 14 "
             "action sequences from the same seed, open loop: what a sampler that averages the modes would do.", "",
             "Command: `python -m eqrl_offline.experiments.aloha_experts --episodes "
             f"{doc['episodes']}` (`sim/aloha_expert.py`).", "",
             "| task | modes | mode | success | 95 % CI |", "|---|---|---|---|---|"]
    for t in doc["tasks"]:
        for m, r in t["rows"].items():
            lines.append(f"| {t['task']} | `{t['modes']}` | {m} | {r['success']:.2f} ({r['successes']}/{r['episodes']}) "
                         f"| [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] |")
    why = {"insertion": "roll 0 and roll 180 pinch the peg across its 2 cm width; their mean, wrist rotate pi/2, "
                        "closes the fingers along its 12 cm length, which they cannot span",
           "transfer-cube": "the cube is symmetric under a quarter turn, so the mean of rolls +90 and -90 still pinches "
                            "two of its faces"}
    lines.append("")
    for t in doc["tasks"]:
        avg = t["rows"]["average"]
        verdict = "fails" if avg["ci"][1] < 0.5 else "mostly succeeds" if avg["ci"][0] > 0.5 else "succeeds about half the time"
        lines.append(f"- {t['task']}: the average of the modes {verdict} ({avg['success']:.2f}): {why[t['task']]}.")
    return "\n".join(lines + [""])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--tasks", default="transfer-cube,insertion")
    ap.add_argument("--report-dir", type=Path, default=Path("reports"))
    args = ap.parse_args(argv)
    tasks = args.tasks.split(",")
    if args.episodes < 1:
        ap.error(f"--episodes {args.episodes}: expected at least 1")
    for t in tasks:
        if t not in MODES:
            ap.error(f"--tasks: {t!r} is not an ALOHA task; expected {', '.join(MODES)}")
    doc = {"episodes": args.episodes, "tasks": [measure(t, args.episodes) for t in tasks]}
    args.report_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.report_dir / "aloha-experts.json", doc)
    write_text_atomic(args.report_dir / "aloha-experts.md", render(doc))
    for t in doc["tasks"]:
        print(t["task"], {m: r["success"] for m, r in t["rows"].items()}, f"{t['wall_s']:.0f} s")


if __name__ == "__main__":
    main()

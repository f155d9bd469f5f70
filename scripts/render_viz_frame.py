"""Render docs/viz-frame.png: a MuJoCo frame of one evaluated episode beside its schedule timeline.

    python scripts/render_viz_frame.py EVAL_DIR --method eqrl --episode 0 --out docs/viz-frame.png

The episode is replayed from steps.parquet with its env seed (deterministic), and the frame at the query
with the highest difficulty s(o) is rendered offscreen (EGL); the right panel shows K, C and s(o) over
time, as the Rerun schedule panel does.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import polars as pl  # noqa: E402

from eqrl_offline.sim.eval_io import read_eval_log  # noqa: E402
from eqrl_offline.sim.metaworld_env import make_metaworld, reset_seeded  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("eval_dir")
    ap.add_argument("--method", default="eqrl")
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument("--out", default="docs/viz-frame.png")
    a = ap.parse_args()
    summary, queries, steps = read_eval_log(a.eval_dir)
    st = steps.filter((pl.col("method") == a.method) & (pl.col("episode") == a.episode)).sort("t")
    q = queries.filter((pl.col("method") == a.method) & (pl.col("episode") == a.episode)).sort("t")
    seed = int(st["seed"][0])
    t_star = int(q.sort("s", descending=True)["t"][0])
    env = make_metaworld(summary["task"])
    reset_seeded(env, seed)
    for act in st["action"].to_list()[:t_star]:
        env.step(np.asarray(act, dtype=np.float64))
    model = env.unwrapped.model
    model.vis.quality.shadowsize = 0
    r = mujoco.Renderer(model, 360, 360)
    r.update_scene(env.unwrapped.data, camera="corner")
    img = r.render()
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [1, 1.6]})
    ax0.imshow(img)
    ax0.set_axis_off()
    ax0.set_title(f"env seed {seed}, step {t_star} (hardest query)")
    t = q["t"].to_numpy()
    ax1.step(t, q["K"].to_numpy(), where="post", label="K (denoising steps)")
    ax1.step(t, q["C"].to_numpy(), where="post", label="C (executed actions)")
    ax1.axvline(t_star, color="gray", ls=":")
    ax2 = ax1.twinx()
    ax2.plot(t, q["s"].to_numpy(), "k.--", lw=0.8, label="s(o)")
    ax2.set_ylim(-1.05, 1.05)
    ax2.set_ylabel("signed difficulty s(o)")
    ax1.set_xlabel("env step")
    ax1.legend(loc="upper left", fontsize=8)
    ax1.set_title(f"{a.method}: schedule along the episode (success {bool(st['success'].any())})")
    fig.tight_layout()
    fig.savefig(a.out, dpi=100)
    print(a.out)


if __name__ == "__main__":
    main()

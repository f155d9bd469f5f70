#!/usr/bin/env bash
# The paper's NOISE and SDE baselines learn (reports/finetune-learns.md): eqrl finetune of the tiled-latent reach-wall
# sampler at (K, C) = (10, 10), where its deterministic ODE succeeds about a third of the time, for each method and
# training seed; the deterministic eval on the same held-out episodes (eval seed 0) at the start and every
# FT_EVAL_EVERY env steps. About 4 min per run on 2 cores. FT_SEEDS, FT_STEPS, FT_EPISODES override.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
E=.venv/bin/eqrl
W=runs/finetune; R=${FT_REPORTS:-reports}
SEEDS=${FT_SEEDS:-"0 1 2"}; STEPS=${FT_STEPS:-30000}; EVERY=${FT_EVAL_EVERY:-15000}; EP=${FT_EPISODES:-40}
mkdir -p "$W" "$R"
RUNS=()
for m in flow-sde flow-noise; do
  for s in $SEEDS; do
    d=$W/reach-wall-tiled-$m-s$s
    [ -f "$d/curve.json" ] || $E finetune --sim metaworld:reach-wall-strict --sampler models/reach-wall-strict-v3-tiled \
      --algorithm $m --base 10,10 --env-steps "$STEPS" --eval-every "$EVERY" --eval-episodes "$EP" --set groups=4 \
      --seed "$s" --out "$d" --force | tail -1
    RUNS+=("$d")
  done
done
$E report finetune "${RUNS[@]}" --name finetune-learns --report-dir "$R"

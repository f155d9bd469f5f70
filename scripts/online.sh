#!/usr/bin/env bash
# make online: offline -> online on two wall tasks (reports/online-<task>.md/.json/.png). Per task and seed: the
# offline EQRL, DSRL and budget-only adaptors (train-offline, 3000 steps; skipped when present), then train-online from scratch and
# from each offline adaptor (with RLPD mixing from the store), ONLINE_ENV_STEPS env steps each, a deterministic eval of
# 20 held-out episodes every ONLINE_EVAL_EVERY. Finished runs are skipped on a re-run. About 15 min per task here.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
OUT=${ONLINE_OUT:-runs/online}
STEPS=${ONLINE_ENV_STEPS:-8000}
EVERY=${ONLINE_EVAL_EVERY:-2000}
for t in ${ONLINE_TASKS:-reach-wall pick-place-wall}; do
  store=$OUT/store-$t
  [ -f "$store/manifest.json" ] || .venv/bin/eqrl ingest "datasets/$t-strict-v3" --out "$store" --force
  .venv/bin/python -m eqrl_offline.experiments.online_table --task "$t-strict-v3" --store "$store" \
    --sampler "models/$t-strict-v3-full" --out "$OUT/$t" --seeds "${ONLINE_SEEDS:-0,1,2}" --env-steps "$STEPS" \
    --eval-every "$EVERY"
done
# DSRL online at cheaper fixed cells (the strongest simple online baseline), then reports/online-dsrl-cells
CELLS=${ONLINE_CELLS:-"reach-wall:3,20 reach-wall:2,20 pick-place-wall:5,20"}
for cell in $CELLS; do
  t=${cell%%:*}; kc=${cell#*:}; k=${kc%%,*}; c=${kc#*,}
  for s in $(echo "${ONLINE_SEEDS:-0,1,2}" | tr , ' '); do
    d="$OUT/cells/$t-dsrl-$k-$c-s$s"
    [ -f "$d/curve.json" ] || .venv/bin/eqrl train-online --sim "metaworld:$t-strict-v3" --sampler "models/$t-strict-v3-full" \
      --preset dsrl --set k0=$k --set c0=$c --env-steps "$STEPS" --envs 8 --eval-every "$EVERY" --eval-episodes 20 \
      --seed "$s" --out "$d" --force
  done
done
.venv/bin/python -m eqrl_offline.experiments.online_table --task x --store x --sampler x --out "$OUT" \
  --seeds "${ONLINE_SEEDS:-0,1,2}" --cells-report "$CELLS"

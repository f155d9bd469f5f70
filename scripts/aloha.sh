#!/usr/bin/env bash
# ALOHA, the paper's own simulation benchmark (reports/testbed.md rows; reports/base-schedule-<task>-<latent>.md): for
# each task (insertion, transfer-cube) the frozen flow samplers (full H x A latent and the DSRL-pi0 tiled latent), the
# fixed-schedule table at the paper's ALOHA grid (K in {1, 2, 3, 5, 10, 13}, C in {10, 20, 35, 50}, 50 held-out
# episodes per cell) and DSRL at (10, 50) on insertion; make testbed's judge reads them, with (K0, C0) = (10, 50)
# (the paper-aloha preset). `make aloha` (about 65 min here), or `scripts/aloha.sh quick` (10 recorded episodes,
# 300-step samplers, 5 episodes per cell, judged into runs/aloha-quick/reports).
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
MODE=${1:-full}
E=.venv/bin/eqrl
TASKS=${ALOHA_TASKS:-"insertion transfer-cube"}
if [ "$MODE" = quick ]; then
  W=runs/aloha-quick; R=$W/reports; EP=5; STEPS=300; M=$W/models; GRID="--grid-k 1,2,10 --grid-c 35,50"
else
  W=runs/aloha; R=${ALOHA_REPORTS:-reports}; EP=50; STEPS=15000; M=models; GRID="--grid-k 1,2,3,5,10,13 --grid-c 10,20,35,50"
fi
mkdir -p "$W" "$R" "$M"
for t in $TASKS; do
  case $t in insertion) modes=peg-roll ;; transfer-cube) modes=handover-roll ;;
    *) echo "ALOHA_TASKS: unknown task $t; expected insertion or transfer-cube" >&2; exit 2 ;; esac
  data=datasets/aloha-$t
  if [ "$MODE" = quick ]; then
    data=$W/data-$t
    $E record --sim aloha:$t --episodes 10 --seed 0 --modes $modes --out "$data" --force | tail -1
  fi
  store=$W/store-aloha-$t
  $E ingest "$data" --out "$store" --force >/dev/null
  for lat in full tiled; do
    model=$M/aloha-$t-$lat
    if [ "$MODE" = quick ] || [ ! -f "$model/config.json" ]; then
      echo "== $t / $lat: frozen sampler ($STEPS steps)"
      # the network predicts the chunk (sampler/flow.py: predict="data"): a 50 x 14 chunk is wider than its 256 units
      $E train-base "$store" --out "$model" --steps $STEPS --latent-shape $lat --hidden 256 --horizon 50 --predict data \
        --seed 0 --force | tail -1
    fi
    echo "== $t / $lat: fixed-schedule table ($EP episodes per cell)"
    # shellcheck disable=SC2086
    $E eval --sim aloha:$t --sampler "$model" --fixed-grid $GRID --episodes $EP --workers 2 --no-steps \
      --out "$W/grid-$t-$lat" --report-dir "$R" --label $lat --force | tail -1
  done
done
# DSRL at (K0, C0) = (10, 50) over 3 training seeds on the full-latent sampler (is the task below the ceiling?
# runs/aloha/dsrl-check-<task>, which make testbed's judge reads); about 8 min per seed here
for t in ${ALOHA_DSRL_TASKS:-insertion}; do
  [ "$MODE" = quick ] && DS=(0) || DS=(0 1 2)
  M2=()
  for s in "${DS[@]}"; do
    $E train-offline "$W/store-aloha-$t" --sampler "$M/aloha-$t-full" --preset dsrl --set k0=10 --set c0=50 \
      --set c_max=50 --steps $([ "$MODE" = quick ] && echo 100 || echo 2000) --seed $s --out "$W/dsrl-$t-s$s" --force >/dev/null
    M2+=(--method "dsrl-s$s=mode:$W/dsrl-$t-s$s")
  done
  $E eval --sim aloha:$t --sampler "$M/aloha-$t-full" "${M2[@]}" --episodes $EP --seeds 0 --workers 2 --no-steps \
    --reference none --out "$W/dsrl-check-$t" --force | tail -1
done
if [ "$MODE" = quick ]; then
  P=(); D=()
  for t in $TASKS; do P+=(--task-preset "$t=paper-aloha"); done
  for d in "$W"/dsrl-check-*/; do [ -f "$d/summary.json" ] && D+=(--dsrl "${d%/}"); done
  $E report testbed "$R"/base-schedule-*.json "${P[@]}" "${D[@]}" --report-dir "$R" | tail -1
fi
echo "ALOHA tables -> $R (make testbed's judge, scripts/testbed.sh, reads them into reports/testbed.md)"

#!/usr/bin/env bash
# The testbed in the paper's regime (reports/testbed.md): for each wall task with two-strategy demonstrations and each
# shipped frozen sampler (full and tiled latent), the fixed-schedule table, the four criteria, the offline step
# preference and the proxy fidelity. The tables hold the cells the criteria read: the row C = C0 and the column K = K0
# through (K0, C0) = (10, 20) (--grid-cross; TESTBED_GRID=full for every cell of K x C). `make testbed` (50 episodes per
# cell, about 40 min on 2 cores) or `scripts/testbed.sh quick` (10 episodes per cell, into runs/testbed-quick).
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
MODE=${1:-full}
E=.venv/bin/eqrl
TASKS=${TESTBED_TASKS:-"reach-wall push-wall pick-place-wall"}
LATENTS=${TESTBED_LATENTS:-"full tiled"}
if [ "$MODE" = quick ]; then
  W=runs/testbed-quick; R=$W/reports; EP=10; DRAWS=4; STRIDE=20
else
  W=runs/testbed; R=${TESTBED_REPORTS:-reports}; EP=50; DRAWS=8; STRIDE=10
fi
GRID="--grid-cross 10,20"
[ "${TESTBED_GRID:-cross}" = full ] && GRID=
mkdir -p "$W" "$R"
TABLES=()
for t in $TASKS; do
  task=$t-strict
  for lat in $LATENTS; do
    store=$W/store-$task-$lat  # one store per sampler, so each scores report has its own name
    $E ingest datasets/$task-v3 --out "$store" --force >/dev/null
    model=models/$task-v3-$lat
    echo "== $task / $lat: fixed-schedule table ($EP episodes per cell)"
    # shellcheck disable=SC2086
    $E eval --sim metaworld:$task --sampler "$model" --fixed-grid $GRID --episodes $EP --workers 2 --no-steps \
      --out "$W/grid-$task-$lat" --report-dir "$R" --label "$lat" --force | tail -1
    TABLES+=("$R/base-schedule-$task-$lat.json")
    echo "== $task / $lat: scores, proxy fidelity and the offline step preference"
    $E score "$store" --sampler "$model" --out "$W/scores-$task-$lat.parquet" --k 1,2,3,5,10,15 --c 5,10,20,40 \
      --draws $DRAWS --stride $STRIDE --force >/dev/null
    $E report scores "$W/scores-$task-$lat.parquet" --store "$store" --report-dir "$R" \
      --fidelity "$R/base-schedule-$task-$lat.json" | tail -1
    $E report steps "$W/scores-$task-$lat.parquet" --name "$task-$lat" --report-dir "$R"
  done
done
# today's iid-noise tasks stay in the table: their rows show the other regime (fewer steps are better)
OLD=()
for t in peg-insert-side assembly pick-out-of-hole; do
  [ -f "$R/base-schedule-$t.json" ] && OLD+=("$R/base-schedule-$t.json")
done
$E report testbed "${OLD[@]}" "${TABLES[@]}" --report-dir "$R"

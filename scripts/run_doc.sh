#!/usr/bin/env bash
# Runs the ```bash blocks of a Markdown page, in order, as one script (set -euo pipefail), with .venv/bin first on
# PATH: the page's commands are the ones that run. `scripts/run_doc.sh docs/tutorial-own-policy.md`.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -f "${1:-}" ] || { echo "run_doc: ${1:-<none>}: expected a Markdown file" >&2; exit 2; }
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1 PATH="$PWD/.venv/bin:$PATH"
script=$(awk '/^```bash$/{on=1; next} /^```$/{on=0} on' "$1")
[ -n "$script" ] || { echo "run_doc: $1: no \`\`\`bash block" >&2; exit 2; }
bash -euo pipefail -c "$script"

#!/usr/bin/env bash
# Runs the ```bash blocks of a Markdown page, in order, as one script (set -euo pipefail), from the repository root
# with .venv/bin first on PATH: the page's commands are the ones that run. `scripts/run_doc.sh docs/tutorial-own-policy.md`.
set -euo pipefail
page=${1:-}
[ -f "$page" ] || { echo "run_doc: ${page:-<none>}: expected a Markdown file" >&2; exit 2; }
page=$(cd "$(dirname "$page")" && pwd)/$(basename "$page")
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1 PATH="$PWD/.venv/bin:$PATH"
# a fence may carry trailing blanks or a CR; a block left open is refused rather than run to the end of the page
script=$(awk '/^```bash[[:space:]\r]*$/{on=1; next} /^```[[:space:]\r]*$/{on=0; next} on{print} END{exit on}' "$page") \
  || { echo "run_doc: $page: a \`\`\`bash block is not closed" >&2; exit 2; }
[ -n "$script" ] || { echo "run_doc: $page: no \`\`\`bash block" >&2; exit 2; }
bash -euo pipefail -c "$script"

#!/usr/bin/env bash
# Print the path of a Python >= 3.12: first on PATH, then through pyenv. Exit 1 with a message if none.
set -u
ok() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; }
for cand in python3.12 python3.13 python3 python; do
  p=$(command -v "$cand" 2>/dev/null) || continue
  if ok "$p"; then
    # a pyenv shim may point at a version that is not selected; resolve it
    real=$("$p" -c 'import sys; print(sys.executable)' 2>/dev/null) && { echo "$real"; exit 0; }
  fi
done
root=$(pyenv root 2>/dev/null || echo "${PYENV_ROOT:-$HOME/.pyenv}")
for v in $(ls -1 "$root/versions" 2>/dev/null | grep -E '^3\.(1[2-9]|[2-9][0-9])(\.[0-9]+)?$' | sort -V); do
  p="$root/versions/$v/bin/python3"
  if [ -x "$p" ] && ok "$p"; then echo "$p"; exit 0; fi
done
echo "error: no Python >= 3.12 found on PATH or through pyenv; install one (e.g. 'pyenv install 3.12') and re-run" >&2
exit 1

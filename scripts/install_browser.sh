#!/usr/bin/env bash
# Chromium for the browser check of Rerun recordings (tests/test_viz_browser.py, make viz-check), from Debian's
# packages when it is missing and this user may install them. Best effort: without it that test skips, saying why.
set -uo pipefail
for b in chromium chromium-browser google-chrome; do command -v "$b" >/dev/null && exit 0; done
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
  echo "installing chromium (Debian package) for the browser check"
  timeout 600 bash -c 'apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null' \
    || echo "chromium could not be installed; the browser check will skip"
else
  echo "no chromium and no root apt-get; the browser check will skip (install chromium to run it)"
fi
exit 0

#!/usr/bin/env bash
# Draws a soak's curves (p50/p99 per minute, RSS, descriptors and threads,
# metrics series) from the CSVs `make soak` writes, into STEM.png.
# matplotlib comes from PyPI, pinned, into a git-ignored venv under .cache/.
#
#   scripts/soak-plot.sh docs/soak/soak-600s
set -euo pipefail

mpl_version=3.10.8
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.cache/venv-plot"
stamp="$venv/matplotlib-$mpl_version.ok"

if [[ $# -ne 1 ]]; then
  echo "usage: $0 STEM   (reads STEM-minutes.csv and STEM-samples.csv, writes STEM.png)" >&2
  exit 2
fi
stem=$1
for f in "$stem-minutes.csv" "$stem-samples.csv"; do
  [[ -f "$f" ]] || { echo "soak-plot: $f not found (run make soak first)" >&2; exit 1; }
done
command -v python3 >/dev/null || { echo "soak-plot: python3 is required" >&2; exit 1; }

if [[ ! -f "$stamp" ]]; then
  echo "soak-plot: installing matplotlib==$mpl_version into $venv" >&2
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "matplotlib==$mpl_version"
  touch "$stamp"
fi

MPLBACKEND=Agg "$venv/bin/python" "$root/scripts/soak-plot.py" "$stem"

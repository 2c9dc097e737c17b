#!/usr/bin/env python3
"""Pools `dronedar-train eval` results over several splits, sample-weighted.

    python3 scripts/pooled-mae.py DIR [DIR ...]

Each DIR is an eval output folder (its `results.csv`: model, regime,
count, mae_ft, rmse_ft). Prints, per model and regime, the MAE and RMSE
over all their samples together, as one evaluation of the union would:
eval scores one split at a time, and a choice between close candidates
wants every sample a fresh set has (issue 30's second shifted
validation). A model or regime missing from one folder is refused, since
its pooled figure would cover other samples than its neighbours'.
"""

import csv
import math
import sys
from pathlib import Path


def load(folder):
    path = Path(folder) / "results.csv"
    rows = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            key = (row["model"], row["regime"])
            if key in rows:
                sys.exit(f"{path}: {key} appears twice")
            n = int(row["count"])
            # eval writes an empty figure for a regime with no samples.
            if n == 0 or not row["mae_ft"]:
                rows[key] = (0, 0.0, 0.0)
            else:
                rows[key] = (n, float(row["mae_ft"]), float(row["rmse_ft"]))
    if not rows:
        sys.exit(f"{path}: no results")
    return rows


def main(folders):
    if not folders:
        sys.exit(__doc__)
    if len(set(map(str, folders))) != len(folders):
        sys.exit("a folder given twice would count its samples twice")
    tables = [load(f) for f in folders]
    keys = list(tables[0])
    for f, t in zip(folders[1:], tables[1:]):
        if set(t) != set(keys):
            sys.exit(f"{f}: other models or regimes than {folders[0]}")
    models = list(dict.fromkeys(m for m, _ in keys))
    regimes = list(dict.fromkeys(r for _, r in keys))
    print(f"Pooled over {', '.join(str(f) for f in folders)}")
    print()
    head = " | ".join(f"{r} MAE | {r} RMSE" for r in regimes)
    print(f"| Model | {head} | n |")
    print("|---|" + "---:|" * (2 * len(regimes) + 1))
    for m in models:
        cells, counts = [], []
        for r in regimes:
            parts = [t[(m, r)] for t in tables]
            n = sum(c for c, _, _ in parts)
            counts.append(str(n))
            if n == 0:
                cells += ["", ""]
                continue
            mae = sum(c * a for c, a, _ in parts) / n
            rmse = math.sqrt(sum(c * s * s for c, _, s in parts) / n)
            cells += [f"{mae:.2f}", f"{rmse:.2f}"]
        print(f"| {m} | {' | '.join(cells)} | {'/'.join(counts)} |")


if __name__ == "__main__":
    main(sys.argv[1:])

#!/usr/bin/env python3
"""MAE of one `dronedar-train eval` output by airframe model and by range,
the model's beside the pinhole's (issue 30): where a correction helps and
where it hurts.

    python3 scripts/span-by-airframe.py EVAL_OUT SPLIT_METADATA_DIR

EVAL_OUT is a directory eval wrote (samples.csv, predictions-*.csv, one of
them the pinhole's); SPLIT_METADATA_DIR the split's metadata CSVs (e.g.
SET/shifted/metadata/test), whose `airframe` column names each frame's
model. Prints a Markdown table.
"""
import csv
import glob
import os
import sys
from collections import defaultdict


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    out, meta_dir = sys.argv[1], sys.argv[2]
    preds = [p for p in glob.glob(os.path.join(out, "predictions-*.csv"))
             if not p.endswith("predictions-pinhole.csv")]
    if len(preds) != 1:
        sys.exit(f"{out}: expected one model's predictions beside the pinhole's, found {preds}")
    label = os.path.basename(preds[0])[len("predictions-"):-len(".csv")]
    model = {r["index"]: r for r in csv.DictReader(open(preds[0]))}
    pinhole = {r["index"]: r for r in csv.DictReader(open(os.path.join(out, "predictions-pinhole.csv")))}
    samples = {r["index"]: r for r in csv.DictReader(open(os.path.join(out, "samples.csv")))}
    meta = {}
    for path in glob.glob(os.path.join(meta_dir, "*_metadata.csv")):
        date, flight = os.path.basename(path).split("_")[:2]
        for row in csv.DictReader(open(path)):
            meta[(date, flight, row["img_name"])] = row
    sums = defaultdict(lambda: [0, 0.0, 0.0])
    for i, m in model.items():
        parts = samples[i]["image"].split("/")
        row = meta.get((parts[-4], parts[-3], parts[-1]))
        if row is None:
            sys.exit(f"{samples[i]['image']}: not in {meta_dir}")
        truth = float(m["true_ft"])
        band = next(b for lim, b in ((100, "0–100 ft"), (200, "100–200 ft"), (300, "200–300 ft"),
                                     (float("inf"), "300 ft and beyond")) if truth < lim)
        for key in (f"{row['airframe_class']} / {row['airframe']}", band):
            s = sums[key]
            s[0] += 1
            s[1] += abs(float(m["pred_ft"]) - truth)
            s[2] += abs(float(pinhole[i]["pred_ft"]) - truth)
    print(f"| airframe or range | samples | {label} MAE (ft) | pinhole MAE (ft) |")
    print("|---|---:|---:|---:|")
    bands = ["0–100 ft", "100–200 ft", "200–300 ft", "300 ft and beyond"]
    for key in sorted(k for k in sums if "/" in k) + [b for b in bands if b in sums]:
        n, em, ep = sums[key]
        print(f"| {key} | {n} | {em / n:.2f} | {ep / n:.2f} |")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Would one centre per airframe class (the class a detector sends) pass
issue 30's true-span check? Fits c = mean ln(truth / pinhole) per class on
one `dronedar-train eval --span sample` output (its pinhole predictions) and
scores pinhole × exp(c) on another's, per regime, beside the plain pinhole.

  python3 scripts/span-class-centre.py FIT_EVAL FIT_METADATA TEST_EVAL TEST_METADATA

FIT_EVAL must not be the split TEST_EVAL is judged on (use the
in-distribution test split to fit, the shifted test split to score)."""
import csv, glob, math, os, sys
from collections import defaultdict

def load(eval_dir, meta_dir):
    classes = {}
    for path in glob.glob(os.path.join(meta_dir, "*.csv")):
        date, flight = os.path.basename(path).split("_")[:2]
        for row in csv.DictReader(open(path)):
            classes[(date, flight, row["img_name"])] = row["airframe_class"]
    cls = {}
    for row in csv.DictReader(open(os.path.join(eval_dir, "samples.csv"))):
        parts = row["image"].split("/")
        cls[row["index"]] = classes[(parts[-4], parts[-3], parts[-1])]
    out = []
    for row in csv.DictReader(open(os.path.join(eval_dir, "predictions-pinhole.csv"))):
        out.append((cls[row["index"]], float(row["true_ft"]), float(row["pred_ft"])))
    return out

fit = load(sys.argv[1], sys.argv[2])
test = load(sys.argv[3], sys.argv[4])
logs = defaultdict(list)
for c, t, p in fit:
    logs[c].append(math.log(t / p))
centre = {c: sum(v) / len(v) for c, v in logs.items()}
print("centre per class (fitted on %s): %s" % (sys.argv[1], ", ".join(f"{c} ×{math.exp(v):.3f} ({len(logs[c])})" for c, v in sorted(centre.items()))))
print()
print("| regime | samples | pinhole, true span | pinhole × class centre |")
print("|---|---:|---:|---:|")
for name, hi in (("Full", math.inf), ("0-300", 300), ("0-200", 200), ("0-100", 100)):
    rows = [(c, t, p) for c, t, p in test if t <= hi]
    plain = sum(abs(p - t) for c, t, p in rows) / len(rows)
    cc = sum(abs(p * math.exp(centre.get(c, 0.0)) - t) for c, t, p in rows) / len(rows)
    print(f"| {name} | {len(rows)} | {plain:.2f} | {cc:.2f} |")

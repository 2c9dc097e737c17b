#!/usr/bin/env python3
"""Error by box size: where a range model gains on the pinhole, and where
it loses, as a function of how many pixels the drone covers.

Reads an `eval` output directory (its `samples.csv`, with each sample's box
in pixels, and the `predictions-<name>.csv` files beside it or in its
`box-noise-0/`) and prints, per band of the box's longer side, the MAE of
each model and its geometric-mean ratio of answer to true range (below 1:
short). Box size, not range, is what the image branch sees: a far drone
and a small one look alike. Standard library only.

    python3 scripts/error-by-box-size.py EVAL_DIR [--models a,b,...] [--by family|airframe]
    python3 scripts/error-by-box-size.py --spans SYNTH_ROOT [--split test]

`--spans` reads a `synth` root's metadata instead (each labelled frame's
true box, span and airframe) and prints, per band, the mean true span and
the commonest airframes: which drones the small boxes are.

`--by family` (or `airframe`) groups the samples by the airframe family (or
airframe) that the synth metadata beside each sample's frame names, instead
of by box size: a model can gain on the pinhole overall by gaining on one
new airframe family and losing on another.
"""

import argparse
import collections
import csv
import glob
import math
import os
import signal

BANDS = [(0, 4), (4, 6), (6, 8), (8, 12), (12, 16), (16, 24), (24, 40), (40, math.inf)]


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def band_of(side):
    for lo, hi in BANDS:
        if lo <= side < hi:
            return (lo, hi)
    return None


def label(lo, hi):
    return f"{lo}+" if hi == math.inf else f"{lo}–{hi}"


def spans(root, split):
    bands = collections.defaultdict(list)
    for path in sorted(glob.glob(os.path.join(root, "metadata", split, "*_metadata.csv"))):
        for r in read(path):
            if math.isnan(float(r["distance_3d_ft"])):
                continue
            side = max(float(r["true_width"]), float(r["true_height"]))
            bands[band_of(side)].append((float(r["span_m"]), r["airframe"]))
    n = sum(len(v) for v in bands.values())
    print(f"# {root}, {split} split: {n} labelled frames")
    print()
    print("| longer side px | n | mean true span m | commonest airframes |")
    print("|---|---:|---:|---|")
    for lo, hi in BANDS:
        v = bands.get((lo, hi))
        if not v:
            continue
        common = collections.Counter(a for _, a in v).most_common(3)
        names = ", ".join(f"{a} {c}" for a, c in common)
        print(f"| {label(lo, hi)} | {len(v)} | {sum(s for s, _ in v) / len(v):.3f} | {names} |")


def airframes(samples, column):
    """The metadata's `column` for each sample, found through the sample's
    frame path (ROOT/SPLIT/DATE/FLIGHT/images/NAME)."""
    tables = {}
    out = []
    for s in samples:
        parts = s["image"].split(os.sep)
        if len(parts) < 6 or parts[-2] != "images":
            raise SystemExit(f"{s['image']}: not a ROOT/SPLIT/DATE/FLIGHT/images/NAME path")
        root = os.sep.join(parts[:-5])
        split, date, flight, name = parts[-5], parts[-4], parts[-3], parts[-1]
        key = (root, split, date, flight)
        if key not in tables:
            path = os.path.join(root, "metadata", split, f"{date}_{flight}_metadata.csv")
            rows = read(path)
            if rows and column not in rows[0]:
                raise SystemExit(f"{path} has no {column} column (not a synth --families root?)")
            tables[key] = {r["img_name"]: r[column] for r in rows}
        try:
            out.append(tables[key][name])
        except KeyError:
            raise SystemExit(f"{name} is not in the metadata of {date}/{flight}") from None
    return out


def main():
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval_dir", nargs="?")
    ap.add_argument("--models", help="comma-separated prediction names (default: all)")
    ap.add_argument("--spans", metavar="SYNTH_ROOT", help="a synth root: spans by box size")
    ap.add_argument("--split", default="test")
    ap.add_argument("--by", choices=["box", "family", "airframe"], default="box",
                    help="group by box size (default), airframe family or airframe")
    a = ap.parse_args()
    if a.spans:
        spans(a.spans, a.split)
        return
    if not a.eval_dir:
        ap.error("give an eval directory, or --spans SYNTH_ROOT")
    samples = read(os.path.join(a.eval_dir, "samples.csv"))
    pdir = a.eval_dir
    if os.path.isdir(os.path.join(pdir, "box-noise-0")):
        pdir = os.path.join(pdir, "box-noise-0")
    names = sorted(
        f[len("predictions-") : -len(".csv")]
        for f in os.listdir(pdir)
        if f.startswith("predictions-") and f.endswith(".csv")
    )
    if a.models:
        want = a.models.split(",")
        missing = [m for m in want if m not in names]
        if missing:
            ap.error(f"no predictions for {missing} in {pdir} (there are {names})")
        names = want
    if a.by == "box":
        side = [max(float(s["width"]), float(s["height"])) for s in samples]
        groups = [(label(lo, hi), [i for i, x in enumerate(side) if lo <= x < hi]) for lo, hi in BANDS]
        what, head = "the box's longer side", "longer side px"
    else:
        keys = airframes(samples, "airframe_family" if a.by == "family" else "airframe")
        groups = [(k, [i for i, x in enumerate(keys) if x == k]) for k in sorted(set(keys))]
        what, head = f"{a.by}", a.by
    groups.append(("all", list(range(len(samples)))))
    preds = {}
    for n in names:
        rows = read(os.path.join(pdir, f"predictions-{n}.csv"))
        if len(rows) != len(samples):
            ap.error(f"predictions-{n}.csv has {len(rows)} rows, samples.csv {len(samples)}")
        preds[n] = [(float(r["true_ft"]), float(r["pred_ft"])) for r in rows]
    print(f"# {a.eval_dir}: {len(samples)} samples")
    print()
    print(f"MAE ft (answer ÷ true, geometric mean) by {what}:")
    print()
    print(f"| {head} | n | mean true ft | " + " | ".join(names) + " |")
    print("|---|---:|---:|" + "---:|" * len(names))
    for name, idx in groups:
        if not idx:
            continue
        true = sum(preds[names[0]][i][0] for i in idx) / len(idx) if names else 0.0
        cells = []
        for n in names:
            p = preds[n]
            mae = sum(abs(p[i][1] - p[i][0]) for i in idx) / len(idx)
            ratio = math.exp(sum(math.log(p[i][1] / p[i][0]) for i in idx) / len(idx))
            cells.append(f"{mae:.2f} ({ratio:.2f})")
        print(f"| {name} | {len(idx)} | {true:.0f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

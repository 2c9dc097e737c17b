#!/usr/bin/env python3
"""How much of the pinhole's error is the unknown drone span?

For every labelled frame of a `synth` split (its metadata records the
flight's true `span_m`, the camera's `focal_px` and the true box), the
pinhole range f * S / w_px with S the training split's mean span (what
`eval`'s pinhole row uses) beside the same pinhole told each flight's
true span (an oracle no model has). What is left for the oracle is the
box width not being the span (attitude, foreshortening, a fixed wing seen
nose-on). Standard library only.

    python3 scripts/pinhole-oracle.py ROOT [--split test] [--span-m 0.509]
"""

import argparse
import collections
import csv
import glob
import math
import os
import signal

FT_PER_M = 1 / 0.3048
REGIMES = [("full", math.inf), ("0-300", 300), ("0-200", 200), ("0-100", 100)]


def rows(root, split):
    out = []
    for path in sorted(glob.glob(os.path.join(root, "metadata", split, "*_metadata.csv"))):
        flight = os.path.basename(path)
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                d = float(r["distance_3d_ft"])
                if math.isnan(d):
                    continue
                out.append(
                    {
                        "flight": flight,
                        "true": d,
                        "focal": float(r["focal_px"]),
                        "w": float(r["true_width"]),
                        "span": float(r["span_m"]),
                        "airframe_family": r["airframe_family"],
                        "camera": r["camera"],
                    }
                )
    return out


def mae(rs, est, hi=math.inf):
    sel = [r for r in rs if r["true"] <= hi]
    if not sel:
        return float("nan"), 0
    return sum(abs(est(r) - r["true"]) for r in sel) / len(sel), len(sel)


def main():
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # `| head` ends it quietly
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root")
    p.add_argument("--split", default="test")
    p.add_argument("--span-m", type=float, help="the pinhole's span (default: mean span_m of ROOT's train split)")
    a = p.parse_args()
    rs = rows(a.root, a.split)
    if not rs:
        raise SystemExit(f"pinhole-oracle: no labelled rows in {a.root}/metadata/{a.split}")
    span = a.span_m
    if span is None:
        train = rows(a.root, "train")
        if not train:
            raise SystemExit("pinhole-oracle: no train split to take the mean span from; pass --span-m")
        span = sum(r["span"] for r in train) / len(train)
    mean = lambda r: r["focal"] * span / r["w"] * FT_PER_M  # noqa: E731
    oracle = lambda r: r["focal"] * r["span"] / r["w"] * FT_PER_M  # noqa: E731
    print(f"{a.root} {a.split}: {len(rs)} samples, {len(set(r['flight'] for r in rs))} flights; pinhole span {span:.4f} m\n")
    print("| pinhole | " + " | ".join(f"MAE {n} (ft)" for n, _ in REGIMES) + " |")
    print("|---|" + "---:|" * len(REGIMES))
    for name, est in (("mean span", mean), ("true span of each flight (oracle)", oracle)):
        print(f"| {name} | " + " | ".join(f"{mae(rs, est, hi)[0]:.2f}" for _, hi in REGIMES) + " |")
    print()
    for key in ("airframe_family", "camera"):
        groups = collections.defaultdict(list)
        for r in rs:
            groups[r[key]].append(r)
        print(f"| {key} | samples | flights | mean true span (m) | MAE, mean span | MAE, oracle span |")
        print("|---|---:|---:|---:|---:|---:|")
        for k, g in sorted(groups.items()):
            print(
                f"| {k} | {len(g)} | {len(set(r['flight'] for r in g))} | "
                f"{sum(r['span'] for r in g) / len(g):.3f} | {mae(g, mean)[0]:.2f} | {mae(g, oracle)[0]:.2f} |"
            )
        print()


if __name__ == "__main__":
    main()

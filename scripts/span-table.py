#!/usr/bin/env python3
"""The tables of issue 30 from `dronedar-train eval` outputs.

    python3 scripts/span-table.py EVAL_DIR --mean-span-m M

EVAL_DIR/<model>/<split>-<span>/ each hold one eval's summary.json and
calibration.csv (scripts/span-model.sh writes them), <split> one of
in-distribution, shifted, unseen-class and <span> one of none, class,
sample. Prints, per model and split, MAE per regime and ±1σ coverage with
no span, the class table's spans and the true span, each beside the
pinhole told the same, then the issue's must-show checks on the shifted
split, each PASS or FAIL with its figures. Reads only what eval wrote.
"""

import argparse
import csv
import json
import sys
from pathlib import Path

SPLITS = ["in-distribution", "shifted", "unseen-class"]
SPANS = [
    ("none", "nothing given", "mean span"),
    ("class", "class spans", "class spans"),
    ("sample", "true span", "true span"),
]
REGIMES = ["Full", "0-300", "0-200", "0-100"]


def load(d: Path, model: str):
    """MAE per regime of the model's and the pinhole's rows, the model's
    ±1σ coverage over the full range, and the sample count."""
    s = json.loads((d / "summary.json").read_text())
    rows = {r["label"]: {g["regime"]: g["mae_ft"] for g in r["regimes"]} for r in s["levels"][0]["rows"]}
    models = [m["label"] for m in s["models"]]
    if len(models) != 1:
        sys.exit(f"{d}: expected one model, got {models}")
    label = models[0]
    cover = None
    cal = d / "calibration.csv"
    if cal.exists():
        for r in csv.DictReader(cal.open()):
            if r["model"].startswith(label + " (") and r["regime"] == "Full" and r["within_1sigma"]:
                cover = float(r["within_1sigma"])
    return {"model": rows[label], "pinhole": rows["pinhole"], "cover": cover, "n": s["samples"],
            "fell_back": s["span"]["fell_back"]}


def class_scatter(set_dir: Path, table: Path):
    """Per split and airframe class: samples with a range and the rms of
    ln(S / class span) of their true spans, from the metadata CSVs."""
    import math
    import tomllib

    classes = {v["name"]: v for v in tomllib.loads(table.read_text())["classes"].values()}
    print("\n### Airframe classes: samples and rms ln(S / class span)\n")
    print("| split | class | samples | rms ln(S/class span) | table span_spread |")
    print("|---|---|---:|---:|---:|")
    for split, meta in [("train", set_dir / "metadata/train"), ("in-distribution test", set_dir / "metadata/test"),
                        ("shifted test", set_dir / "shifted/metadata/test"),
                        ("unseen-class test", set_dir / "unseen-class/metadata/test")]:
        logs = {}
        for path in sorted(meta.glob("*.csv")):
            for row in csv.DictReader(path.open()):
                d, span, c = row.get("distance_3d_ft", ""), row.get("span_m", ""), row.get("airframe_class", "")
                if d and span and c in classes and not math.isnan(float(d)):
                    logs.setdefault(c, []).append(math.log(float(span) / classes[c]["span_m"]))
        for c, v in sorted(logs.items()):
            rms = math.sqrt(sum(x * x for x in v) / len(v))
            print(f"| {split} | {c} | {len(v)} | {rms:.3f} | {classes[c].get('span_spread', 0)} |")


def fmt(x):
    return "" if x is None else f"{x:.2f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("eval_dir", type=Path)
    ap.add_argument("--mean-span-m", type=float, required=True)
    ap.add_argument("--set", type=Path, help="the synthetic set, for the per-class table")
    ap.add_argument("--class-table", type=Path, help="its class table (TOML)")
    a = ap.parse_args()
    extra = f" --set {a.set} --class-table {a.class_table}" if a.set and a.class_table else ""
    print(f"# Told the span: `python3 scripts/span-table.py {a.eval_dir} --mean-span-m {a.mean_span_m}{extra}`\n")
    print("From `scripts/span-model.sh` (issue 30); see models/README.md, \"Told the span\".")
    results = {}
    for model_dir in sorted(p for p in a.eval_dir.iterdir() if p.is_dir()):
        for split in SPLITS:
            for span, _, _ in SPANS:
                d = model_dir / f"{split}-{span}"
                if (d / "summary.json").exists():
                    results[(model_dir.name, split, span)] = load(d, model_dir.name)
    models = sorted({k[0] for k in results})
    for model in models:
        for split in SPLITS:
            got = {span: results.get((model, split, span)) for span, _, _ in SPANS}
            if not any(got.values()):
                continue
            n = next(v["n"] for v in got.values() if v)
            print(f"\n### {model}, {split} test ({n} samples)\n")
            print("MAE in ft; ratio: the model's full-range MAE over the matching pinhole's "
                  f"(mean span {a.mean_span_m:.4f} m: the training split's).\n")
            print("| span given | row | " + " | ".join(REGIMES) + " | ±1σ | ratio |")
            print("|---|---|" + "---:|" * (len(REGIMES) + 2))
            for span, given, pin in SPANS:
                r = got[span]
                if r is None:
                    continue
                ratio = r["model"]["Full"] / r["pinhole"]["Full"]
                print(f"| {given} | pinhole, {pin} | " + " | ".join(fmt(r["pinhole"][g]) for g in REGIMES) + " | | |")
                cover = "" if r["cover"] is None else f"{100 * r['cover']:.1f} %"
                print(f"| {given} | **{model}** | " + " | ".join(fmt(r["model"][g]) for g in REGIMES)
                      + f" | {cover} | {ratio:.2f} |")
                if r["fell_back"]:
                    print(f"| | ({r['fell_back']} samples fell back to the prior) | | | | | | |")
    print("\n### Must show (shifted test split)\n")
    for model in models:
        checks = []
        none = results.get((model, "shifted", "none"))
        cls = results.get((model, "shifted", "class"))
        true = results.get((model, "shifted", "sample"))
        unseen = results.get((model, "unseen-class", "none"))
        if cls and none:
            checks.append(("class spans ≤ 0.8 × mean-span pinhole, every regime",
                           [(g, cls["model"][g], 0.8 * none["pinhole"][g]) for g in REGIMES]))
            checks.append(("class spans ≤ 1.0 × class-span pinhole, every regime",
                           [(g, cls["model"][g], cls["pinhole"][g]) for g in REGIMES]))
        if true:
            checks.append(("true span ≤ 1.0 × true-span pinhole, every regime",
                           [(g, true["model"][g], true["pinhole"][g]) for g in REGIMES]))
        if none:
            checks.append(("nothing given ≤ 1.0 × mean-span pinhole, every regime",
                           [(g, none["model"][g], none["pinhole"][g]) for g in REGIMES]))
        if unseen:
            checks.append(("unseen class, nothing given ≤ 1.1 × mean-span pinhole, every regime",
                           [(g, unseen["model"][g], 1.1 * unseen["pinhole"][g]) for g in REGIMES]))
        print(f"**{model}**\n")
        for name, pairs in checks:
            ok = all(m <= bound for _, m, bound in pairs)
            detail = ", ".join(f"{g} {m:.2f} vs {bound:.2f}" for g, m, bound in pairs)
            print(f"- {'PASS' if ok else 'FAIL'}: {name} ({detail})")
        if cls and cls["cover"] is not None:
            c = cls["cover"]
            print(f"- {'PASS' if 0.60 <= c <= 0.75 else 'FAIL'}: ±1σ coverage 60–75 % with class spans "
                  f"({100 * c:.1f} %)")
        print()
    if a.set and a.class_table:
        class_scatter(a.set, a.class_table)


if __name__ == "__main__":
    main()

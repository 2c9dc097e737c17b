#!/usr/bin/env python3
"""Where an anchored model's correction comes from, and whether anything in
the model knows when a drone is new to it.

Runs an exported anchored model (`dronedar-train export`) with onnxruntime
on the crops of `prepare` caches, reading three tensors the graph already
computes besides its outputs: the bounded correction `c = b·tanh(z)` (the
log of answer ÷ prior), the prior itself, and the pooled image feature the
head sees. Per cache, split and airframe family (from the synth metadata of
each sample's frame), it prints:

* MAE of the model and of its own prior, the mean correction the model
  applies and the mean correction the truth asks for (`ln(true ÷ prior)`);
* three would-be novelty signals: the median relative σ (σ ÷ answer), the
  median spread of the correction across extra models (`--ensemble`), and
  the median Mahalanobis distance of the pooled feature from the training
  split's (whitened on its top 8 and 32 principal components, as a ratio to
  the training split's own median);
* the mean correction when every box keeps its area but is given one
  aspect (1.5, 2, 3, 4; width and height follow): how much of the
  correction the box's shape sets, its size held.

    scripts/correction-probe.sh MODEL.onnx --train TRAIN.ddc NAME=CACHE.ddc ... \
        [--ensemble OTHER.onnx ...]

The training cache's train split is the reference for the distances; every
cache named is probed on each of its splits. Needs numpy, onnx and
onnxruntime (the .sh wrapper installs them, pinned, into .cache/).
"""

import argparse
import csv
import json
import os
import signal
import struct
import sys

import numpy as np
import onnx
import onnxruntime as ort

SPLITS = {0: "train", 1: "val", 2: "test"}
ASPECTS = [1.5, 2.0, 3.0, 4.0]
PREPROCESSING = "pillow-crop-clamp/bilinear-aa/imagenet"
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


class Cache:
    """A `prepare` crop cache (trainer/src/cache/mod.rs documents the layout)."""

    def __init__(self, path):
        raw = np.memmap(path, dtype=np.uint8, mode="r")
        if bytes(raw[:8]) != b"DDCROPS1" or bytes(raw[80:88]) != b"DDCDONE1":
            raise SystemExit(f"{path}: not a finished crop cache")
        _, size, dim, _ = struct.unpack("<4I", bytes(raw[8:24]))
        count, crops, feats, ranges, _, splits, trailer = struct.unpack("<7Q", bytes(raw[24:80]))
        self.crops = raw[crops : crops + count * size * size * 3].reshape(count, size, size, 3)
        self.features = np.frombuffer(bytes(raw[feats : feats + count * dim * 4]), "<f4").reshape(count, dim)
        self.ranges = np.frombuffer(bytes(raw[ranges : ranges + count * 4]), "<f4")
        self.splits = np.asarray(raw[splits : splits + count])
        meta = json.loads(bytes(raw[trailer:]).decode())
        if meta.get("preprocessing") != PREPROCESSING:
            raise SystemExit(f"{path}: preprocessing {meta.get('preprocessing')!r}, not {PREPROCESSING!r}")
        if meta.get("feature_set") != "angular_size" or dim != 4:
            raise SystemExit(f"{path}: box features {meta.get('feature_set')!r}; the probe needs angular_size")
        self.families = self._families(meta["source_root"], meta["provenance"])

    def _families(self, root, provenance):
        tables, out = {}, []
        for p, s in zip(provenance, self.splits):
            key = (SPLITS[int(s)], p["date"], p["flight"])
            if key not in tables:
                path = os.path.join(root, "metadata", key[0], f"{key[1]}_{key[2]}_metadata.csv")
                with open(path, newline="") as f:
                    rows = list(csv.DictReader(f))
                if rows and "airframe_family" not in rows[0]:
                    raise SystemExit(f"{path}: no airframe_family column (not a synth --families root?)")
                tables[key] = {r["img_name"]: r["airframe_family"] for r in rows}
            out.append(tables[key][p["img_name"]])
        return np.array(out)


def probe_names(model):
    """The tensors behind the anchored head's answer: the correction (the
    Mul of Tanh and the bound), the prior (the other input of the Add that
    takes it) and the pooled feature (the Flatten that feeds the head)."""
    nodes = model.graph.node
    tanh = [n for n in nodes if n.op_type == "Tanh"]
    if len(tanh) != 1:
        raise SystemExit("not an anchored model (its graph has no single Tanh)")
    corr = next(n.output[0] for n in nodes if n.op_type == "Mul" and tanh[0].output[0] in n.input)
    add = next(n for n in nodes if n.op_type == "Add" and corr in n.input)
    prior = next(i for i in add.input if i != corr)
    flat = [n.output[0] for n in nodes if n.op_type == "Flatten"]
    if not flat:
        raise SystemExit("no Flatten (pooled feature) in the graph")
    return corr, prior, flat[-1]


class Model:
    def __init__(self, path):
        m = onnx.load(path)
        meta = {p.key: p.value for p in m.metadata_props}
        if meta.get("dronedar.preprocessing") != PREPROCESSING:
            raise SystemExit(f"{path}: preprocessing {meta.get('dronedar.preprocessing')!r}")
        self.corr, self.prior, self.feat = probe_names(m)
        have = {o.name for o in m.graph.output}
        for name in (self.corr, self.prior, self.feat):
            if name not in have:
                m.graph.output.append(onnx.helper.make_empty_tensor_value_info(name))
        self.outs = ["range_ft", "log_var", self.corr, self.prior, self.feat]
        self.session = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])

    def run(self, crops, features, batch=256):
        parts = []
        for i in range(0, len(crops), batch):
            x = (crops[i : i + batch].astype(np.float32) / 255 - MEAN) / STD
            x = np.ascontiguousarray(x.transpose(0, 3, 1, 2))
            parts.append(self.session.run(self.outs, {"crop": x, "bbox": features[i : i + batch]}))
        r = [np.concatenate(p) for p in zip(*parts)]
        return {
            "range": r[0][:, 0],
            "sigma_rel": np.exp(0.5 * r[1][:, 0]) / r[0][:, 0],
            "c": r[2][:, 0],
            "prior": np.exp(r[3][:, 0]),
            "feat": r[4],
        }


def with_aspect(features, aspect):
    """`[w, h, w·h, w/(h+1e-6)]` reshaped to `aspect` at the same area,
    through the core's formula for the last feature."""
    f = features.copy()
    area = f[:, 0] * f[:, 1]
    f[:, 0] = np.sqrt(area * aspect)
    f[:, 1] = np.sqrt(area / aspect)
    f[:, 2] = f[:, 0] * f[:, 1]
    f[:, 3] = f[:, 0] / (f[:, 1] + 1e-6)
    return f


def main():
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("caches", nargs="+", metavar="NAME=CACHE.ddc")
    ap.add_argument("--train", required=True, help="the cache the model was trained on")
    ap.add_argument("--ensemble", nargs="*", default=[], help="other anchored models")
    a = ap.parse_args()
    named = []
    for c in a.caches:
        name, sep, path = c.partition("=")
        if not sep or not name or not path:
            ap.error(f"{c!r}: give NAME=CACHE.ddc")
        named.append((name, path))
    model = Model(a.model)
    others = [Model(p) for p in a.ensemble]

    train = Cache(a.train)
    ref = model.run(train.crops[train.splits == 0], train.features[train.splits == 0])["feat"]
    mu = ref.mean(0)
    _, s, vt = np.linalg.svd(ref - mu, full_matrices=False)
    whiten = {k: vt[:k].T / (s[:k] / np.sqrt(len(ref))) for k in (8, 32)}

    def distance(feat, k):
        return np.sqrt((((feat - mu) @ whiten[k]) ** 2).mean(1))

    scale = {k: np.median(distance(ref, k)) for k in whiten}
    print(f"# {os.path.basename(a.model)}: correction probe")
    print()
    print(f"Reference: the train split of {a.train} ({len(ref)} samples). c = ln(answer ÷ prior);")
    print("σ/r median relative σ; spread: median std of c across the model and --ensemble;")
    print("d8, d32: median Mahalanobis distance of the pooled feature, ÷ the train split's median.")
    print("c @ aspect A: mean c with every box given aspect A at its own area (width and height follow).")
    print()
    head = "| cache | split | family | n | MAE | prior MAE | mean c | true c | σ/r | spread | d8 | d32 |"
    head += "".join(f" c @ aspect {x:g} |" for x in ASPECTS)
    print(head)
    print("|---|---|---|---:" + "|---:" * (8 + len(ASPECTS)) + "|")
    for name, path in named:
        cache = train if os.path.abspath(path) == os.path.abspath(a.train) else Cache(path)
        r = model.run(cache.crops, cache.features)
        spread = None
        if others:
            cs = [r["c"]] + [o.run(cache.crops, cache.features)["c"] for o in others]
            spread = np.std(np.array(cs), axis=0)
        at = {x: model.run(cache.crops, with_aspect(cache.features, x))["c"] for x in ASPECTS}
        d = {k: distance(r["feat"], k) / scale[k] for k in whiten}
        true_c = np.log(cache.ranges / r["prior"])
        for split in sorted(set(cache.splits.tolist())):
            for fam in sorted(set(cache.families[cache.splits == split])):
                m = (cache.splits == split) & (cache.families == fam)
                t = cache.ranges[m]
                row = [
                    name,
                    SPLITS[split],
                    fam,
                    str(int(m.sum())),
                    f"{np.abs(r['range'][m] - t).mean():.2f}",
                    f"{np.abs(r['prior'][m] - t).mean():.2f}",
                    f"{r['c'][m].mean():+.3f}",
                    f"{true_c[m].mean():+.3f}",
                    f"{np.median(r['sigma_rel'][m]):.3f}",
                    "" if spread is None else f"{np.median(spread[m]):.3f}",
                    f"{np.median(d[8][m]):.2f}",
                    f"{np.median(d[32][m]):.2f}",
                ] + [f"{at[x][m].mean():+.3f}" for x in ASPECTS]
                print("| " + " | ".join(row) + " |")
    sys.stdout.flush()


if __name__ == "__main__":
    main()

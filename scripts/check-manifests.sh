#!/usr/bin/env bash
# Validates the Kubernetes manifests: yamllint on every file, and every
# resource of the base and of the rendered GPU overlay against the pinned
# Kubernetes version's schemas (kubernetes-validate, strict). Tools come
# from PyPI into a git-ignored venv.
set -euo pipefail

K8S_VERSION=1.34.0
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.cache/venv-k8s"
if [[ ! -x "$venv/bin/kubernetes-validate" ]]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet kubernetes-validate==1.37.0 yamllint==1.38.0 jsonpatch==1.47 pyyaml==6.0.3
fi

cd "$root/deploy/k8s"
"$venv/bin/yamllint" --strict -d '{extends: default, rules: {line-length: {max: 120}}}' .

out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
# No Go toolchain here for kustomize itself: this renders the two features
# the overlay uses (images.newTag, a JSON 6902 patch on a named target) so
# the GPU Deployment that would be applied is what gets validated.
"$venv/bin/python" - "$out" <<'PY'
import copy, os, sys, jsonpatch, yaml
out = sys.argv[1]
def load_kustomization(d):
    with open(os.path.join(d, "kustomization.yaml")) as f:
        return yaml.safe_load(f)
def render(d):
    k = load_kustomization(d)
    docs = []
    for r in k.get("resources", []):
        p = os.path.join(d, r)
        if os.path.isdir(p):
            docs += render(p)
        else:
            with open(p) as f:
                docs += [x for x in yaml.safe_load_all(f) if x]
    for img in k.get("images", []):
        for doc in docs:
            for c in doc.get("spec", {}).get("template", {}).get("spec", {}).get("containers", []):
                name, _, _ = c["image"].partition(":")
                if name == img["name"]:
                    c["image"] = f'{name}:{img["newTag"]}'
    for patch in k.get("patches", []):
        with open(os.path.join(d, patch["path"])) as f:
            ops = yaml.safe_load(f)
        t = patch["target"]
        hits = [i for i, doc in enumerate(docs)
                if doc["kind"] == t["kind"] and doc["metadata"]["name"] == t["name"]]
        if not hits:
            sys.exit(f"patch {patch['path']}: no {t['kind']}/{t['name']} to patch")
        for i in hits:
            docs[i] = jsonpatch.apply_patch(copy.deepcopy(docs[i]), ops)
    return docs
for name, d in [("base", "base"), ("gpu", "overlays/gpu")]:
    for i, doc in enumerate(render(d)):
        with open(os.path.join(out, f"{name}-{i}-{doc['kind']}.yaml"), "w") as f:
            yaml.safe_dump(doc, f)
PY
"$venv/bin/kubernetes-validate" --strict -k "$K8S_VERSION" "$out"/*.yaml
grep -q 'nvidia.com/gpu' "$out"/gpu-*Deployment.yaml
echo "manifests valid against Kubernetes $K8S_VERSION"

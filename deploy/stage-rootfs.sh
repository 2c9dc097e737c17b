#!/usr/bin/env bash
# Assembles the container image's runtime filesystem into a folder, exactly
# as the Dockerfile's final stage copies it (the Dockerfile calls this
# script), so the image's contents can be tested where no Docker engine runs.
#
#   deploy/stage-rootfs.sh OUT [--binary PATH] [--variant cpu|gpu] [--system-libs]
#
# --binary       use an already-built dronedar-server (default: build release)
# --system-libs  also copy the shared libraries the binary and onnxruntime
#                need (what the slim base image provides), so `chroot OUT`
#                can run it; used by the staged-image test.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
out=""; binary=""; variant=cpu; system_libs=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --binary) binary=$2; shift 2 ;;
    --variant) variant=$2; shift 2 ;;
    --system-libs) system_libs=1; shift ;;
    -*) echo "unknown option $1" >&2; exit 2 ;;
    *) out=$1; shift ;;
  esac
done
[[ -n "$out" ]] || { echo "usage: $0 OUT [--binary PATH] [--variant cpu|gpu] [--system-libs]" >&2; exit 2; }

if [[ -z "$binary" ]]; then
  (cd "$root" && cargo build --release --locked -p dronedar-server --bin dronedar-server)
  binary="$root/target/release/dronedar-server"
fi
lib=$(bash "$root/scripts/setup-onnxruntime.sh" "$variant" | tail -n 1)

mkdir -p "$out/usr/local/bin" "$out/opt/onnxruntime/lib" "$out/opt/dronedar/models" "$out/etc/dronedar" "$out/tmp"
install -m 0755 "$binary" "$out/usr/local/bin/dronedar-server"
cp "$(dirname "$lib")"/libonnxruntime* "$out/opt/onnxruntime/lib/"
install -m 0644 "$root/models/dronedar-default.onnx" "$out/opt/dronedar/models/"
install -m 0644 "$root/deploy/config/server.toml" "$out/etc/dronedar/server.toml"

if [[ "$system_libs" == 1 ]]; then
  for f in "$out/usr/local/bin/dronedar-server" "$out"/opt/onnxruntime/lib/libonnxruntime.so.*; do
    ldd "$f" | awk '$2 == "=>" && $3 ~ /^\// {print $3} $1 ~ /^\/.*ld-linux/ {print $1}'
  done | sort -u | while read -r so; do
    mkdir -p "$out$(dirname "$so")"
    cp -L "$so" "$out$so"
  done
fi
echo "$out"

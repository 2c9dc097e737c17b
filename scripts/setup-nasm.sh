#!/usr/bin/env bash
# nasm, the assembler libjpeg-turbo's x86 SIMD code (IDCT, upsampling,
# colour conversion) is written for. mozjpeg-sys builds libjpeg-turbo from
# source with its `nasm_simd` feature on, and uses SIMD only when `nasm` is
# on PATH at build time; without it the build still works, with a cargo
# warning, and JPEG decoding is slower (docs/BENCHMARKS.md, "Full 4K JPEG
# frames"). The core's tests compare row, band and whole decodes bit for bit
# in whichever build this is.
#
#   scripts/setup-nasm.sh     installs Debian's nasm when it is missing and
#                             apt-get can run (as root); otherwise says why
#                             not and exits 0, so `make` goes on without it.
#
# Run it before the first cargo build: a libjpeg already built without SIMD
# is not rebuilt when nasm appears later (`cargo clean -p mozjpeg-sys`).
set -euo pipefail

if command -v nasm > /dev/null; then
  exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
  echo "setup-nasm: installing Debian's nasm (for libjpeg-turbo's SIMD)" >&2
  if (apt-get install -y -q --no-install-recommends nasm > /dev/null 2>&1 \
      || { apt-get update -q > /dev/null 2>&1 \
           && apt-get install -y -q --no-install-recommends nasm > /dev/null 2>&1; }); then
    nasm -v >&2
    exit 0
  fi
  echo "setup-nasm: apt-get could not install nasm; JPEG decoding builds without SIMD" >&2
  exit 0
fi
echo "setup-nasm: nasm not found and cannot install it here (needs root and apt-get);" \
     "JPEG decoding builds without SIMD (install nasm for faster decodes)" >&2

#!/usr/bin/env bash
# Generates the seed corpus, then fuzzes every target for SECONDS each and
# prints libFuzzer's final stats line per target. Needs the nightly
# toolchain and cargo-fuzz (`cargo install cargo-fuzz --locked`).
#   bash fuzz/run.sh 600 [TARGET ...]      (default: every target)
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
shift || true
targets=("$@")
[[ ${#targets[@]} -gt 0 ]] || targets=(request_bytes request_fields dataset_text jpeg_bands jpeg_rows)
# Seeds first: make-seeds is an ordinary binary, without sanitizers.
cargo +nightly run --quiet --release --manifest-path fuzz/Cargo.toml --bin make-seeds -- fuzz/corpus/request_bytes
# The JPEG decoder is C (libjpeg-turbo, built by mozjpeg-sys): with clang it
# is compiled with libFuzzer's coverage counters and AddressSanitizer, so the
# fuzzer is guided inside it and its memory errors are caught; gcc cannot
# emit libFuzzer's counters, and without clang the C code is fuzzed blind
# (crashes still show).
if command -v clang >/dev/null; then
  export CC=clang CFLAGS="-fsanitize=fuzzer-no-link,address -g"
else
  echo "note: no clang; libjpeg is fuzzed without coverage guidance or ASan" >&2
fi
for t in "${targets[@]}"; do
  mkdir -p "fuzz/corpus/$t"
  echo "== $t for $secs s"
  cargo +nightly fuzz run "$t" "fuzz/corpus/$t" -- \
    -max_total_time="$secs" -rss_limit_mb=4096 -print_final_stats=1 2>&1 \
    | grep -E "^(stat::|#[0-9]+ +DONE|==[0-9]+==|SUMMARY|artifact_prefix|Test unit written)" || true
done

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
cargo +nightly run --quiet --release --manifest-path fuzz/Cargo.toml --bin make-seeds -- fuzz/corpus/request_bytes
for t in "${targets[@]}"; do
  mkdir -p "fuzz/corpus/$t"
  echo "== $t for $secs s"
  cargo +nightly fuzz run "$t" "fuzz/corpus/$t" -- \
    -max_total_time="$secs" -rss_limit_mb=4096 -print_final_stats=1 2>&1 \
    | grep -E "^(stat::|#[0-9]+ +DONE|==[0-9]+==|SUMMARY|artifact_prefix|Test unit written)" || true
done

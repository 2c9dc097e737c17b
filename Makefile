# Entry points. Both work on a fresh clone: they fetch onnxruntime's shared
# library from PyPI (pinned, checksummed) into .cache/ first.
#
#   make run    serve the shipped default model on 0.0.0.0:50051
#   make test   the whole test suite (what CI runs after fmt and clippy), the
#               Python client's pytest suite against the real server included

ORT_LIB := .cache/onnxruntime/1.31.1/cpu/libonnxruntime.so.1.31.1
export ORT_DYLIB_PATH := $(abspath $(ORT_LIB))

.PHONY: run test setup lint check-onnx bench soak

setup: $(ORT_LIB)
	@bash scripts/setup-nasm.sh

$(ORT_LIB): scripts/setup-onnxruntime.sh
	bash scripts/setup-onnxruntime.sh cpu

run: setup
	cargo run --release --bin dronedar-server -- --model models/dronedar-default.onnx

test: setup
	cargo test --workspace
	bash scripts/python-client-tests.sh

lint:
	cargo fmt --all --check
	python3 scripts/check-imports.py
	cargo clippy --workspace --all-targets -- -D warnings

# Python's onnx.checker (full_check) on the shipped model; installs onnx from
# PyPI into .cache/venv-onnx. `make test` also checks freshly exported graphs.
check-onnx:
	bash scripts/check-onnx.sh models/*.onnx

# The benchmark report (release build; several minutes): docs/BENCHMARKS.md.
bench: setup
	cargo run --release --example benchmark -- --out docs/BENCHMARKS.md --operations docs/OPERATIONS.md

# The soak test (release server as a child process, SOAK_S seconds at ~60 %
# of its measured capacity, mixed traffic): docs/soak/soak-$(SOAK_S)s.md, its
# CSVs and a PNG plot. Exits non-zero when a criterion fails, after the plot.
SOAK_S ?= 600
soak: setup
	cargo build --release --bin dronedar-server --example soak
	target/release/examples/soak --seconds $(SOAK_S) --out docs/soak; rc=$$?; \
	  bash scripts/soak-plot.sh docs/soak/soak-$(SOAK_S)s || rc=1; exit $$rc

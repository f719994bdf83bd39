# One entry point per chore. `make test` is the README's test command and what CI runs.
PYTHON ?= python

.PHONY: dev test test-rust test-python lint bench stubtest demo fuzz

dev:            ## build the extension in release mode into the active venv (editable)
	maturin develop --release

test: test-rust test-python

test-rust:
	cargo test --workspace --exclude tenext-py --profile test-checked

test-python:
	$(PYTHON) -m pytest -q

lint:
	cargo clippy --workspace --all-targets -- -D warnings
	ruff check python tests benches

stubtest:
	$(PYTHON) -m mypy.stubtest tenext._core

bench:
	cargo bench -p tenext-benches
	$(PYTHON) benches/bench_engine.py

demo:
	$(PYTHON) -m tenext.infer --demo --out tenext-out

# Fuzzing (not in CI): every cargo-fuzz target and every Python reader for FUZZ_SECONDS each.
# cargo-fuzz needs libFuzzer's nightly-only flags: RUSTC_BOOTSTRAP=1 unlocks them on stable.
# Needs `cargo install cargo-fuzz` and `pip install atheris`. Findings land in fuzz/artifacts/ (Rust)
# and the current directory (Python); each one becomes a file under fuzz/python/regressions or a unit test.
FUZZ_SECONDS ?= 600
RUST_FUZZ_TARGETS = voxelize kernel_map downsample spatial rrt
PY_FUZZ_FORMATS = bin npy pcd ply las pointcloud2

fuzz:
	cd fuzz && for t in $(RUST_FUZZ_TARGETS); do \
	  RUSTC_BOOTSTRAP=1 cargo fuzz run -O $$t -- -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=2048 || exit 1; done
	for f in $(PY_FUZZ_FORMATS); do \
	  $(PYTHON) fuzz/python/fuzz_readers.py $$f -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=2048 -timeout=10 || exit 1; done

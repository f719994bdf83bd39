# One entry point per chore. `make test` is the README's test command and what CI runs.
PYTHON ?= python

.PHONY: dev test test-rust test-python lint bench stubtest demo

dev:            ## build the extension in release mode into the active venv (editable)
	maturin develop --release

test: test-rust test-python

test-rust:
	cargo test --workspace --exclude tenext-py --release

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

# granstep: the two promised commands are `make demo` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.deps-installed

.PHONY: demo test test-rust test-python venv develop binary lint fmt bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-cache-dir "maturin>=1.7,<2" numpy polars pyarrow scipy matplotlib tqdm pytest hypothesis ruff pandas duckdb "dask[distributed]" pymunk meshio imageio vtk
	touch $(STAMP)

venv: $(STAMP)

# Release build of the extension into the venv (maturin's mixed layout).
develop: $(STAMP)
	VIRTUAL_ENV=$(abspath $(VENV)) PATH=$(abspath $(VENV))/bin:$$PATH \
	  $(VENV)/bin/maturin develop --release -q

binary:
	cargo build --release -p cdsolver --bin cdsolver

test-rust:
	cargo test --release -p cdsolver

test-python: develop binary
	$(PY) -m pytest -q

test: test-rust test-python

demo: develop binary
	$(VENV)/bin/granstep demo --out demo-output

bench: develop binary
	cargo bench -p cdsolver
	$(VENV)/bin/granstep bench

lint:
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc --no-deps -p cdsolver
	RUSTDOCFLAGS="-D warnings" cargo doc --no-deps -p cdsolver --document-private-items
	$(VENV)/bin/ruff check python tests
	$(VENV)/bin/ruff format --check python tests

fmt:
	cargo fmt --all
	$(VENV)/bin/ruff format python tests
	$(VENV)/bin/ruff check --fix python tests

clean:
	cargo clean
	rm -rf $(VENV) demo-output

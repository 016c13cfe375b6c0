# fpgait: two commands for a newcomer on a fresh machine.
#   make demo   solve the shipped swing-phase and linear examples
#   make test   build everything and run every test (Rust and Python)
# Each target installs what it needs (a virtual environment in .venv from PyPI).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
BIN    := target/release/fpgait
OUT    ?= out

.PHONY: demo test build venv bench fmt clean

$(VENV)/.stamp: requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements-dev.txt
	touch $@

venv: $(VENV)/.stamp

build:
	cargo build --release -p fp-cli

test: venv build
	cargo test --release --workspace
	FPGAIT_BIN=$(BIN) $(PY) -m pytest -q tests/python

demo: build
	$(BIN) check examples/swing.toml
	$(BIN) solve examples/swing.toml --out $(OUT)/swing
	$(BIN) solve examples/linear.toml --out $(OUT)/linear

bench: venv
	cargo bench -p fp-core --bench operators

fmt:
	cargo fmt --all

clean:
	cargo clean
	rm -rf $(VENV) $(OUT)

# fpgait: two commands for a newcomer on a fresh machine.
#   make demo   solve the shipped swing-phase and linear examples, identify a model from
#               (synthetic) telemetry and solve with it, map the risk of toe-off states,
#               sweep the knee valve at two walking speeds and recommend a setting
#   make test   build everything and run every test (Rust and Python)
# Each target installs what it needs (a virtual environment in .venv from PyPI, the
# fpgait wheel built from this checkout by maturin).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
BIN    := target/release/fpgait
OUT    ?= out

.PHONY: demo test lint build wheel venv bench fuzz fmt clean

$(VENV)/.stamp: requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements-dev.txt
	touch $@

venv: $(VENV)/.stamp

build:
	cargo build --release -p fp-cli

# The wheel (maturin, via pip) installed into the virtual environment.
wheel: venv
	$(VENV)/bin/pip install --quiet --force-reinstall --no-deps .

# Formatting, lints with warnings denied, rustdoc, and every integration test wired.
# rustdoc runs in the release profile so that it reuses the dependencies' metadata that
# clippy just checked (in the dev profile it checks them all again: 2 of CI's minutes).
lint: venv
	cargo fmt --all --check
	cargo clippy --workspace --all-targets --release -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --release --quiet
	$(VENV)/bin/ruff check python tests/python benches examples tools
	$(VENV)/bin/ruff format --check python tests/python benches examples tools
	$(PY) tools/check_tests_wired.py

# `cargo test` builds target/release/fpgait for the CLI tests (the workspace's feature
# set, the same code and flags as `make build`), and the Python tests run that binary:
# building it separately first would compile fp-core twice. `--tests` runs every unit and
# integration test but does not build the examples (measurement programs, which clippy
# checks above); the doc tests run on their own (`--doc` cannot be combined; on the whole
# workspace, so that the features stay those built above: cargo notes that fp-py's
# cdylib has none).
test: venv lint wheel
	cargo test --release --tests
	cargo test --release --doc
	FPGAIT_BIN=$(BIN) $(PY) -m pytest -q --durations=12 tests/python

demo: build wheel
	$(BIN) check examples/swing.toml
	$(BIN) solve examples/swing.toml --out $(OUT)/swing
	$(BIN) mc examples/swing.toml --paths 50000 --out $(OUT)/swing_mc
	$(BIN) risk examples/swing.toml --out $(OUT)/swing_risk
	$(PY) -m fpgait.cli report $(OUT)/swing_risk --out $(OUT)/figures_risk --format png
	$(BIN) solve examples/linear.toml --out $(OUT)/linear
	$(PY) examples/swing_knee_marginal.py --out $(OUT)/knee_marginal.png
	$(BIN) spectrum examples/hanging_leg.toml --modes 12 --out $(OUT)/spectrum
	$(PY) -m fpgait.cli report $(OUT)/spectrum --out $(OUT)/figures_spectrum --format png
	$(PY) -m fpgait.cli telemetry synth --out $(OUT)/telemetry
	$(PY) -m fpgait.cli train examples/train.toml --telemetry $(OUT)/telemetry/telemetry.csv --out $(OUT)/neural_sde
	$(BIN) solve $(OUT)/neural_sde/solve.toml --out $(OUT)/neural_sde/solve --quiet
	$(PY) -m fpgait.cli identify $(OUT)/telemetry/telemetry.csv --prior $(OUT)/telemetry/prior_1dof.toml --out $(OUT)/hip_kernel
	$(PY) -m fpgait.cli report $(OUT)/swing --mc $(OUT)/swing_mc --out $(OUT)/figures
	$(BIN) control examples/swing.toml --cells 12,32,12,32 --out $(OUT)/swing_control
	$(BIN) mc examples/swing.toml --policy $(OUT)/swing_control --paths 50000 --out $(OUT)/swing_control_mc
	$(PY) -m fpgait.cli report $(OUT)/swing_control --out $(OUT)/figures_control --format png
	$(PY) -m fpgait.cli sweep examples/valve_sweep.toml --out $(OUT)/valve_sweep --workers 2

bench: venv build wheel
	-$(VENV)/bin/pip install --quiet jax  # the JAX row of mc_vs_fp.py; skipped if this fails
	cargo bench -p fp-core --bench operators
	$(PY) benches/mc_vs_fp.py
	FPGAIT_BIN=$(BIN) $(PY) benches/moving_frame_study.py
	$(PY) benches/sweep_scaling.py
	$(PY) benches/control_step.py
	$(PY) benches/mc_schemes.py
	FPGAIT_BIN=$(BIN) $(PY) benches/time_to_answer.py
	cargo run --release -p fp-core --example spectral_scaling -- lu 9 12 15
	cargo run --release -p fp-core --example spectral_scaling -- propagator 24 36
	cargo run --release -p fp-core --example stationary_measure -- 48 0.05

# The property-based fuzzers for longer than `make test` runs them (tests/fuzz.rs; the
# Python side: tests/python/test_telemetry_corpus.py with more hypothesis examples).
fuzz: venv
	PROPTEST_CASES=20000 cargo test --release --test fp_core -- fuzz::
	$(PY) -m pytest -q tests/python/test_telemetry_corpus.py --hypothesis-profile=fuzz

fmt: venv
	cargo fmt --all
	$(VENV)/bin/ruff format python tests/python benches examples tools

clean:
	cargo clean
	rm -rf $(VENV) $(OUT)

# Two commands: `make demo` and `make test`. Each sets up what it needs on a fresh machine:
# Debian packages (only those missing), a .venv with the pinned Python packages, then runs.
# `make test` lints (ruff, configured in pyproject.toml) before it runs pytest.
SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
EXTRAS ?= all
# Debian packages the project needs at run or test time (installed only when missing).
APT_PACKAGES ?= verilator iverilog gcc gcc-arm-linux-gnueabihf libc6-dev-armhf-cross qemu-user \
  fonts-dkg-handwriting fonts-breip fonts-femkeklaver fonts-rufscript fonts-kristi fonts-klee \
  fonts-dancingscript fonts-kaushanscript fonts-comic-neue
STAMP := $(VENV)/.installed-$(EXTRAS)
PYTEST_ARGS ?=

.PHONY: setup sysdeps demo lint test test-slow bench bench-quick clean help

help:
	@echo "make demo        run the main job end to end on the shipped artifacts"
	@echo "make test        lint, then run the test suite (slow checks excluded; make test-slow runs them)"
	@echo "make lint        ruff check over the whole repository"
	@echo "make bench       run every benchmark at full size and rewrite benchmarks/results/ (hours)"
	@echo "make bench-quick every benchmark at a reduced size into benchmarks/results/quick/ (git-ignored)"
	@echo "make setup       create $(VENV) and install the pinned packages"

sysdeps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory sysdeps
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e ".[$(EXTRAS)]" 2>&1 \
	  | { grep -v "is ignored: it is neither a file nor a directory" || true; }
	@touch $@

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/edgeflight demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: $(STAMP) lint
	$(PY) -m pytest $(PYTEST_ARGS)

test-slow: $(STAMP)
	$(PY) -m pytest -m slow $(PYTEST_ARGS)

# Every benchmark, with the arguments that produced the committed results. SYNTH=1 also runs
# ECP5 synthesis of the 16-lane array (4 nextpnr seeds; slow on 2 cores).
SYNTH ?=
RTL_SYNTH_ARGS := $(if $(SYNTH),--synth --seeds 4,)

bench: $(STAMP)
	$(PY) benchmarks/bench_uav.py
	$(PY) benchmarks/bench_export.py --thesis
	$(PY) benchmarks/bench_hls4ml.py
	$(PY) benchmarks/bench_byo.py
	$(PY) benchmarks/bench_tracker.py
	$(PY) benchmarks/bench_planner.py --ablation --ablation-minutes 5 --ablation-episodes 3000
	$(PY) benchmarks/bench_planner.py --field --field-name planner_field_dist --field-families thesis,rooms,dense,maze,gaps
	$(PY) benchmarks/bench_gains.py
	$(PY) benchmarks/bench_prune.py
	$(PY) benchmarks/bench_rtl.py --vectors 1000 --planner-vectors 2 $(RTL_SYNTH_ARGS)
	$(PY) benchmarks/bench_sitl.py
	$(PY) benchmarks/bench_sitl_fleet.py
	$(PY) benchmarks/bench_fly.py --rtl
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_seeds.py
	$(PY) benchmarks/bench_hwr.py --words 300 --tune
	$(PY) benchmarks/bench_hwr.py --profile
	$(PY) benchmarks/bench_hardening.py

# The same scripts at reduced sizes (minutes, not hours), a smoke test of every benchmark.
# Results go to benchmarks/results/quick/, which git ignores: the committed results stay.
bench-quick: export EDGEFLIGHT_BENCH_RESULTS := $(CURDIR)/benchmarks/results/quick
bench-quick: $(STAMP)
	$(PY) benchmarks/bench_uav.py --quick
	$(PY) benchmarks/bench_export.py --quick
	$(PY) benchmarks/bench_hls4ml.py --quick
	$(PY) benchmarks/bench_tracker.py --quick
	$(PY) benchmarks/bench_planner.py --quick
	$(PY) benchmarks/bench_gains.py --quick
	$(PY) benchmarks/bench_prune.py --quick
	$(PY) benchmarks/bench_rtl.py --quick
	$(PY) benchmarks/bench_sitl.py --quick
	$(PY) benchmarks/bench_sitl_fleet.py --quick
	$(PY) benchmarks/bench_fly.py --quick
	$(PY) benchmarks/bench_sweep.py --quick
	$(PY) benchmarks/bench_seeds.py --quick
	$(PY) benchmarks/bench_hwr.py --quick
	$(PY) benchmarks/bench_hardening.py --quick

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache demo_out benchmarks/results/quick

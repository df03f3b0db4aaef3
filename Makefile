# gapref: `make demo` and `make test` set everything up on first use (a fresh Debian machine
# as root, or any Linux with Python 3.11+), then run. See README.md.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
RUNTIME := $(VENV)/.runtime
STAMP := $(VENV)/.installed
# torch only for the Stable-Baselines3 comparisons (dev): its CPU build, since an unpinned
# torch would pull a multi-GB CUDA build.
TORCH := torch==2.13.0
DEMO_OUT := runs/demo-$(shell date +%Y%m%d-%H%M%S)

.PHONY: demo test test-slow bench lint clean-venv

# Debian packages: Chromium for the browser test, Mesa's EGL for MuJoCo's offscreen clips.
DEB_PACKAGES := chromium libegl1 libegl-mesa0 libgl1-mesa-dri

# gapref itself: JAX's CPU wheels and the rest of pyproject.toml's dependencies, at the
# versions constraints.txt names (those the docs' figures were measured with).
$(RUNTIME): pyproject.toml constraints.txt
	@if ! command -v chromium >/dev/null 2>&1 || ! ldconfig -p | grep -q libEGL_mesa; then \
		if [ "$$(id -u)" = 0 ]; then \
			apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(DEB_PACKAGES); \
		else \
			echo "note: run 'sudo apt-get install $(DEB_PACKAGES)' for clips and the browser test"; \
		fi; \
	fi
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e .
	touch $(RUNTIME)

# The tests and benchmarks: pytest, linters, and torch with SB3 and SBX to compare against.
$(STAMP): $(RUNTIME)
	$(PY) -m pip install --quiet $(TORCH)
	$(PY) -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

## demo: HalfCheetah-v5 taught to run by a simulated person's 60 labels (human-100, the preset
## the grid recommends to a person), 30,000 env steps on two threads; ends with its report's path
demo: $(RUNTIME)
	MUJOCO_GL=egl $(VENV)/bin/gapref train --env HalfCheetah-v5 --method human-100 \
		--steps 30000 --threads 2 --out $(DEMO_OUT)

## test: the linters, then the fast test suite
test: $(STAMP) lint
	$(PY) -m pytest

# Ray, for the distributed grid's test (the slow tests install it; gapref runs without it).
RAY_STAMP := $(VENV)/.ray
$(RAY_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -c constraints.txt -e ".[ray]"
	touch $(RAY_STAMP)

## test-slow: the slow tests (kill -9 at twelve random moments of one run, a disk that fills
## mid-run, a grid on Ray against the local backend); installs Ray first
test-slow: $(RAY_STAMP)
	$(PY) -m pytest -m slow

## bench: the SAC throughput benchmark against Stable-Baselines3 and SBX
bench: $(STAMP)
	cd benchmarks && ../$(PY) sac_throughput.py

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks examples
	$(VENV)/bin/mypy src

clean-venv:
	rm -rf $(VENV)

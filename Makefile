# Two commands do all the set-up and work: `make demo` (the embedded end-to-end training demo) and
# `make test` (ruff + the whole suite).
# Each bootstraps a .venv idempotently: a second run installs nothing.
#
# torch is pinned. The default is the CPU build; GPU users install the CUDA build of the same release
# first (see README, "GPU install"), and the stamp below keeps it.

PYTHON ?= python3
VENV   ?= .venv
TORCH  ?= torch==2.13.0
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.amb3r-installed

.PHONY: install browser demo ablations test lint pytest bench-frontend bench-train gpu-check clean

install: $(STAMP) browser

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Re-run only when the dependency list changes.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install --quiet "$(TORCH)"
	$(BIN)/pip install --quiet -e ".[dev]"
	@touch $@

# Chromium for the viewer's headless-browser screenshot test (tests/pipelines/test_viewer_screenshot.py):
# Debian's package, best-effort (only as root with apt-get; otherwise that test skips); never fails a target.
browser:
	@command -v chromium >/dev/null || (command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ] && \
	  timeout 600 sh -c 'apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium' \
	  || echo "chromium not installed: the viewer screenshot test will skip")

lint: $(STAMP)
	$(BIN)/ruff check src tests data_prep benchmarks

# Two pytest-xdist workers by default: the suite is mostly single-threaded (tiny models, subprocesses), so
# two workers on two cores take ~8 instead of ~12.5 minutes. A file's tests stay on one worker
# (--dist loadfile) so its module/session fixtures (the fitted tiny front-end, the shards) are built once.
# PYTEST_WORKERS=0 runs it serially; PYTEST_ARGS adds pytest options (e.g. "-k vo").
PYTEST_WORKERS ?= 2
PYTEST_ARGS ?=
pytest: $(STAMP) browser
	$(BIN)/pytest -q -n $(PYTEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

test: lint pytest

# synthetic shards -> tiny front-end -> back-end -> scale head -> front-end vs back-end table
# (outputs/demo/results.json). AMB3R_DEMO_THREADS=1 on a busy machine.
# DEMO_ARGS adds options, e.g. "--seed 1" or "--scene-types indoor,object,driving,outdoor" (the four-type mix)
DEMO_ARGS ?=
demo: $(STAMP)
	$(BIN)/python -m amb3r.cli.demo --out outputs/demo $(DEMO_ARGS)

# the back-end ablation study: small front-end, then one Hydra sweep over conf/experiment/ablation_* and
# paper_backend, held-out table with 95 % intervals (outputs/ablations/{table.md,results.json,curves.png});
# resumable. ABLATIONS_ARGS="--size full" for the 60-minute size, "--size tiny" for a seconds-long check.
ABLATIONS_ARGS ?=
ablations: $(STAMP)
	$(BIN)/python -m amb3r.cli.ablations --out outputs/ablations $(ABLATIONS_ARGS)

bench-frontend: $(STAMP)
	$(BIN)/python benchmarks/frontend.py

bench-train: $(STAMP)
	$(BIN)/python benchmarks/train.py

# every CUDA-only path checked and measured on one GPU in <= 8 min (benchmarks/README.md); without CUDA
# the same plumbing at tiny size on the CPU
gpu-check: $(STAMP)
	$(BIN)/python benchmarks/gpu_check.py --out gpu_check.json

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis

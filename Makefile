# Two commands set up and run everything on a fresh machine:
#   make train   -- a short default training run (creates .venv on first use)
#   make test    -- the test suite (creates .venv on first use)
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# The CPU wheel; pip takes it from the local wheel cache where there is one.
TORCH_SPEC ?= torch==2.13.0
# `make train` is a short run; the paper trains N = 20000 steps (make train TRAIN_STEPS=20000).
# 3000 steps (Eg-ac's guide until its cutoff, then the actor evaluated alone) is the
# shortest run measured whose policy clearly beats random: success 1.00 vs 0.19 on held-out
# episodes, 2 min 8 s on the 2-core CPU shared with three busy jobs (2000 steps: 0.44).
TRAIN_STEPS ?= 3000

.PHONY: venv train test lint bench clean
venv: $(STAMP)

PLUGIN := plugins/hydra_egac_population_launcher

$(STAMP): pyproject.toml $(PLUGIN)/pyproject.toml $(wildcard $(PLUGIN)/hydra_plugins/*/*.py)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# Install a CPU torch only where no torch is present: a CUDA torch already
	# installed (e.g. on a GPU box) is kept, and pip never pulls the multi-GB CUDA wheel.
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q $(TORCH_SPEC)
	$(PY) -m pip install -q -e ".[dev,launchers,ray,figures]"
	# hydra/launcher=population: a normal (not editable) install, so that Hydra's scan of
	# the hydra_plugins namespace finds it (see its pyproject.toml).
	$(PY) -m pip install -q ./$(PLUGIN)
	touch $(STAMP)

train: $(STAMP)
	$(PY) -m egac.train +algo=egac train.total_steps=$(TRAIN_STEPS) $(ARGS)

test: $(STAMP)
	$(PY) -m pytest $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check egac tests benchmarks plugins

bench: $(STAMP)
	$(PY) benchmarks/bench_sim.py

clean:
	rm -rf $(VENV) build dist *.egg-info

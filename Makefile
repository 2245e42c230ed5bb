# Two commands on a fresh machine:  `make demo` (the main job) and `make test`.
# Both create or reuse the virtual environment .venv and install what they need.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The tests also run the sweep's Dask engine and the Gymnasium environment: their optional
# extras, kept out of the default install.
CLUSTER_STAMP := $(VENV)/.installed-cluster

.PHONY: demo test bench venv clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

$(CLUSTER_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,cluster,gym]'
	touch $(CLUSTER_STAMP)

venv: $(STAMP)

## The main job: a learning grasp campaign on the simulated twin.
demo: $(STAMP)
	$(BIN)/rvm2 campaign --trials 300 --strategies paper,trial-and-error --out results/demo --fresh

## The test suite (with the cluster and gym extras, so the sweep's Dask engine and sim_twin.gym are tested too).
test: $(CLUSTER_STAMP)
	$(BIN)/python -m pytest -q

## Benchmarks (print figures; no pass/fail). tools.bench.speed: campaign grasps/s (geometric
## and rendered, fast path on and off, before), the profile split and the KB save time;
## tools.bench.learning: appearance learning per scene against the twin's truth.
bench: $(STAMP)
	$(BIN)/python -m tools.bench.speed
	$(BIN)/python -m tools.bench.driver
	$(BIN)/python -m tools.bench.twin
	$(BIN)/python -m tools.bench.vision
	$(BIN)/python -m tools.bench.kb
	$(BIN)/python -m tools.bench.learning --seeds 1-5

clean:
	rm -rf $(VENV) results .pytest_cache

# Two commands on a fresh machine:  `make demo` (the main job) and `make test`.
# Both create or reuse the virtual environment .venv and install what they need.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The tests also run the sweep's Dask engine and the Gymnasium environment: their optional
# extras, kept out of the default install.
CLUSTER_STAMP := $(VENV)/.installed-cluster
# The recordings' extra (MCAP, H.264 videos): the demo writes both, the tests read them back.
EXPORT_STAMP := $(VENV)/.installed-export

.PHONY: demo test bench venv clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

$(CLUSTER_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,cluster,gym]'
	touch $(CLUSTER_STAMP)

$(EXPORT_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[export]'
	touch $(EXPORT_STAMP)

venv: $(STAMP)

## The main job: a learning grasp campaign on the simulated twin; then one grasp seen through
## the rendered cameras, kept as a video and an MCAP file (Foxglove, Rerun: docs/recordings.md).
demo: $(EXPORT_STAMP)
	$(BIN)/rvm2 campaign --trials 300 --strategies paper,trial-and-error --out results/demo --fresh
	@mkdir -p results/demo-grasp
	$(BIN)/rvm2 campaign --trials 1 --strategies paper --cameras rendered --record results/demo-grasp/record --keep all \
		--log results/demo-grasp/lines.jsonl --out results/demo-grasp --fresh --no-plots
	$(BIN)/rvm2 export results/demo-grasp --mcap results/demo-grasp/grasp.mcap
	@echo "one rendered grasp: the video results/demo-grasp/record/paper-0001.mp4 (H.264), the MCAP file"
	@echo "results/demo-grasp/grasp.mcap (both cameras, detections, joints, serial lines, ground truth):"
	@echo "open it with 'rerun results/demo-grasp/grasp.mcap' or in Foxglove (docs/recordings.md)"

## The test suite (with the cluster, gym and export extras, so the sweep's Dask engine,
## sim_twin.gym and the recordings are tested too).
test: $(CLUSTER_STAMP) $(EXPORT_STAMP)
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

# Entry points: `make run` (the main job), `make scene` (the scene-aware recipe, beyond the paper)
# and `make test`. Each sets up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
DATA ?= data/synth_default
RUN ?= runs/main_job
SCENE_DATA ?= data/synth_views
SCENE_RUN ?= runs/scene_job

.PHONY: run scene test setup clean-data

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

setup: $(VENV)/.installed

# Main job: build the default synthetic benchmark (with summary.json and contact_sheet.png) if it
# is missing, train the ERD feature extractors once per dataset (before training, so that every
# validation logs a quick Motion FID), train the full model (mdpc) on the CPU within the
# cpu_budget experiment's time, then evaluate it (Motion FID, non-collision, diversity, what a
# viewer sees, and the scene-agnostic reference rows).
run: $(VENV)/.installed
	test -f $(DATA)/index.json || $(BIN)/sgm-data source=synth preset=default out=$(DATA) seed=0
	test -f $(DATA)/erd/erd_bundle.pt || $(BIN)/sgm-eval task=train_erd data.root=$(DATA)
	$(BIN)/sgm-train data.root=$(DATA) experiment=cpu_budget run_dir=$(RUN)
	$(BIN)/sgm-eval ckpt=$(RUN)/checkpoints/final.ckpt data.root=$(DATA) max_windows=500

# The scene-aware recipe (experiment=cpu_budget_scene: the paper's full model plus the scene terms
# of docs/results/scene_probes.md) on the `views` benchmark, whose 112 training images it needs:
# 1,600 batches, 85-105 minutes of one AVX2 core (3.4 h of a slow Zen-1 one); then the main job's evaluation with intervals
# (200 sequence-level bootstrap replicates, ~1.5 min more), which issue 20's targets are read with.
scene: $(VENV)/.installed
	test -f $(SCENE_DATA)/index.json || $(BIN)/sgm-data source=synth preset=views out=$(SCENE_DATA) seed=0
	test -f $(SCENE_DATA)/erd/erd_bundle.pt || $(BIN)/sgm-eval task=train_erd data.root=$(SCENE_DATA)
	$(BIN)/sgm-train data.root=$(SCENE_DATA) experiment=cpu_budget_scene run_dir=$(SCENE_RUN)
	$(BIN)/sgm-eval ckpt=$(SCENE_RUN)/checkpoints/final.ckpt data.root=$(SCENE_DATA) max_windows=500 bootstrap.replicates=200

# The suite on TEST_WORKERS pytest-xdist workers of one torch thread each (its tiny tensors gain
# little from a second thread; a second process gains a core). --dist loadfile keeps each test
# file on one worker, so that its module fixtures are built once. TEST_WORKERS=0: one process.
# --durations lists the slowest tests at the end: what to trim when a slower machine runs over.
TEST_WORKERS ?= 2
test: $(VENV)/.installed
	OMP_NUM_THREADS=1 $(BIN)/pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=20

clean-data:
	rm -rf data

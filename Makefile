# Two entry points: `make run` (the main job) and `make test`. Each sets up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
DATA ?= data/synth_default

.PHONY: run test setup clean-data

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

setup: $(VENV)/.installed

# Main job: build the default synthetic benchmark and its summary (summary.json, contact_sheet.png).
run: $(VENV)/.installed
	$(BIN)/sgm-data source=synth preset=default out=$(DATA) seed=0 overwrite=true

test: $(VENV)/.installed
	$(BIN)/pytest -q

clean-data:
	rm -rf data

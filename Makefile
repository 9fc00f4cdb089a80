# The two commands of the README: `make run` (the paper scenario end to end: emulator
# and bidder as separate processes over Zenoh) and `make test`. Both create the virtual
# environment and install on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RUN_DIR ?= runs/paper

.PHONY: run test test-slow bench data clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --upgrade pip
	# torch first, pinned: it is the CPU build on local disk (see DEVELOPERS.md).
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/pricemaker run --config configs/paper.yaml --out $(RUN_DIR)

test: $(STAMP)
	$(BIN)/python -m pytest -n 2

test-slow: $(STAMP)
	$(BIN)/python -m pytest -n 2 -m slow

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_foundation.py
	$(BIN)/python benchmarks/bench_services.py

# Rebuild the shipped dataset from the raw AEMO reports (needs ../shared/data/aemo).
data: $(STAMP)
	$(BIN)/pricemaker data build --source ../shared/data/aemo/PUBLIC_PRICES

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis

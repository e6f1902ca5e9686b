# Set-up and the two quick-start jobs. torch is pinned to the CPU build that lies on
# this machine's disk; a looser pin would pull a multi-GB CUDA build.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test lint clean differential paper

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,ray]'
	touch $(STAMP)

setup: $(STAMP)

# Lint and compile every shipped spec, then fuzz the shipped Highway DQN for a minute.
demo: $(STAMP)
	$(BIN)/pifuzz lint --strict specs/*.relax
	for spec in specs/*.relax; do $(BIN)/pifuzz compile $$spec -o build/$$(basename $$spec .relax).json || exit 1; done
	rm -rf runs/demo
	$(BIN)/pifuzz fuzz build/highway.json --out runs/demo --time-limit 60 --seed 0
	$(BIN)/pifuzz report runs/demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

# The long differential run of the compiler's proofs (>= 100,000 random specs; long).
differential: $(STAMP)
	$(BIN)/python bench/bench_differential.py --examples 100000 --out build/differential

# The paper's Figure 3 and Table 1 from repeated campaigns (about an hour on 2 cores;
# PRESET=quick for a few minutes). Re-running reuses finished campaigns.
PRESET ?= full
paper: $(STAMP)
	$(BIN)/python bench/reproduce_paper.py --preset $(PRESET) --out build/paper_$(PRESET)

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build runs .pytest_cache

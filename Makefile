# gbmpc: every target does its own set-up, so a fresh clone needs only `make demo` or `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: install codegen graphs test bench demo sweeps clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $@

install: $(STAMP)

codegen: install
	$(BIN)/python -m codegen

graphs: codegen
	$(BIN)/python -m graphbuild

test: codegen
	$(BIN)/python -m pytest

# MuJoCo (the benchmark's reference and the tests' second plant, runtime/sim/mujoco_plant.py) comes with
# the test extra; the runtime proper does not need it.
bench: graphs
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test,bench]'
	$(BIN)/python -m bench

# The main job: the paper's scenario nominal, under noise and under model error; figures in out/;
# the graphs' own figures (paper Figs. 4-6, edge margins) and their switch table in out/graphs/.
demo: graphs
	$(BIN)/python -m runtime simulate --demo --out out
	$(BIN)/python -m runtime graphs plot --out out/graphs
	$(BIN)/python -m runtime graphs switch

# Robustness sweeps (docs/robustness.md): every variant versus noise, model error and a push.
sweeps: graphs
	$(BIN)/python -m runtime sweep --all --seeds 100 --out out/sweeps

clean:
	rm -rf build out

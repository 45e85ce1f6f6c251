# gbmpc: every target does its own set-up, so a fresh clone needs only `make demo` or `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: install codegen graphs test bench demo clean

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

bench: codegen
	$(BIN)/python -m bench

# The main job. Until the closed-loop simulator lands it ends with the graph build and its summary.
demo: graphs
	@echo "graphs: build/graphs.h5 (summary above)"

clean:
	rm -rf build out

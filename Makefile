# dockxai: two commands on a fresh machine, `make all` and `make test`.
SHELL := /bin/bash
.DELETE_ON_ERROR:
.DEFAULT_GOAL := all

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.install.stamp
DATA ?= data
DOCKXAI := $(BIN)/dockxai --data-dir $(DATA)

.PHONY: install test bench all clean

install: $(STAMP)

# torch first, pinned: it is the CPU build on disk; a looser pin pulls a CUDA build.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

all: $(STAMP) $(DATA)/simulate/trace.parquet

$(DATA)/simulate/trace.parquet: $(STAMP)
	$(DOCKXAI) simulate

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
	find $(DATA) -mindepth 1 ! -name README.md -exec rm -rf {} +

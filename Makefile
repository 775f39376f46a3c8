# Quick start: `make reproduce` and `make test`. Both create .venv on first use.
# `make reproduce` (and bench) installs the core package only; `make test` and `make lint` add the
# test, lint, docs and rl extras (the docs build and the SB3 example are tests); `make docs` builds the site.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
CORE := $(VENV)/.installed-core
DEV := $(VENV)/.installed-dev
DOCS := $(VENV)/.installed-docs

.PHONY: install test lint format reproduce bench docs clean

$(CORE): pyproject.toml
	@echo "make: installing into $(VENV) (1-3 minutes on first use; pip prints what it installs)"
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --progress-bar off --upgrade pip
	# torch first and pinned: the CPU wheel; a looser pin would pull a multi-GB CUDA build.
	$(BIN)/pip install --progress-bar off torch==2.13.0
	$(BIN)/pip install --progress-bar off -e .
	touch $(CORE)

$(DEV): $(CORE)
	$(BIN)/pip install --progress-bar off -e '.[test,lint,docs,rl]'
	touch $(DEV) $(DOCS)

$(DOCS): $(CORE)
	$(BIN)/pip install --progress-bar off -e '.[docs]'
	touch $(DOCS)

install: $(CORE)

test: $(DEV)
	$(BIN)/python -m pytest -n 2 --dist loadgroup  # both cores, a test (or xdist_group) at a time, slow ones first

lint: $(DEV)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: $(DEV)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

reproduce: $(CORE)
	$(BIN)/slide reproduce

bench: $(CORE)
	$(BIN)/slide bench

docs: $(DOCS)
	$(BIN)/mkdocs build --strict

clean:
	rm -rf $(VENV) build dist *.egg-info

# Quick start: `make reproduce` and `make test`. Both create .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint format reproduce bench clean

$(STAMP): pyproject.toml
	@echo "make: installing into $(VENV) (1-3 minutes on first use; pip prints what it installs)"
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --progress-bar off --upgrade pip
	# torch first and pinned: the CPU wheel; a looser pin would pull a multi-GB CUDA build.
	$(BIN)/pip install --progress-bar off torch==2.13.0
	$(BIN)/pip install --progress-bar off -e '.[test,lint]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -n 2  # both cores: the suite takes about 3 min this way, over 4 one after another

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

reproduce: $(STAMP)
	$(BIN)/slide reproduce

bench: $(STAMP)
	$(BIN)/slide bench

clean:
	rm -rf $(VENV) build *.egg-info

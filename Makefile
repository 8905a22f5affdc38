PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test demo lint typecheck format bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml Makefile
	$(BIN)/python -m pip install -q -e '.[dev,bench,console,ros2]'
	touch $(STAMP)

setup: $(STAMP)

lint: setup
	$(BIN)/ruff check src tests
	$(BIN)/ruff format --check src tests
	$(BIN)/basedpyright

typecheck: setup
	$(BIN)/basedpyright

format: setup
	$(BIN)/ruff check --fix src tests
	$(BIN)/ruff format src tests

test: lint
	$(BIN)/python -m pytest -q -n 3 --dist loadgroup

demo: setup
	$(BIN)/fleet run case3 --mode centralized

bench: setup
	$(BIN)/fleet bench controller
	$(BIN)/fleet bench sim

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info

PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup compile test demo lint typecheck format bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml Makefile
	$(BIN)/python -m pip install -q -e '.[dev,bench,console,ros2]'
	touch $(STAMP)

setup: $(STAMP)

# The package's bytecode, written once: where PYTHONDONTWRITEBYTECODE is set (as on this
# machine) no process writes it, and every agent, master and test worker compiled src/ afresh
# at start (~0.15 s of CPU each; the suite took 392 s without, 326 s with). Only files changed
# since are recompiled.
compile: setup
	$(BIN)/python -m compileall -q src

lint: setup
	$(BIN)/ruff check src tests
	$(BIN)/ruff format --check src tests
	$(BIN)/basedpyright

typecheck: setup
	$(BIN)/basedpyright

format: setup
	$(BIN)/ruff check --fix src tests
	$(BIN)/ruff format src tests

test: lint compile
	$(BIN)/python -m pytest -q -n 3 --dist loadgroup

demo: compile
	$(BIN)/fleet run case3 --mode centralized

bench: setup
	$(BIN)/fleet bench controller
	$(BIN)/fleet bench sim

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info

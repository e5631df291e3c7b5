# Two entry points (see README): `make demo` runs the four-method comparison and writes its
# report, `make test` runs the whole suite.
# Each creates .venv itself from pyproject.toml on a machine with only Python 3.11.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= $(MUJOCO_GL)
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: venv demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/fpilco experiment common-dataset --out runs/common-dataset
	$(BIN)/fpilco report runs/common-dataset --out runs/common-dataset/report
	@echo "report: runs/common-dataset/report/report.md (and report.html)"

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist worksteal -q --durations=25 tests

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/fpilco bench

clean:
	rm -rf $(VENV) runs build *.egg-info

# Two entry points (see README): `make demo` runs the main job, `make test` the whole suite.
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
	$(BIN)/fpilco simulate --episodes 10 --noise 3 --seed 0 --out runs/demo
	$(BIN)/fpilco replay runs/demo --out runs/demo.rrd
	$(BIN)/fpilco render runs/demo/episode_0000.mcap --out runs/demo/episode_0000.gif

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist worksteal -q tests

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/fpilco bench

clean:
	rm -rf $(VENV) runs build *.egg-info

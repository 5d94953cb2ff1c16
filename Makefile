# Two commands on a fresh machine: `make table1` (the main job) and `make test`.
# Each creates .venv, installs the pinned dependencies and compiles the gridworld's numba kernels on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# test workers (pytest-xdist); 0 runs the suite in one process
TEST_WORKERS ?= 2

.PHONY: setup test test-all table1 table6 all bench clean-results data table5 lint readme

$(STAMP): requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m bench.warm_kernels
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

test-all: $(STAMP)
	$(PY) -m pytest -q -m "" -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

table1: $(STAMP)
	$(PY) -m bench.run table1

table6: $(STAMP)
	$(PY) -m bench.run table6

# MuJoCo datasets from the shipped experts (sub-optimal buffers: ~45 min of SAC per task on one core)
data: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m bench.data make --task all

table5: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m bench.run table5

all: $(STAMP)
	$(PY) -m bench.run all

bench: $(STAMP)
	$(PY) benchmarks/gridworld_speed.py

clean-results:
	rm -rf results/runs

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# the README's generated blocks (target table, Table 2 progress and verdicts) from the registry and the records
readme: $(STAMP)
	$(PY) -m bench.readme

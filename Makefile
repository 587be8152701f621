# Quickstart targets. Everything installs into .venv from this project's own files.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test quick bench clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

## make demo: build synthetic_scene/courtyard, train CGA-PoseNet on the CPU, evaluate, print the results
## table, the mean-pose baseline and where the figures are (everything under runs/demo).
demo: $(STAMP)
	$(PY) -m experiments.demo --workdir=runs/demo

## make test: create .venv on first use, install the project with its test extra, run pytest (everything,
## on two worker processes; the training tests share one of them, see tests/experiments/conftest.py).
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup

## make quick: the edit loop, every test not marked slow (under 2 minutes; CI runs everything).
quick: $(STAMP)
	$(PY) -m pytest -q -n 2 -m "not slow"

## make bench: the CPU benchmarks (each prints one JSON line last).
bench: $(STAMP)
	$(PY) -m benchmarks.motor_ops
	$(PY) -m benchmarks.input_pipeline
	$(PY) -m benchmarks.train_step
	$(PY) -m benchmarks.localize

clean-venv:
	rm -rf $(VENV)

# The two commands of the README:  make demo  (set up + run the demo end to end)  and  make test.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test setup lint bench

setup:
	bash scripts/bootstrap.sh

demo: setup
	$(VENV)/bin/microdisp run data/demo --out reports

test: setup
	$(PY) -m pytest

lint: setup
	$(VENV)/bin/ruff check pipelines schemas tests benchmarks
	$(VENV)/bin/mypy

bench: setup
	$(PY) benchmarks/bench_calibration.py
	$(PY) benchmarks/bench_sensors.py
	$(PY) benchmarks/bench_planning.py

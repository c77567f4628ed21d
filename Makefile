# The two commands of the README:  make demo  (set up + run the demo end to end)  and  make test.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test setup lint bench constraints

setup:
	bash scripts/bootstrap.sh

demo: setup
	$(VENV)/bin/microdisp run data/demo --out reports
	# A planned calibration beside the paper's grid (docs/planning.md): plan from the demo's own
	# calibration, the twin executes the plan (same seed: same sensors), run → reports/demo-planned.
	$(VENV)/bin/microdisp plan data/demo --out reports/demo-plan --repeats 3 \
		--nominal reports/demo/calibration.csv
	rm -rf reports/demo-planned-data reports/demo-planned-data.truth.json
	$(VENV)/bin/microdisp simulate reports/demo-planned-data --seed 2021 --plan reports/demo-plan
	$(VENV)/bin/microdisp run reports/demo-planned-data --out reports --no-prefect
	# The automated loop (docs/planning.md): microdisp calibrate, two stages, against the GCS
	# twin controller through PIPython on loopback → reports/demo-calibrate/calibrate.json.
	VENV=$(VENV) bash scripts/demo_calibrate.sh

test: setup
	$(PY) -m pytest

lint: setup
	$(VENV)/bin/ruff check pipelines schemas tests benchmarks
	$(VENV)/bin/mypy

bench: setup
	$(PY) benchmarks/bench_calibration.py
	$(PY) benchmarks/bench_sensors.py
	$(PY) benchmarks/bench_planning.py
	$(PY) benchmarks/bench_monitoring.py
	$(PY) benchmarks/bench_uncertainty.py
	$(PY) benchmarks/bench_cli.py
	$(PY) benchmarks/bench_report.py --repeats 1
	$(PY) benchmarks/bench_prefect.py --large 34
	$(PY) benchmarks/bench_robust.py
	$(PY) benchmarks/bench_positioners.py

# constraints.txt: the versions of every package of a working environment, which make demo, make
# test and CI install (scripts/bootstrap.sh: pip install -c constraints.txt). Refresh it after a
# dependency change, from an environment whose full suite passes, and commit it.
constraints: setup
	{ echo "# pip constraints: the versions make demo, make test and CI install (scripts/bootstrap.sh)."; \
	  echo "# Regenerate from a passing environment with: make constraints"; \
	  $(PY) -m pip freeze --exclude-editable | grep -v -i '^microdisp[= ]'; } > constraints.txt

# sos-nav: `make demo` runs the main job (a short forest evaluation of ours and the baselines), `make test` runs the test suite. Both create .venv.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow bench reproduce lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/sos-nav forest --runs 3 --workers 2 --name demo_forest

test: $(STAMP)
	$(PY) -m ruff check sos_safety envs agents sos_nav scripts tests
	$(PY) -m pytest

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

# Every report README.md and BENCHMARKS.md cite, into docs/results/ (about 4 hours on 2 cores; see
# docs/results/README.md for each part's command and wall time, PARTS=forest,a1 for some of them).
reproduce: $(STAMP)
	$(PY) scripts/reproduce_all.py $(if $(PARTS),--only $(PARTS),)

bench: $(STAMP)
	$(PY) scripts/bench_solver.py --scenarios 200

lint: $(STAMP)
	$(PY) -m ruff check sos_safety envs agents sos_nav scripts tests

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info

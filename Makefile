# Every target bootstraps .venv idempotently: it is (re)built when missing or when
# pyproject.toml is newer than the stamp.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
PY := $(VENV)/bin/python

.PHONY: demo test test-all typecheck bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	$(PY) -m protocols --install-dialect  # pymavlink's tools decode our messages: mavlogdump.py --dialect sailplane
	touch $(STAMP)

# The full stack on the deployment scenario with a short checkout sequence; it ends with
# the report's location. (sailplane demo: the same flight with a flight table, no sequence.)
demo: $(STAMP)
	$(VENV)/bin/sailplane run examples/sequences/deploy_checkout.yaml --report runs/demo-report

# Static types of the four packages ([tool.mypy] in pyproject.toml); make test runs it first.
typecheck: $(STAMP)
	$(PY) -m mypy

# The suite; tests marked slow (the ten-cycle soaring flight; make test flies four) run only in test-all.
test: typecheck
	$(PY) -m pytest -n 2 --dist loadgroup -m "not slow" --durations=15 tests

test-all: typecheck
	$(PY) -m pytest -n 2 --dist loadgroup tests

bench: $(STAMP)
	$(VENV)/bin/sailplane bench plant --json

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache

# Two entry points for a fresh machine; both bootstrap .venv themselves.
#   make run    the main job (the ROS 2 demo on the paper example)
#   make test   lint (ruff), types (mypy on pbetc_core, msg_schemas, netlab) and the test suite (what CI runs)
#   make test-fast  lint and the unit tests without the slow ones, for edit loops (tiers: tests/conftest.py)
#   make docs   the API reference from the docstrings (Sphinx, warnings are errors) into build/docs
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

DOCS_STAMP := $(VENV)/.docs-installed

.PHONY: run test test-fast docs table figures bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,ros,sweep]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/pbetc demo --out demo-out --compare-regular

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(PY) -m pytest -n 2 --dist loadgroup --no-loadscope-reorder --durations=30 tests

test-fast: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -n 2 -m "unit and not slow" tests

$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install --quiet -e '.[docs]'
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	$(PY) -m sphinx -W --keep-going -q -b html docs/api build/docs

table: $(STAMP)
	$(VENV)/bin/pbetc table --json table1.json

figures: $(STAMP)
	$(VENV)/bin/pbetc figures --out figures

bench: $(STAMP)
	$(PY) scripts/bench_core.py

clean:
	rm -rf $(VENV) build *.egg-info

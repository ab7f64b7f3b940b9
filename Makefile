# overseer: `make demo` runs the whole delivery in simulation; `make test` runs the test suite.
# Both set everything up first, in a local .venv.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup demo test test-fast bench clean

$(STAMP): pyproject.toml scripts/system-deps.sh
	./scripts/system-deps.sh
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/overseer up --cell paper --until delivered

test: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-osmesa} $(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

bench: $(STAMP)
	$(VENV)/bin/overseer bench synthesis

clean:
	rm -rf $(VENV) build *.egg-info out .pytest_cache

# Two entry points: `make demo` runs the main job on the embedded defaults, `make test` runs
# the linter (ruff, configured in pyproject.toml) and the whole suite. Both create or update the
# local virtual environment first, with the exact versions in requirements.lock (the set the
# suite passed with). `make test-latest` runs the suite on today's newest releases instead, in
# .venv-latest, so drift shows before users see it; `make test-oldest` on the lower bounds
# pyproject.toml declares, in .venv-oldest, so they stay honest; `make lock` refreshes the lock
# from pyproject.toml. `make dist` builds the sdist and, from it, the wheel into dist/, as users
# install them (`pip install .` builds the same wheel).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := requirements.lock
LATEST := .venv-latest
OLDEST := .venv-oldest
TOOLS := .venv-tools
DEMO_DIR ?= demo-job

.PHONY: demo test test-latest test-oldest lock dist clean

$(STAMP): pyproject.toml setup.py freeshell_fab/flatten/_fused.c $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/freeshell-fab example mask -o $(DEMO_DIR)/mask.obj
	$(BIN)/freeshell-fab print $(DEMO_DIR)/mask.obj --faces 241 --profile mk4-pla --port mock:// --out $(DEMO_DIR)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e '.[test]'
	$(LATEST)/bin/python -m pip freeze --exclude-editable
	$(LATEST)/bin/python -m pytest -q -p no:cacheprovider

test-oldest: $(TOOLS)/bin/uv
	rm -rf $(OLDEST)
	$(PYTHON) -m venv $(OLDEST)
	$(TOOLS)/bin/uv pip compile pyproject.toml --extra test --python-version 3.11 --resolution lowest-direct \
		--quiet -o $(OLDEST)/requirements.txt
	$(OLDEST)/bin/python -m pip install --quiet -r $(OLDEST)/requirements.txt
	$(OLDEST)/bin/python -m pip install --quiet --no-deps -e .
	$(OLDEST)/bin/python -m pytest -q -p no:cacheprovider

$(TOOLS)/bin/python:
	$(PYTHON) -m venv $(TOOLS)

$(TOOLS)/bin/uv: $(TOOLS)/bin/python
	$(TOOLS)/bin/python -m pip install --quiet uv

$(TOOLS)/bin/pyproject-build: $(TOOLS)/bin/python
	$(TOOLS)/bin/python -m pip install --quiet build

dist: $(TOOLS)/bin/pyproject-build
	rm -rf dist
	$(TOOLS)/bin/python -m build --outdir dist .

lock: $(TOOLS)/bin/uv
	$(TOOLS)/bin/uv pip compile pyproject.toml --extra test --universal --python-version 3.11 \
		--custom-compile-command "make lock" --quiet -o $(LOCK)

clean:
	rm -rf $(VENV) $(LATEST) $(OLDEST) $(TOOLS) $(DEMO_DIR) .pytest_cache dist

# Two entry points: `make demo` runs the main job on the embedded defaults, `make test` runs
# the whole suite. Both create or update the local virtual environment first.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo-job

.PHONY: demo test clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/freeshell-fab example mask -o $(DEMO_DIR)/mask.obj
	$(BIN)/freeshell-fab print $(DEMO_DIR)/mask.obj --faces 241 --profile mk4-pla --port mock:// --out $(DEMO_DIR)

test: $(STAMP)
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) $(DEMO_DIR) .pytest_cache

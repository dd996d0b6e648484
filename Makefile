# make run   set up the virtual environment and run the main job
# make test  set up the virtual environment and run the test suite
# Both are idempotent: the environment is rebuilt only when pyproject.toml changes.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test setup clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/cosim demo-plant --out results/plant

test: $(STAMP)
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) fmus/dist results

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

# cosim build skips every FMU whose sources did not change (hash in the FMU)
run: $(STAMP)
	$(BIN)/cosim build
	$(BIN)/cosim compare --out results/compare

test: $(STAMP)
	$(BIN)/cosim build
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) fmus/dist results

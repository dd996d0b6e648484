# make run     set up the virtual environment and run the main job
# make test    set up the virtual environment and run the test suite
# make bench   measure on this machine: table on stdout, bench/results.json
# make mutate  mutation testing of fmus/models, the master and the HIL adapter (mutmut; ~30 min on 2 cores),
#              report in results/mutate (bench/MUTATION.md: selection, scores, triage)
# All are idempotent: the environment is rebuilt only when pyproject.toml changes.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# the scope's page: uPlot from npm, pinned by package-lock.json (npm ci), served from node_modules
WEB := orchestrator/scope/web
UPLOT := $(WEB)/node_modules/uplot/dist/uPlot.iife.min.js

.PHONY: run test bench mutate setup clean chromium

setup: $(STAMP) $(UPLOT) chromium

$(UPLOT): $(WEB)/package-lock.json
	cd $(WEB) && npm ci --no-audit --no-fund --loglevel=error
	touch $(UPLOT)

# the browser tests' chromium (Debian's), when missing and apt-get is there; playwright drives it
chromium:
	@command -v chromium >/dev/null 2>&1 || ! command -v apt-get >/dev/null 2>&1 || \
		{ apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,mutate]'
	touch $(STAMP)

# cosim build skips every FMU whose sources did not change (hash in the FMU)
run: $(STAMP)
	$(BIN)/cosim build
	$(BIN)/cosim compare --out results/compare

# one pytest worker per core (pytest-xdist); a file's tests stay on one worker, so a module's
# fixtures (the 40 s benchmark runs, the FMU builds) are computed once
test: setup
	$(BIN)/cosim build
	$(BIN)/python -m pytest -q -n auto --dist loadfile

bench: $(STAMP)
	$(BIN)/cosim build
	$(BIN)/python bench/run_all.py

mutate: $(STAMP)
	$(BIN)/cosim build
	$(BIN)/python bench/bug_audit.py
	$(BIN)/python bench/mutate.py

clean:
	rm -rf $(VENV) fmus/dist results $(WEB)/node_modules

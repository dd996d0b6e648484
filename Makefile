# make run        set up the virtual environment and run the main job
# make test       set up the virtual environment and run the whole test suite (what CI and the README run)
# make test-fast  the same without the benchmark claims and the soak tests (markers; docs/testing.md)
#                 SEED=N with either: the tests in pytest-randomly's order N, else in the order written;
#                 ARGS="..." more pytest options (e.g. ARGS=--durations=30)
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

.PHONY: run test test-fast bench mutate setup clean chromium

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
# fixtures (the 40 s benchmark runs, the FMU builds) are computed once; the files with the
# longest tests go first (tests/conftest.py), not xdist's reorder by number of tests
PYTEST = $(BIN)/python -m pytest -q -n auto --dist loadfile --no-loadscope-reorder
ORDER = $(if $(SEED),--randomly-seed=$(SEED),-p no:randomly)
FAST = -m "not benchmark and not soak and not slow"

test: setup
	$(BIN)/cosim build
	@echo "test order: $(if $(SEED),pytest-randomly seed $(SEED) (make test SEED=$(SEED) repeats it),as written)"
	$(PYTEST) $(ORDER) $(ARGS)

test-fast: setup
	$(BIN)/cosim build
	@echo "test order: $(if $(SEED),pytest-randomly seed $(SEED) (make test-fast SEED=$(SEED) repeats it),as written)"
	$(PYTEST) $(ORDER) $(FAST) $(ARGS)

bench: $(STAMP)
	$(BIN)/cosim build
	$(BIN)/python bench/run_all.py

mutate: $(STAMP)
	$(BIN)/cosim build
	$(BIN)/python bench/bug_audit.py
	$(BIN)/python bench/mutate.py

clean:
	rm -rf $(VENV) fmus/dist results $(WEB)/node_modules

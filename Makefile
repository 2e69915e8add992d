# ITERS Studio — developer commands. `make run` and `make test` work on a fresh machine
# (Python 3.11 and Node 20 present). Stamp files make the second run skip what has not changed.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.iters-installed
# TORCH_INDEX=https://download.pytorch.org/whl/cpu installs the CPU build of torch (smaller, no CUDA)
# where no local torch wheel is configured; empty by default (this machine has the CPU wheel on disk).
TORCH_INDEX ?=
PIP_INSTALL := $(BIN)/pip install -q -c requirements/constraints.txt $(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX))
HOST ?= 127.0.0.1
PORT ?= 8000
ENV ?= gridworld
REPRO_ARGS ?=
BENCH_FLAGS ?= --quick

T0 := $(shell date +%s)
SINCE = [make +$$(( $$(date +%s) - $(T0) ))s]
NPM_STAMP := frontend/node_modules/.iters-npm-installed
UI_STAMP := frontend/dist/index.html
UI_SOURCES := $(shell find frontend/src frontend/public -type f 2>/dev/null | grep -v -E '\.(test|spec)\.' ) \
              $(wildcard frontend/index.html frontend/vite.config.* frontend/tsconfig*.json)

.PHONY: install ui run dev test test-py test-ui test-e2e reproduce bench docs report migrate clean help

help:
	@echo "make run        install (first time), build the UI, migrate, start API + worker on http://$(HOST):$(PORT)/"
	@echo "make test       every test: Python (SQLite, PostgreSQL, Redis), UI component tests, browser e2e"
	@echo "make dev        API with --reload + a worker (+ Vite dev server)"
	@echo "make reproduce ENV=gridworld   headless ITERS with the simulated user (iters reproduce)"
	@echo "make bench      the benchmark suite with a reduced budget ($(BENCH_FLAGS))"
	@echo "make docs       the documentation site (MkDocs) into site/, warnings as errors"
	@echo "make report     regenerate the benchmark results page and the reproduction report in docs/"

# ---- Python -----------------------------------------------------------------------------------------
# examples/: environment plug-in packages (entry point group iters.tasks); installed so the tests run them
EXAMPLES := $(wildcard examples/*/pyproject.toml)

$(STAMP): backend/pyproject.toml worker/pyproject.toml requirements/constraints.txt $(EXAMPLES)
	@test -x $(BIN)/python || { echo "creating $(VENV) with $(PY)"; $(PY) -m venv $(VENV); }
	@echo "$(SINCE) installing pinned Python packages (first time: a few minutes)"
	$(PIP_INSTALL) --upgrade pip setuptools wheel
	$(PIP_INSTALL) -e "backend[train,dev]" -e worker $(foreach e,$(EXAMPLES),-e $(dir $(e)))
	@touch $(STAMP)
	@echo "$(SINCE) Python packages installed"

install: $(STAMP)

# ---- UI ---------------------------------------------------------------------------------------------
$(NPM_STAMP): frontend/package.json frontend/package-lock.json
	@echo "$(SINCE) installing npm packages"
	cd frontend && npm ci --no-audit --no-fund
	@touch $(NPM_STAMP)

$(UI_STAMP): $(NPM_STAMP) $(UI_SOURCES)
	@echo "$(SINCE) building the UI"
	cd frontend && npm run build
	@touch $(UI_STAMP)
	@echo "$(SINCE) UI built"

ui: $(UI_STAMP)

# ---- Run --------------------------------------------------------------------------------------------
migrate: $(STAMP)
	$(BIN)/iters migrate

run: $(STAMP) ui
	ITERS_RUN_T0=$(T0) $(BIN)/python scripts/run_local.py --host $(HOST) --port $(PORT)

dev: $(STAMP)
	$(BIN)/python scripts/run_local.py --host $(HOST) --port $(PORT) --reload --vite

reproduce: $(STAMP)
	$(BIN)/iters reproduce --env $(ENV) $(REPRO_ARGS)

bench: $(STAMP)
	BENCH_FLAGS="$(BENCH_FLAGS)" bash scripts/bench.sh

# ---- Docs -------------------------------------------------------------------------------------------
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

report: $(STAMP)
	$(BIN)/python bench/results_page.py
	$(BIN)/iters reproduce-report

# ---- Test -------------------------------------------------------------------------------------------
# Stages run in order; any failing stage fails `make test`.
test: $(STAMP) $(NPM_STAMP)
	bash scripts/test.sh all

test-py: $(STAMP)
	bash scripts/test.sh py

test-ui: $(STAMP) $(NPM_STAMP)
	bash scripts/test.sh ui

test-e2e: $(STAMP) $(NPM_STAMP)
	bash scripts/test.sh e2e

clean:
	rm -rf $(VENV) var site frontend/node_modules frontend/dist

# ITERS Studio — developer commands. `make run` and `make test` work on a fresh machine.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PIP_INSTALL := $(BIN)/pip install -q -c requirements/constraints.txt

.PHONY: install test test-py run clean

$(STAMP): backend/pyproject.toml worker/pyproject.toml requirements/constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(PIP_INSTALL) -e "backend[train,dev]" -e worker
	touch $(STAMP)

install: $(STAMP)

test-py: $(STAMP)
	$(BIN)/python -m pytest

test: test-py

clean:
	rm -rf $(VENV) var

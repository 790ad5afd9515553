SHELL := /bin/bash
# Two commands for users: `make run` (the whole pipeline) and `make test` (the test suite).
# Both set up .venv first; set-up is idempotent and takes seconds once done.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: setup system-deps run test clean-venv

setup: $(STAMP) system-deps

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@# pip's find-links/extra-index warnings are noise here; real errors still fail the target.
	$(BIN)/python -m pip install --disable-pip-version-check -q -e '.[test]' 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }; test $${PIPESTATUS[0]} -eq 0
	@touch $@

system-deps:
	@bash scripts/ensure-system-deps.sh

run: setup
	dvc repro
	@hrp-pipeline show-results
	@echo "Every experiment in the paper's tables: reports/results.md (ablations: docs/experiments.md)"

test: setup
	$(BIN)/python -m pytest

clean-venv:
	rm -rf $(VENV)

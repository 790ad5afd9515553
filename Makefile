SHELL := /bin/bash
# Two commands for users: `make run` (the whole pipeline) and `make test` (the test suite).
# Both set up .venv first; set-up is idempotent and takes seconds once done.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
export PATH := $(abspath $(BIN)):$(PATH)
# pip's find-links/extra-index warnings are noise here; real errors still fail the target.
# --no-compile: modules are byte-compiled when first imported, not all at install (measured on a
# 2-core AMD EPYC: install 121 s -> 60 s, the first import of the stages' packages 4.5 s -> 8.9 s, once).
PIP_INSTALL = $(BIN)/python -m pip install --disable-pip-version-check --no-compile -q -e '$(1)' 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }; test $${PIPESTATUS[0]} -eq 0

.PHONY: setup setup-test system-deps run test study clean-venv

# setup: what the pipeline needs; setup-test adds the test extras (transformers, Jupyter's kernel,
# pytest: about a tenth of the venv), so `make run` does not wait for them.
setup: $(STAMP) system-deps
setup-test: setup $(TEST_STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(call PIP_INSTALL,.)
	@touch $@

$(TEST_STAMP): $(STAMP)
	$(call PIP_INSTALL,.[test])
	@touch $@

system-deps:
	@bash scripts/ensure-system-deps.sh

run: setup
	dvc repro
	@hrp-pipeline show-results
	@echo "Every experiment in the paper's tables: reports/results.md (ablations: docs/experiments.md)"

test: setup-test
	$(BIN)/python -m pytest

# The robot study of docs/experiments.md ("The study"): after `make run`, more policy seeds and
# episodes with the random-init control, on detected and on true labels; the results and the
# per-rollout rows are then kept in reports/study/ (git), where the README's study numbers come from.
# Policy seeds 25-29, never rolled out before this study (the screens that chose the default,
# scripts/screen_encoder.py, roll out seeds 0-4; earlier studies 5-24), on the three tasks that need
# the image, 20 episodes each: reports/study/study/PLAN.md, docs/experiments.md ("The study").
STUDY := -S 'seeds=[25,26,27,28,29]' -S sim.eval_episodes=20 -S 'sim.references=[proprio,pose,random]' -S 'sim.tasks=[assembly-v3,bin-picking-v3,hammer-v3]'
study: setup
	dvc exp run -n study $(STUDY)
	dvc exp run -n study-truth $(STUDY) -S detect.detector=truth
	$(BIN)/python scripts/keep_experiment.py study study-truth
	@hrp-pipeline show-results --episodes reports/study/study/eval_episodes.json --probe reports/study/study/probe.json
	@hrp-pipeline show-results --episodes reports/study/study-truth/eval_episodes.json --probe reports/study/study-truth/probe.json

clean-venv:
	rm -rf $(VENV)

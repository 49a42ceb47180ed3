# uavlds: short verbs. `make help` lists them.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
# pytest workers of `make test` (pytest-xdist: a file's tests on one worker; the SITL files after, on one)
JOBS ?= 2
# `make test-torch-free`: the torch-free extras and tests on another Python (torch 2.13.0 here is cp311):
# python$(TF_PY) on PATH, else pyenv's build of it
TF_PY ?= 3.13
TF_VENV := .venv-$(TF_PY)
TF_PYTHON := $(firstword $(shell for p in python$(TF_PY) $$HOME/.pyenv/versions/$(TF_PY)*/bin/python$(TF_PY); do \
	$$p -c pass 2>/dev/null && echo $$p; done))

.PHONY: help install demo test test-torch-free lint format bench clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | column -t -s "$$(printf '\t')"

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[all]'
	@touch $(STAMP)

install: $(STAMP)  ## create .venv if missing and install everything (idempotent)

demo: $(STAMP)  ## run the main job on built-in defaults (ARGS=... passes options)
	$(BIN)/uavlds demo $(ARGS)

test: $(STAMP)  ## the whole test suite on Python 3.11 (CI runs it, then test-torch-free)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadfile -m 'not sitl' $(ARGS)
	$(BIN)/python -m pytest -q -m sitl $(ARGS); rc=$$?; test $$rc -eq 0 -o $$rc -eq 5  # 5: none selected

$(TF_VENV)/.installed: pyproject.toml
	@test -x $(TF_VENV)/bin/python || $(TF_PYTHON) -m venv $(TF_VENV)
	$(TF_VENV)/bin/python -m pip install -q --upgrade pip
	$(TF_VENV)/bin/python -m pip install -q -e '.[flight,sim,dev]'
	@touch $@

ifeq ($(TF_PYTHON),)
test-torch-free:  ## the torch-free tests on Python 3.13 (TF_PY=3.12 for 3.12; CI runs it after make test)
	@echo "test-torch-free: no Python $(TF_PY) here (python$(TF_PY), or pyenv's $(TF_PY).x): skipped"
else
test-torch-free: $(TF_VENV)/.installed
	$(TF_VENV)/bin/python -m pytest -q -n $(JOBS) --dist loadfile -m 'not sitl' $(ARGS)
endif

lint: $(STAMP)  ## ruff lint and format check
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)  ## apply ruff format and autofixes
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)  ## every benchmark, human tables (add ARGS=--json for JSON lines)
	$(BIN)/uavlds bench env $(ARGS)
	$(BIN)/uavlds bench learn --algo maac $(ARGS)
	$(BIN)/uavlds bench learn --algo imahac $(ARGS)
	$(BIN)/uavlds bench policy $(ARGS)
	$(BIN)/sim-bridge bench $(ARGS)
	$(BIN)/flightlink bench $(ARGS)

clean:  ## remove caches (keeps .venv and runs)
	rm -rf .pytest_cache .ruff_cache build *.egg-info

# uavlds: short verbs. `make help` lists them.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
# pytest workers of `make test` (pytest-xdist: a file's tests on one worker; the SITL files after, on one)
JOBS ?= 2

.PHONY: help install demo test lint format bench clean

help:  ## list the targets
	@grep -E '^[a-z]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | column -t -s "$$(printf '\t')"

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[all]'
	@touch $(STAMP)

install: $(STAMP)  ## create .venv if missing and install everything (idempotent)

demo: $(STAMP)  ## run the main job on built-in defaults (ARGS=... passes options)
	$(BIN)/uavlds demo $(ARGS)

test: $(STAMP)  ## the whole test suite (what CI runs)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadfile -m 'not sitl' $(ARGS)
	$(BIN)/python -m pytest -q -m sitl $(ARGS); rc=$$?; test $$rc -eq 0 -o $$rc -eq 5  # 5: none selected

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

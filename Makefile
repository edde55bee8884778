# One command surface. Every target bootstraps .venv when it is missing or stale.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
ARGS ?=

.PHONY: venv venv-test venv-train demo test test-fast test-llm lint format bench train up down clean

# Three installs into one .venv: runtime + dev (demo, lint, the services), + test (torch, torchvision and
# ultralytics to build real detector exports), + train (the CPU build of torch). test and train pin
# different torch builds, so installing one drops the other's stamp.
PIP_INSTALL = $(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e
PIP_QUIET = { grep -v "is ignored: it is neither a file nor a directory" || true; }

venv: $(VENV)/.installed
venv-test: $(VENV)/.installed-test
venv-train: $(VENV)/.installed-train

$(VENV)/.installed: pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP_INSTALL) '.[dev]' 2>&1 | $(PIP_QUIET)
	@touch $@

$(VENV)/.installed-test: $(VENV)/.installed
	$(PIP_INSTALL) '.[dev,test]' 2>&1 | $(PIP_QUIET)
	@rm -f $(VENV)/.installed-train; touch $@

$(VENV)/.installed-train: $(VENV)/.installed
	$(PIP_INSTALL) '.[dev,train]' 2>&1 | $(PIP_QUIET)
	@rm -f $(VENV)/.installed-test; touch $@

MODEL ?=
demo: venv  ## start the stack and run a sample task (ARGS='--world office --instruction "..."', MODEL=detector.onnx)
	$(PY) -m services demo $(if $(MODEL),--model $(MODEL)) $(ARGS)

test: venv-test lint  ## lint, then every test (unit, integration, e2e)
	$(PY) -m pytest -q $(ARGS)

test-fast: venv-test  ## unit tests only
	$(PY) -m pytest -q -m "not integration and not slow and not e2e" $(ARGS)

test-llm: venv  ## opt-in: planner openai backend vs a real server (TIMESIGHT_LLM_URL=http://127.0.0.1:8080/v1)
	@test -n "$$TIMESIGHT_LLM_URL" || { echo "set TIMESIGHT_LLM_URL to an OpenAI-compatible /v1 URL"; exit 2; }
	$(PY) -m pytest -q -rs tests/planner/test_llm_real.py $(ARGS)

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy shared services

format: venv
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: venv-test  ## every benchmark; each writes bench/results/NAME.json (bench/NAME_part.py are their modules)
	@set -e; for f in $$(ls bench/*.py | grep -v '_'); do echo "== $$f"; $(PY) $$f $(ARGS); done

train: venv-train  ## reproduce the shipped scene-graph model (resumes from runs/ checkpoints)
	$(PY) -m services.perception.training.train $(ARGS)

up:  ## docker compose deployment (needs a Docker engine)
	docker compose -f deploy/docker-compose.yml up --build

down:
	docker compose -f deploy/docker-compose.yml down

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

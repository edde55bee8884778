# One command surface. Every target bootstraps .venv when it is missing or stale.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
ARGS ?=

.PHONY: venv demo test test-fast test-llm lint format bench train up down clean

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[dev,train]' 2>&1 \
		| { grep -v "is ignored: it is neither a file nor a directory" || true; }
	@touch $@

demo: venv  ## start the stack and run a sample task (ARGS='--world office --instruction "..."')
	$(PY) -m services demo $(ARGS)

test: venv lint  ## lint, then every test (unit, integration, e2e)
	$(PY) -m pytest -q $(ARGS)

test-fast: venv  ## unit tests only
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

bench: venv  ## every benchmark; each writes bench/results/NAME.json
	@set -e; for f in bench/*.py; do echo "== $$f"; $(PY) $$f $(ARGS); done

train: venv  ## reproduce the shipped scene-graph model (resumes from runs/ checkpoints)
	$(PY) -m services.perception.training.train $(ARGS)

up:  ## docker compose deployment (needs a Docker engine)
	docker compose -f deploy/docker-compose.yml up --build

down:
	docker compose -f deploy/docker-compose.yml down

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

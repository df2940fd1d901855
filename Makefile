# aisle: the two commands a newcomer needs are `make run` and `make test`.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# The container deployment (compose.yaml). Without a registry the aisle image is built on a
# local base image (deploy/build-base-image.sh); AISLE_BASE_IMAGE=python:3.11-slim uses the
# standard one instead.
COMPOSE := $(shell docker compose version >/dev/null 2>&1 && echo "docker compose" || echo docker-compose)
AISLE_BASE_IMAGE ?= aisle-base:bookworm
export AISLE_BASE_IMAGE

.PHONY: run test test-slow lint format proto bench clean help
.PHONY: base-image secrets image compose-up compose-down compose-logs compose-test

help:
	@echo "make run    - install into $(VENV) and start the whole local stack (Ctrl-C stops it)"
	@echo "make test   - lint (ruff) and run the tests (with the compose tests when Docker answers)"
	@echo "make bench  - run every benchmark, writing benchmarks/results/<name>.json"
	@echo "make test-slow - the slow tests (the experiment pipeline end to end)"
	@echo "make proto  - regenerate the protobuf code from proto/"
	@echo "make compose-up   - build the images and start the stack with docker compose"
	@echo "make compose-down - stop it (the gateway's database volume is kept)"
	@echo "make compose-test - only the fault tests across containers"

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (or make PYTHON=...)"; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

run: $(STAMP)
	$(BIN)/aisle up

lint: $(STAMP)
	$(BIN)/ruff check services tests benchmarks
	$(BIN)/ruff format --check services tests benchmarks

# The compose tests run too; they skip, saying why, when no Docker engine answers.
test: lint
	$(BIN)/python -m pytest -q
	$(BIN)/python -m pytest -q -m compose tests/compose

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

format: $(STAMP)
	$(BIN)/ruff check --fix services tests benchmarks
	$(BIN)/ruff format services tests benchmarks

proto: $(STAMP)
	$(BIN)/python -m services.common.protogen

bench: $(STAMP)
	$(BIN)/python -m benchmarks

base-image:
	@case "$(AISLE_BASE_IMAGE)" in \
	  aisle-base*) AISLE_BASE_IMAGE=$(AISLE_BASE_IMAGE) deploy/build-base-image.sh ;; \
	  *) echo "base image $(AISLE_BASE_IMAGE) (from a registry)" ;; \
	esac

secrets:
	@deploy/make-secrets.sh

image: base-image secrets
	$(COMPOSE) build sim  # one image for every service: building it once is enough

compose-up: image
	$(COMPOSE) up -d
	@echo "dashboard and REST API on http://127.0.0.1:$${AISLE_HTTP_PORT:-8000} (docs at /docs)"

compose-down:
	$(COMPOSE) down

compose-logs:
	$(COMPOSE) logs -f --tail=50

# The compose tests build what they need themselves (base image, secrets, aisle image).
compose-test: $(STAMP)
	$(BIN)/python -m pytest -q -m compose tests/compose

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build *.egg-info

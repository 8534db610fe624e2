# `make test` and `make serve` are the two commands a new user types (see README).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: test serve image-test clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || { command -v $(PYTHON) >/dev/null 2>&1 || PYTHON=python3; $(PYTHON) -m venv $(VENV) 2>/dev/null || python3 -m venv $(VENV); }
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev,ray]'
	@# The browser tests drive Debian's chromium (Playwright's own download needs the internet).
	@if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing chromium for the browser tests (apt-get install -y chromium)"; \
	  { DEBIAN_FRONTEND=noninteractive apt-get install -y chromium >/dev/null 2>&1 || \
	    { apt-get update >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium >/dev/null 2>&1; }; } || \
	  echo "!!! could not install chromium: the browser tests (tests/browser) will be SKIPPED !!!"; \
	else \
	  echo "!!! no chromium and not root (or no apt-get): the browser tests (tests/browser) will be SKIPPED; install chromium (Debian: apt-get install -y chromium) !!!"; \
	fi
	@touch $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/pytest -q

# Under service.supervise: a server that dies (a native crash) is started again.
serve: $(STAMP)
	$(BIN)/python -m service.supervise $(BIN)/uvicorn service.app:create_app --factory --host $(HOST) --port $(PORT)

# Builds the CPU image with podman, runs it and sends one /reconstruct (docker/verify.sh).
# Needs rootful podman; kept out of `make test`.
image-test:
	bash docker/verify.sh

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache

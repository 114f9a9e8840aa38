# TopoField — the README's commands. Every target installs what it needs on a fresh clone.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Nothing may try a model hub at run time (the build machines reach only package registries).
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
export TOKENIZERS_PARALLELISM := false
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup demo test test-fast bench load lint typecheck format openapi fuzz clean py310

# constraints.txt pins torch (the CPU build); the venv's own pip.conf applies it to every later
# `.venv/bin/pip install` too, so `pip install -e .` or an upgrade keeps that build.
$(STAMP): pyproject.toml service/pyproject.toml clients/pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	printf '[global]\nconstraint = %s\n' "$(abspath constraints.txt)" > $(VENV)/pip.conf
	$(VENV)/bin/pip install -q --upgrade pip
	# torch first, the version constraints.txt pins: the CPU build on this machine's disk
	$(VENV)/bin/pip install -q torch
	# three distributions: the core (.), the clients (./clients), the service (./service, which
	# requires both). None is on a package index: named in the same install, pip takes each
	# folder for it and never looks it up
	$(VENV)/bin/pip install -q -e '.[dev]' -e ./clients -e './service[mcp]'
	@touch $@

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/topofield demo

# The suite in TEST_WORKERS processes (pytest-xdist; CI has 2 cores), a test file per worker
# at a time (its module fixtures start once); the session's scans and built scene are made once
# for all of them (tests/scenes.py). TEST_WORKERS=0: one process, as `pytest` alone runs it.
TEST_WORKERS ?= 2
XDIST := $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile)
test: $(STAMP)
	$(PY) -m pytest -q $(XDIST)

test-fast: $(STAMP)
	$(PY) -m pytest -q $(XDIST) -m "not slow"

bench: $(STAMP)
	$(PY) -m benchmarks

load: $(STAMP)
	$(PY) -m benchmarks load

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(MAKE) --no-print-directory typecheck

# mypy ([tool.mypy] in pyproject.toml)
typecheck: $(STAMP)
	$(VENV)/bin/mypy
	$(VENV)/bin/mypy --python-version 3.10 -p topofield_client

# The clients on Python 3.10 (ROS 2 Humble's), without torch or the core: build/py310, from
# pyenv's 3.10 (tests/clients/test_python310.py uses it; it skips without it)
PY310 ?= $(shell pyenv prefix 3.10 2>/dev/null | head -n1)/bin/python3.10
py310: build/py310/.installed
build/py310/.installed: clients/pyproject.toml
	$(PY310) -m venv build/py310
	build/py310/bin/pip install -q --upgrade pip
	build/py310/bin/pip install -q -e './clients[zenoh,fast,arrays]'
	@touch $@

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

openapi: $(STAMP)
	$(PY) -m topofield_service.openapi_export openapi

# The fuzz runs of `make test` (50 cases per operation and mode, derandomised), longer and
# with fresh random cases: HTTP (schemathesis from openapi/openapi.json) and the zenoh queryables.
FUZZ_EXAMPLES ?= 2000
fuzz: $(STAMP)
	TOPOFIELD_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(PY) -m pytest -q tests/robustness -k fuzz --timeout 3600

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache

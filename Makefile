# flexjoint: set-up, checks, tests, benchmarks and the whole study.
# `make reproduce-all` and `make test` each work from a fresh clone with nothing installed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
JOBS   ?= $(shell nproc 2>/dev/null || echo 2)

.PHONY: install check test bench reproduce-all docs clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

# lint, format and types of the package (CI runs these through `make test`)
check: install
	$(BIN)/ruff check flexjoint tests scripts
	$(BIN)/ruff format --check flexjoint tests scripts
	$(BIN)/mypy

# the tests on every core, one test file per worker (a file's module fixtures built once)
test: check
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadfile

bench: install
	$(BIN)/flexjoint bench

reproduce-all: install
	$(BIN)/flexjoint reproduce configs/study.yaml --jobs $(JOBS)

clean:
	rm -rf results/*.h5 results/data results/models results/limits results/report

docs: install
	$(BIN)/python scripts/make_docs.py results/report

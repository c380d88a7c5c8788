# puffin4m: `make shards` runs the main job, `make test` the tests, `make bench` the benchmarks.
# The first target that needs it creates .venv and installs the package with its extras.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out/demo
CONFIG ?= pipelines/demo.toml
WORKERS ?= 2
PANOS ?=
PANO_DIR := $(if $(PANOS),$(PANOS),$(OUT)/panoramas)
# where the panoramas come from, stored per panorama: a CSV of file, source, license (and any
# other columns), used when it exists (the demo's synth writes one), and/or one SOURCE and
# LICENSE for all
META ?= $(PANO_DIR)/metadata.csv
SOURCE ?=
LICENSE ?=

.PHONY: install test lint shards bench schemas clean

# One stamp per set of extras: `make shards` needs the core dependencies only ([base] adds
# nothing; tests/test_extras.py runs the demo with nothing else importable). The extras
# that need torch get the CPU build first, so that the range in pyproject.toml adds nothing.
TORCH ?= torch==2.13.0
$(VENV)/.installed-%: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(if $(filter test puffin,$*),$(BIN)/pip install --quiet '$(TORCH)')
	$(BIN)/pip install --quiet -e '.[$*]'
	touch $@

install: $(VENV)/.installed-test $(VENV)/.installed-bench

test: lint
	$(BIN)/python -m pytest -q

# ruff (lint and format) and mypy, as configured in pyproject.toml
lint: $(VENV)/.installed-test
	$(BIN)/ruff check puffin4m tests bench
	$(BIN)/ruff format --check puffin4m tests bench
	$(BIN)/mypy

shards: $(VENV)/.installed-base
ifeq ($(PANOS),)
	$(BIN)/puffin4m synth --out $(PANO_DIR)
endif
	$(BIN)/puffin4m run --pano-dir $(PANO_DIR) --out $(OUT) --config $(CONFIG) --workers $(WORKERS) \
		$(if $(SOURCE),--source '$(SOURCE)') $(if $(LICENSE),--license '$(LICENSE)') \
		$$(test -f '$(META)' && echo --meta '$(META)')
	$(BIN)/puffin4m status $(OUT) --config $(CONFIG)

bench: $(VENV)/.installed-bench
	$(BIN)/python bench/run.py

schemas: $(VENV)/.installed-base
	$(BIN)/puffin4m schemas --write schemas

clean:
	rm -rf out .pytest_cache

# ccmma: every target creates the virtual environment it needs.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
QUICK  ?=
DEMO_SESSION ?= sample_sessions/paper-table2.h5

.PHONY: install demo test lint bench browser clean

$(BIN)/ccmma: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,plot]'
	@touch $@

install: $(BIN)/ccmma

demo: install
	@mkdir -p build
	$(BIN)/ccmma calibrate $(DEMO_SESSION) -o build/demo --force --seed 1

test: install
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q
	OPENBLAS_NUM_THREADS=1 $(BIN)/ccmma regress sample_sessions --quiet

lint: install
	$(BIN)/ruff check ccmma_cli tests benchmarks

bench: install
	$(BIN)/python -m pip install --quiet -e '.[dev,plot,bench]'
	OPENBLAS_NUM_THREADS=1 $(BIN)/python benchmarks/run.py $(if $(QUICK),--quick,)

browser:  # Debian's headless Chromium, for the report's browser test (skipped without it)
	command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium)

clean:
	rm -rf build .pytest_cache

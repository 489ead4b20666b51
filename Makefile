# Two commands: `make demo` (set up, explore one generated map, write a GIF) and
# `make test` (set up, run the test suite). Both reuse .venv once it exists.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.grate-installed
DEMO_OUT ?= outputs/demo

.PHONY: demo test test-fast setup clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# The CPU build of torch, pinned for development; the package itself accepts a range.
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e ".[test,ray,tensorboard]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/grate-explore out_dir=$(DEMO_OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 tests

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 -m "not slow" tests

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache .hypothesis

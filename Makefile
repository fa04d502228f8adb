# make demo: set up .venv if missing and reproduce the paper into renders/paper_icma05
# make test: set up .venv if missing and run the default test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): pyproject.toml constraints.txt | $(BIN)/python
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test,bench,ray]'
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(BIN)/taichi-mas paper --out renders/paper_icma05

test: $(STAMP)
	MPLBACKEND=Agg $(BIN)/python -m pytest

test-slow: $(STAMP)
	MPLBACKEND=Agg $(BIN)/python -m pytest -m slow

bench: $(STAMP)
	$(BIN)/taichi-mas bench

clean:
	rm -rf $(VENV) out .pytest_cache

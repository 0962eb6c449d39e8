# Two entry points, both set up what they need first:
#   make quick   install into .venv, then run the whole pipeline on the quick profile
#   make test    install into .venv (with test extras), then run the test suite (ci profile)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.hms-installed

.PHONY: quick test dev setup benchmark clean-runs

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

quick: $(STAMP)
	$(BIN)/hms run --profile quick

test: $(STAMP)
	$(BIN)/python -m pytest -q

dev: $(STAMP)
	$(BIN)/hms dev

benchmark: $(STAMP)
	$(BIN)/python benchmarks/generation.py

clean-runs:
	rm -rf runs/ci runs/quick runs/paper

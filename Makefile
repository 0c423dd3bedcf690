# Quick start: `make report` runs the main job, `make test` runs the whole test suite.
# Each target creates the local virtual environment .venv from pyproject.toml when needed.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: report test build-plant clean

report: $(STAMP)
	$(VENV)/bin/toolkit report

build-plant: $(STAMP)
	$(VENV)/bin/toolkit build-plant

test: $(STAMP)
	$(VENV)/bin/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e '.[test]'
	touch $@

clean:
	rm -rf build

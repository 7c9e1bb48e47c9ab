# Every target sets itself up from a fresh clone (see scripts/setup.sh).
VENV ?= .venv
TORCH ?= torch==2.13.0
OUT ?= runs
STAMP := $(VENV)/.installed
export TORCH VENV

.PHONY: setup test test-slow study bench lint clean

$(STAMP): pyproject.toml setup.py mjx_vehicle/plants/_tyre_kernel.c scripts/setup.sh
	bash scripts/setup.sh

setup: $(STAMP)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

test-slow: $(STAMP)
	$(VENV)/bin/python -m pytest -q -m slow

study: $(STAMP)
	$(VENV)/bin/mjx-vehicle study --preset quick --config experiments/configs/study/main.toml --workers 2 --out $(OUT)/study

bench: $(STAMP)
	$(VENV)/bin/mjx-vehicle bench --out $(OUT)/bench.json

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

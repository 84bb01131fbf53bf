VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SEEDS ?= 50

.PHONY: install test test-slow hovership smoke bench gpu-check lint clean

install: $(STAMP)

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

hovership: $(STAMP)
	$(PY) -m experiments.hovership --seeds $(SEEDS)

smoke: $(STAMP)
	$(PY) -m experiments.hovership --preset smoke

bench: $(STAMP)
	$(PY) -m experiments.bench

# On a GPU image with the wheels it lacks in WHEELS (docs/performance.md).
OUT ?= gpu-check
WHEELS ?= .whl
gpu-check:
	bash scripts/gpu_check.sh $(OUT) $(WHEELS)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

clean:
	rm -rf $(VENV)

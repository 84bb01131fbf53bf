VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SEEDS ?= 50
# The README's hovership table: held-out seeds (base seed 2; 0 and 1 were tuned on).
BASE_SEED ?= 2

.PHONY: install constraints wheel-check test test-slow hovership smoke bench gpu-check lint clean

install: $(STAMP)

# The project, editable, with its dev tools, at the versions of constraints.txt.
# uv installs the same pins in a fifth of pip's time; pip takes over wherever
# uv cannot be had.
$(STAMP): pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	{ $(PY) -m pip install --quiet uv && \
	  $(PY) -m uv pip install --quiet --python $(PY) -c constraints.txt -e ".[dev]"; } || \
	{ $(PY) -m pip install --quiet --upgrade pip && \
	  $(PY) -m pip install --quiet -c constraints.txt -e ".[dev]"; }
	touch $(STAMP)

# Rewrites constraints.txt from what .venv has; UPGRADE=1 first upgrades .venv to
# the newest versions pyproject.toml allows (then run make test before committing).
UPGRADE ?=
ifeq ($(UPGRADE),1)
constraints:
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet --upgrade --upgrade-strategy eager -e ".[dev]"
else
constraints: $(STAMP)
endif
	{ echo "# The exact versions the test suite passes on (Linux, CPU, Python 3.11): make install"; \
	  echo "# installs with them. Refresh: make constraints (UPGRADE=1 first upgrades .venv)."; \
	  $(PY) -m pip freeze --exclude-editable --exclude uv; } > constraints.txt.tmp
	mv constraints.txt.tmp constraints.txt
	touch $(STAMP)

# Builds the sdist and the wheel, installs the wheel in a fresh venv with
# constraints.txt and runs `safevf hovership --preset smoke` outside the repo.
wheel-check:
	bash .ci/wheel_check.sh

# One pytest worker per core, each test file on one worker so that its
# module fixtures run once; the compile cache in .cache/ carries over to reruns
# and to test-slow.
PYTEST := $(PY) -m pytest -q -n auto --dist loadfile

test: $(STAMP)
	$(PYTEST)

test-slow: $(STAMP)
	$(PYTEST) -m slow

hovership: $(STAMP)
	$(PY) -m experiments.hovership --seeds $(SEEDS) --base-seed $(BASE_SEED)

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

# mbesreg: set-up, tests and the benchmark in three commands.
#   make install    create $(VENV), system packages, the project (editable, with dev extras)
#   make test       install if needed, then the whole test suite (prints the 20 slowest tests)
#   make test-fast  install if needed, then the tests not marked slow (a few minutes on 2 cores)
#   make test-install  `pip install .` (not editable) into a fresh venv, then the CLI from it
#   make benchmark  install if needed, then the default benchmark (snakemake --cores 2), then
#                   its recall table with intervals
#   make bench      install if needed, then the performance benchmarks under benchmarks/
#   make models     install if needed, then retrain the model zoo (models/) from scratch
#   make lint       ruff, snakefmt --check, snakemake --lint and the import contract (lint-imports)

VENV ?= .venv
PYTHON ?= $(shell command -v python3.11 || command -v python3)
CORES ?= 2
SYSTEM_PACKAGES := libusb-1.0-0 libgl1 libgomp1
BIN := $(VENV)/bin
STAMP := $(VENV)/.mbesreg-installed

.PHONY: install system-packages test test-fast test-install test-slurm benchmark bench models lint format clean

install: $(STAMP)

# Rebuilt only when the project's pins or this file change: a second `make install` is instant.
$(STAMP): pyproject.toml Makefile
	@$(MAKE) --no-print-directory system-packages
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -c "import open3d, torch, zarr, small_gicp, mbesreg; print('mbesreg', mbesreg.__version__, '| torch', torch.__version__, '| open3d', open3d.__version__)"
	@touch $@

# Installs only what is missing: apt-get as root, sudo otherwise; says what to install when neither works.
system-packages:
	@missing=""; \
	for p in $(SYSTEM_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -z "$$missing" ]; then exit 0; fi; \
	echo "installing system packages:$$missing"; \
	if [ "$$(id -u)" = 0 ]; then SUDO=""; elif command -v sudo >/dev/null 2>&1; then SUDO="sudo"; \
	else echo "error: missing system packages:$$missing (run as root: apt-get install$$missing)" >&2; exit 1; fi; \
	if ! command -v apt-get >/dev/null 2>&1; then \
	  echo "error: missing system packages:$$missing and no apt-get here; install them with your package manager" >&2; exit 1; fi; \
	export DEBIAN_FRONTEND=noninteractive; \
	$$SUDO apt-get install -y -q --no-install-recommends $$missing >/dev/null 2>&1 \
	  || { $$SUDO apt-get update -q >/dev/null && $$SUDO apt-get install -y -q --no-install-recommends $$missing; } \
	  || { echo "error: could not install system packages:$$missing" >&2; exit 1; }

test: install
	$(BIN)/python -m pytest --durations=20

# Without the end-to-end workflow runs and the other tests marked slow (pyproject.toml).
test-fast: install
	$(BIN)/python -m pytest -m "not slow" --durations=10

# The package as a user without a checkout gets it: `pip install .` into a fresh venv
# ($(WHEEL_VENV), removed first), then, from another folder, `mbesreg --help` and the config
# schema read from the installed package (not from this checkout).
WHEEL_VENV ?= $(or $(TMPDIR),/tmp)/mbesreg-install-check
test-install: system-packages
	rm -rf $(WHEEL_VENV)
	$(PYTHON) -m venv $(WHEEL_VENV)
	$(WHEEL_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(WHEEL_VENV)/bin/python -m pip install --quiet torch==2.13.0
	$(WHEEL_VENV)/bin/python -m pip install --quiet $(CURDIR)
	cd $(WHEEL_VENV) && bin/mbesreg --help >/dev/null && bin/python -c "import mbesreg, mbesreg.config as c; \
	  assert '/site-packages/' in mbesreg.__file__, mbesreg.__file__; \
	  c.load_config('$(CURDIR)/config/tiny.yaml'); print('test-install: ok,', mbesreg.__file__)"
	rm -rf $(WHEEL_VENV)

# The SLURM profile against a real scheduler (as root): a single-node cluster on this machine
# (tools/local-slurm/start; apt-gets munge, slurm-wlm, slurmdbd, mariadb-server where missing),
# config/tiny.yaml through profiles/slurm and locally, the results compared, the cluster
# stopped. Hard limit TEST_SLURM_TIMEOUT seconds (default 1500). See profiles/slurm/README.md.
test-slurm: install
	TEST_SLURM_BIN=$(abspath $(BIN)) tools/local-slurm/test

benchmark: install
	$(BIN)/snakemake --cores $(CORES)
	$(BIN)/mbesreg results-md --results results/dotson-sim --tables recall_all

bench: install
	$(BIN)/python benchmarks/run_all.py

# The zoo's recipe (config/train-cpu.yaml), then the new checkpoints into models/ with a line
# per model saying how close they come to the shipped files.
models: install
	$(BIN)/snakemake --cores $(CORES) models --configfile config/train-cpu.yaml
	$(BIN)/mbesreg zoo update --from results/train-cpu/models --zoo models
	$(BIN)/mbesreg zoo check --zoo models

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/snakefmt --check .
	$(BIN)/snakemake --lint --cores 1
	$(BIN)/lint-imports

format: install
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .
	$(BIN)/snakefmt .

clean:
	rm -rf results logs .snakemake report.html

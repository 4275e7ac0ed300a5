# Set-up, main job and tests of dea-fenicsx. Every target installs what it needs (idempotent).
SHELL := /bin/bash
PYTHON := /usr/bin/python3
VENV := .venv
BIN := $(VENV)/bin
# libopenblas0-serial replaces the reference BLAS/LAPACK (Debian alternatives) under MUMPS and
# CHOLMOD: sparse factorisations 25-30 % faster. libsuitesparse-dev: CHOLMOD's headers, for
# the C helpers (dea_fenicsx/linalg/clib.py) that call it on each rank's subdomain.
DEB_PACKAGES := python3-dolfinx python3-gmsh python3-pytest python3-venv python3-scipy \
                python3-matplotlib python3-meshio python3-h5py openmpi-bin libgl1 libxrender1 \
                libosmesa6 libopenblas0-serial libsuitesparse-dev
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
# Ctrl-C to mpirun: its SIGTERM reaches the ranks after this many seconds and its SIGKILL as
# long again after that, the time they have to save the run (docs/mpi.md; Open MPI's 1 s
# may not be enough for an iteration and the files)
export OMPI_MCA_odls_base_sigkill_timeout := 5
MPIRUN := mpirun -n 2

.PHONY: setup run test lint clean

setup: $(VENV)/.installed

# Quiet: apt's and pip's output goes to SETUP_LOG, one line per stage here; a stage that
# fails shows the whole log and stops. STAGE NAME CMD... runs CMD with its output logged.
SETUP_LOG := $(VENV)/setup.log
STAGE = stage() { name="$$1"; shift; printf 'setup: %s ... ' "$$name"; \
  echo "=== $$name: $$*" >> $(SETUP_LOG); \
  if "$$@" >> $(SETUP_LOG) 2>&1; then echo ok; else rc=$$?; echo "failed (exit status $$rc)"; \
  echo "--- $(abspath $(SETUP_LOG)):"; cat $(SETUP_LOG); exit $$rc; fi; }; stage
APT_INSTALL = sh -c '$(SUDO) apt-get update && DEBIAN_FRONTEND=noninteractive \
  $(SUDO) apt-get install -y --no-install-recommends "$$@"' apt-get

# Debian packages (DOLFINx 0.5.2 stack), then a venv that sees them; numpy stays Debian's.
$(VENV)/.installed: pyproject.toml Makefile
	@mkdir -p $(VENV) && : > $(SETUP_LOG) && echo "setup: apt and pip output in $(abspath $(SETUP_LOG))"
	@missing=""; for p in $(DEB_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -z "$$missing" ]; then echo "setup: Debian packages ... installed"; \
	else $(STAGE) "Debian packages:$$missing" $(APT_INSTALL) $$missing; fi
	@[ -x $(BIN)/python ] || { $(STAGE) "venv $(VENV)" $(PYTHON) -m venv --system-site-packages $(VENV); }
	@$(STAGE) "numpy pinned to Debian's" sh -c '$(PYTHON) -c "import numpy; print(\"numpy==\" + numpy.__version__)" > $(VENV)/constraints.txt'
	@$(STAGE) "pip" $(BIN)/python -m pip install --upgrade "pip>=23" -c $(VENV)/constraints.txt
	@$(STAGE) "dea-fenicsx and its PyPI dependencies" $(BIN)/python -m pip install -c $(VENV)/constraints.txt -e ".[test]"
	@$(STAGE) "imports" $(BIN)/python -c "import dolfinx, pyvista, skfmm, ezdxf, shapely, imageio_ffmpeg"
	@touch $@

# The main job: the Case I optimisation end to end, on both cores.
run: setup
	$(MPIRUN) $(BIN)/dea-fenicsx optimize case1 --out runs/case1

# The whole suite: serial (one pytest worker a core, each test file on one worker, so a
# module's fixtures are built once), the MPI-marked tests under mpirun -n 2, then the state
# tests with the C helpers disabled (the petsc backend, solver.backend = "auto"'s fallback).
test: setup
	$(BIN)/python -m pytest -q -n auto --dist loadfile
	$(MPIRUN) $(BIN)/python -m pytest -q -m mpi -p no:cacheprovider
	DEA_FENICSX_NO_C=1 $(BIN)/python -m pytest -q -p no:cacheprovider tests/test_state.py \
	  tests/test_backend.py

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) .pytest_cache

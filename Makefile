# causalvad: `make help` lists the targets and the install settings.
#
# Install (the .venv that every target sets up on first use):
#   TORCH=cpu  (default) torch $(TORCH_VERSION) from PyTorch's CPU wheel index, tried with a
#              short timeout; where that index cannot be reached (an offline machine with its
#              own wheels and package mirror), pip's own configured sources. On a machine whose
#              only source is the public index that fallback is the CUDA build: a warning says so.
#   TORCH=cuda torch $(TORCH_VERSION) from TORCH_INDEX when set (a CUDA wheel index of
#              pytorch.org), else from pip's own sources (on Linux x86_64 the public index's
#              torch is the CUDA build).
PYTHON ?= python3
VENV ?= .venv
TORCH ?= cpu
TORCH_VERSION ?= 2.13.0
TORCH_SPEC ?= torch==$(TORCH_VERSION)
TORCH_CPU_INDEX ?= https://download.pytorch.org/whl/cpu
TORCH_INDEX ?=
TORCH_INDEX_TIMEOUT ?= 10
PIP_EXTRA ?=
EXTRAS ?= nuscenes,faiss,test,highway
DEMO_OUT ?= demo
SMOKE_OUT ?= smoke
TEST_WORKERS ?= 2
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
# keep in step with requires-python in pyproject.toml: every dependency installs from wheels there
PY_MIN := 3.10
PY_MAX := 3.13

.DEFAULT_GOAL := help
.PHONY: help venv smoke demo test test-slow test-all clean

help: ## this list
	@echo "causalvad: make TARGET [VARIABLE=value ...]"
	@echo
	@awk 'BEGIN {FS = ":.*## "} /^[a-z][a-z-]*:.*## / {printf "  make %-10s %s\n", $$1, $$2}' $(MAKEFILE_LIST)
	@echo
	@echo "Install settings (the first target run creates $(VENV)):"
	@echo "  PYTHON=$(PYTHON)        Python $(PY_MIN) to below $(PY_MAX), with venv (Debian/Ubuntu: python3-venv)"
	@echo "  TORCH=$(TORCH)            cpu: PyTorch's CPU wheel index first, then pip's own sources; cuda: see README"
	@echo "  TORCH_SPEC=$(TORCH_SPEC)"
	@echo "  TORCH_INDEX=$(TORCH_INDEX)   (TORCH=cuda: the wheel index to install torch from; empty = pip's own sources)"
	@echo "  TORCH_CPU_INDEX=$(TORCH_CPU_INDEX)  TORCH_INDEX_TIMEOUT=$(TORCH_INDEX_TIMEOUT) s"
	@echo "  PIP_EXTRA=$(PIP_EXTRA)   (extra pip options for the torch install)"
	@echo "  EXTRAS=$(EXTRAS)"
	@echo "  TEST_WORKERS=$(TEST_WORKERS)   (pytest-xdist processes of the test targets, one torch thread each; 0: none)"
	@echo "Needs: make, $(PYTHON) with venv, about 2 GB of disk; 'make clean' removes $(VENV), $(DEMO_OUT)/ and $(SMOKE_OUT)/."

$(VENV)/.installed: pyproject.toml Makefile
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: '$(PYTHON)' not found; install Python $(PY_MIN)-3.12 or run make PYTHON=/path/to/python3.12 ..." >&2; exit 1; }
	@$(PYTHON) -c 'import sys; lo = tuple(map(int, "$(PY_MIN)".split("."))); hi = tuple(map(int, "$(PY_MAX)".split("."))); sys.exit(0 if lo <= sys.version_info[:2] < hi else 1)' || { \
	  echo "error: $(PYTHON) is Python $$($(PYTHON) -c 'import platform; print(platform.python_version())'); causalvad needs Python >= $(PY_MIN) and < $(PY_MAX)," >&2; \
	  echo "       where every dependency installs from wheels (numpy<2, which nuscenes-devkit pins, has none for newer Pythons)." >&2; \
	  echo "       Run e.g.  make $(MAKECMDGOALS) PYTHON=python3.12" >&2; exit 1; }
	@$(PYTHON) -c 'import venv, ensurepip' 2>/dev/null || { echo "error: $(PYTHON) cannot create a virtual environment (no venv/ensurepip); on Debian/Ubuntu: sudo apt-get install python3-venv" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --progress-bar on --upgrade pip
	@# torch first and pinned, so that nothing below can pull another build of it
	@if [ "$(TORCH)" = cpu ]; then \
	  echo "== torch (CPU): trying $(TORCH_CPU_INDEX) (timeout $(TORCH_INDEX_TIMEOUT) s)"; \
	  if $(PIP) install --progress-bar on --timeout $(TORCH_INDEX_TIMEOUT) --retries 1 --index-url $(TORCH_CPU_INDEX) $(PIP_EXTRA) "$(TORCH_SPEC)"; then :; else \
	    echo "== torch (CPU): $(TORCH_CPU_INDEX) did not serve $(TORCH_SPEC); falling back to pip's own sources." ; \
	    echo "   Where those hold a local CPU wheel (an offline mirror) it is used; where the only source is the public" ; \
	    echo "   index this installs its default build, which on Linux x86_64 is the CUDA one (several GB)." ; \
	    $(PIP) install --progress-bar on $(PIP_EXTRA) "$(TORCH_SPEC)" || exit 1; \
	  fi; \
	elif [ "$(TORCH)" = cuda ]; then \
	  echo "== torch (CUDA): $(TORCH_SPEC) from $(if $(TORCH_INDEX),$(TORCH_INDEX),pip's own sources)"; \
	  $(PIP) install --progress-bar on $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) $(PIP_EXTRA) "$(TORCH_SPEC)" || exit 1; \
	else \
	  echo "error: TORCH=$(TORCH); use TORCH=cpu or TORCH=cuda" >&2; exit 1; \
	fi
	$(PY) -c 'import torch; print("torch", torch.__version__, "CUDA", torch.version.cuda)'
	$(PIP) install --progress-bar on -e ".[$(EXTRAS)]"
	touch $@

venv: $(VENV)/.installed ## create .venv and install torch and causalvad (editable, every extra)

smoke: venv ## the whole pipeline on the smoke preset, closed loop included (about 6 min on 2 CPU cores), into smoke/
	$(VENV)/bin/causalvad reproduce --preset smoke --out $(SMOKE_OUT) --closed-loop

demo: venv ## the main job on the nano world, closed loop included (about 85 min on 2 CPU cores), into demo/
	$(VENV)/bin/causalvad reproduce --preset nano --out $(DEMO_OUT) --closed-loop

# The suites run in TEST_WORKERS pytest-xdist processes (0: in this process), a test file to a
# worker so that its module fixtures are built once, each worker at one torch thread: two torch
# processes with several threads each on the same cores spin against each other.
PYTEST := OMP_NUM_THREADS=1 $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test: venv ## the default test suite
	$(PYTEST)

test-slow: venv ## the slow tests only
	$(PYTEST) -m slow

test-all: venv ## every test
	$(PYTEST) -m "slow or not slow"

clean: ## remove .venv, demo/ and smoke/
	rm -rf $(VENV) $(DEMO_OUT) $(SMOKE_OUT)

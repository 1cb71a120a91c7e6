# Quick start:  make demo   (set up .venv, run the main job on the embedded world)
#               make test   (set up .venv, run the default test suite)
# A GPU user overrides the torch build, e.g.  make demo TORCH_SPEC="torch==2.13.0" PIP_EXTRA="--index-url ..."
PYTHON ?= python3
VENV ?= .venv
TORCH_SPEC ?= torch==2.13.0
PIP_EXTRA ?=
DEMO_OUT ?= demo
PY := $(VENV)/bin/python

.PHONY: venv demo test test-slow test-all clean

$(VENV)/.installed: pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and pinned, so nothing below can pull a multi-GB CUDA build
	$(PY) -m pip install -q $(PIP_EXTRA) "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[nuscenes,faiss,test,highway]"
	touch $@

venv: $(VENV)/.installed

demo: venv
	$(VENV)/bin/causalvad reproduce --preset nano --out $(DEMO_OUT) --closed-loop

test: venv
	$(PY) -m pytest -q

test-slow: venv
	$(PY) -m pytest -q -m slow

test-all: venv
	$(PY) -m pytest -q -m "slow or not slow"

clean:
	rm -rf $(VENV) $(DEMO_OUT)

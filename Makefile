# Two commands on a fresh machine: `make run` and `make test`.
# Both create .venv when it is missing and install into it once; the stamp file
# .venv/.installed is newer than pyproject.toml after a successful install, so
# later calls skip pip entirely. Details and the manual/GPU install: docs/install.md.

PYTHON ?= python3
VENV   ?= .venv
# Installed before the project so pip keeps it: the CPU wheel is quick to fetch.
# A GPU machine passes its CUDA build, e.g. `make install TORCH=torch`.
TORCH  ?= torch==2.13.0
ARGS   ?=
# pytest-xdist: 2 workers (CI's 2 cores; not -n auto, which on a big box would start a worker,
# and its copy of the session fixtures, per core). loadfile: a test file runs on one worker
# (its module fixtures built once); tests/conftest.py hands out the files with slow tests first.
# `make test XDIST=` runs serially, e.g. for a single test.
XDIST  ?= -n 2 --dist loadfile --no-loadscope-reorder

PY    := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test test-quick install clean-venv

run: $(STAMP)
	$(PY) -m anomalyzoo $(ARGS)

test: $(STAMP)
	$(PY) -m pytest $(XDIST) $(ARGS)

# everything but the tests marked slow (multirun, DDP, kill-and-resume, notebooks,
# browser, torch.compile): for the edit-test loop; CI runs `make test`
test-quick: $(STAMP)
	$(PY) -m pytest $(XDIST) -m "not slow" $(ARGS)

install: $(STAMP)

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

clean-venv:
	rm -rf $(VENV)

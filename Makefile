# Two entry points: `make demo` (the main job) and `make test`. Both build .venv on first use.
# torch is installed first, pinned to the CPU build that lies on this machine's disk, so that
# nothing that depends on torch pulls a multi-GB CUDA build; elsewhere `pip install -e .` works.
VENV   ?= .venv
PY     := $(VENV)/bin/python
TORCH  ?= torch==2.13.0
export MUJOCO_GL ?= egl

.PHONY: venv demo test test-slow
venv: $(VENV)/.installed

$(VENV)/.installed: setup.cfg pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check "$(TORCH)"
	$(PY) -m pip install --quiet --disable-pip-version-check -e ".[tests,zoo,plots]"
	touch $@

demo: venv
	$(PY) -m sb3_tad.experiments.demo

test: venv
	$(PY) -m pytest -m "not slow" -q

test-slow: venv
	$(PY) -m pytest -m slow -q

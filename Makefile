# Two commands do all their own set-up on a fresh machine:
#   make demo   sim recordings -> ingest -> dataset summary -> Rerun file -> short training
#   make test   the default test suite (slow tests excluded; `make test-slow` runs them)
VENV ?= .venv
PY := $(VENV)/bin/python
# A bare `torch` requirement can pull a multi-GB CUDA build; pin the CPU wheel for set-up.
TORCH_SPEC ?= torch==2.13.0
export MUJOCO_GL ?= egl

.PHONY: setup demo test test-slow lint bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e '.[all,test]'
	touch $@

demo: setup
	$(PY) -m pipelines.demo --out demo_out

test: setup
	$(PY) -m pytest -q --durations=15

test-slow: setup
	$(PY) -m pytest -q -m slow

lint: setup
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports

bench: setup
	for b in benchmarks/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf demo_out .pytest_cache

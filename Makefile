# The few commands people type. PY may point at a virtual environment's python.
PY ?= python

.PHONY: install test lint format docs bench demo

# torch==2.13.0 first: on this project's machines it is a CPU build that lies on disk,
# while an unpinned torch may pull a multi-GB CUDA build.
install:
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[tests,zoo,docs,cluster]"

test: install
	$(PY) -m pytest -q

lint:
	$(PY) -m ruff check sb3_bdpi envs tests benchmarks
	$(PY) -m ruff format --check sb3_bdpi envs tests benchmarks

format:
	$(PY) -m ruff format sb3_bdpi envs tests benchmarks
	$(PY) -m ruff check --fix sb3_bdpi envs tests benchmarks

docs:
	$(PY) -m sphinx -W --keep-going -b html docs docs/_build/html

bench: install
	$(PY) -m pip install -q -e ".[bench]"
	$(PY) benchmarks/bench_bdpi.py
	$(PY) benchmarks/bench_env.py

demo: install
	$(PY) examples/transfer_demo.py

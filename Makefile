# lapctl: every target creates .venv when it is missing and installs the exact
# tested versions from constraints.txt into it.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.lapctl-installed
OUT    ?= bench-out

.PHONY: venv test lint typecheck pytest bench docs clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, pinned: the CPU build on disk, never a multi-GB CUDA download.
	$(BIN)/python -m pip install --quiet -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev,ray,docs,onnx,ros,viewer]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check lapctl tests benchmarks examples docs/scripts docs/ext
	$(BIN)/ruff format --check lapctl tests benchmarks examples docs/scripts docs/ext

typecheck: $(STAMP)
	$(BIN)/mypy lapctl

pytest: $(STAMP)
	$(BIN)/python -m pytest -n 2 lapctl tests

# pytest also builds the docs with warnings as errors (tests/test_docs.py) and runs examples/.
test: lint typecheck pytest

# the default table, then a small two-instrument section (docs/concepts/benchmark.rst)
bench: $(STAMP)
	$(BIN)/lapctl bench --out $(OUT)
	$(BIN)/lapctl bench --instruments 2 --controllers autocamera,ibvs,ibvs-discrete,random \
	  --scenarios A --trajectories bimanual --episodes 10 --track-episodes 4 --out $(OUT)/pair

docs: $(STAMP)
	$(BIN)/sphinx-build -W --keep-going -b html docs docs/_build/html

clean:
	rm -rf $(VENV) docs/_build .pytest_cache .mypy_cache .ruff_cache build

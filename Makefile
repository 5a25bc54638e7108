# The README's two commands: `make demo` (the main job) and `make test` (the whole suite).
# Both create .venv on first use. torch is installed first, pinned to the CPU build 2.13.0 that
# pip finds on this machine's disk; the project's own range then adds nothing (docs/install.md).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TORCH_SPEC ?= torch==2.13.0
DEMO_OUT ?= demo-output
PYTEST_ARGS ?=

.PHONY: demo test lint bench docs clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else "Python >= 3.10 is needed; set PYTHON=python3.11")'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet "$(TORCH_SPEC)"
	$(PY) -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/teleop-intent run --out $(DEMO_OUT) --force

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

lint: $(STAMP)
	$(PY) -m pip install --quiet ruff
	$(PY) -m ruff check .

bench: $(STAMP)
	$(PY) benchmarks/bench_estimators.py --with-models
	$(PY) benchmarks/bench_vision.py

# docs/cli.md is generated from the parser; tests/test_cli_reference.py fails when they differ.
docs: $(STAMP)
	$(PY) -m evaluation.cli_reference --write docs/cli.md

clean:
	rm -rf $(VENV) $(DEMO_OUT) build *.egg-info .pytest_cache .hypothesis

# Mutation testing (docs/development.md): mutmut on the modules that carry the project's promises;
# never part of `make test` or CI. MUTANTS: mutant name globs (default: every configured module);
# MUTATION_TESTS: the test files this module's mutants run (the others of [tool.mutmut] are deselected).
MUTANTS ?=
MUTATION_TESTS ?=
.PHONY: mutation
mutation: $(STAMP)
	$(PY) -m pip install --quiet "mutmut>=3.3"
	PYTEST_ADDOPTS="$(if $(MUTATION_TESTS),$(patsubst %,--deselect %,$(filter-out $(MUTATION_TESTS),$(wildcard tests/test_*.py))))" \
	OMP_NUM_THREADS=1 nice -n 15 $(VENV)/bin/mutmut run --max-children 2 $(foreach m,$(MUTANTS),'$(m)')
	$(VENV)/bin/mutmut results

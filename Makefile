# raycheck: `make suite` runs the default conformance suite and writes its report;
# `make test` runs the tests. Both set everything up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
REPORT ?= out/report

.PHONY: test suite showcase stability bench lock clean setup docs lint typecheck warm

setup: $(STAMP)

$(STAMP): requirements.lock pyproject.toml scripts/install-system-deps
	./scripts/install-system-deps
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip "setuptools>=77"
	$(BIN)/python -m pip install -q --require-hashes -r requirements.lock
	$(BIN)/python -m pip install -q --no-deps -e .
	$(BIN)/raycheck warm   # compile the tracer's kernels into their cache once, here, not in the first run
	touch $(STAMP)

# After a change to the kernels (a new cache folder, tracer/_jit.py), or in a CI step: compile them now.
warm: $(STAMP)
	$(BIN)/raycheck warm

# The tests, on every core: pytest-xdist with TEST_WORKERS worker processes, one test file per
# unit of work (--dist loadfile: a file's module fixtures, such as test_wheel's built wheel and venvs,
# are made once; tests/conftest.py orders the longest files first, and --no-loadscope-reorder keeps that
# order: xdist would hand out the files with the most tests first). TEST_WORKERS=0 runs them in
# this process, one after another.
TEST_WORKERS ?= $(shell nproc 2>/dev/null || echo 2)
XDIST := $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder)
# Under coverage.py (branch coverage, [tool.coverage.*] in pyproject.toml; pytest-cov measures the
# xdist workers): the figure is printed after them; the tracer's numpy reference path (tracer/*.py,
# not the compiled kernels) must keep COVERAGE_FLOOR percent, the rest is reported without a floor.
# `make test COVERAGE=0` runs the tests alone: coverage's tracer (Python 3.11) made five tracer test
# files about 2x slower (36-47 s -> 75-93 s) and the gate-message and POV-Ray export tests 1.4x.
COVERAGE ?= 1
# 85: the CI run of the fifth stop measured 88.3% (tracer/*.py, kernels omitted).
COVERAGE_FLOOR ?= 85
test: $(STAMP)
ifeq ($(COVERAGE),0)
	$(BIN)/python -m pytest -q $(XDIST)
else
	$(BIN)/python -m coverage erase
	$(BIN)/python -m pytest -q $(XDIST) --cov --cov-branch --cov-report=term
	@echo "coverage of the tracer's numpy reference path (floor $(COVERAGE_FLOOR)%):"
	$(BIN)/python -m coverage report --include='tracer/*.py' --omit='tracer/kernels/*' \
	  --fail-under=$(COVERAGE_FLOOR)
endif

# ruff (rules in [tool.ruff]) and the import contracts ([tool.importlinter], on the installed tree).
lint: $(STAMP)
	$(BIN)/ruff check .
	./scripts/lint-imports

# mypy on the installed tree ([tool.mypy]; strict on the public API).
typecheck: $(STAMP)
	./scripts/typecheck

suite: $(STAMP)
	$(BIN)/raycheck suite --report $(REPORT) --json $(REPORT)/results.json --markdown $(REPORT)/summary.md

showcase: $(STAMP)
	$(BIN)/raycheck render scenes/showcase.yaml -o out/showcase.png --samples 3
	@echo "showcase image: out/showcase.png"

stability: $(STAMP)
	$(BIN)/raycheck stability --report out/stability

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_tracer.py

# Regenerate the pages that are generated from code (tests check they are current).
docs: $(STAMP)
	$(BIN)/raycheck schema --markdown > docs/scene-format.md
	$(BIN)/python -c "from raycheck.reports.gates import gates_markdown; print(gates_markdown())" > docs/gates.md
	$(BIN)/python -m raycheck.apidoc > docs/api.md

# Re-resolve the pinned, hashed dependency set after editing pyproject.toml.
lock:
	$(BIN)/python -m pip install -q uv && $(BIN)/uv pip compile pyproject.toml --extra test \
	  --generate-hashes --python-version 3.11 -o requirements.lock

clean:
	rm -rf out .pytest_cache .mypy_cache .coverage build/typecheck build/lint-imports

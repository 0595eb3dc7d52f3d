# raycheck: `make suite` runs the default conformance suite and writes its report;
# `make test` runs the tests. Both set everything up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
REPORT ?= out/report

.PHONY: test suite showcase stability bench lock clean setup docs warm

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

test: $(STAMP)
	$(BIN)/python -m pytest -q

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
	rm -rf out .pytest_cache

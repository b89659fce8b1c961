# hiltime: `make demo` runs the main job on a bundled default; `make test` runs the whole suite.
# Both create .venv and install what they need on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed
# seconds of the fuzz step of `make test` (environment or command line)
HILTIME_FUZZ_BUDGET ?= 75

.PHONY: demo test lint bench clean fuzz mutation

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

DEMO ?= captures/rig-quadcopter
demo: $(STAMP)
	$(BIN)/hiltime analyze $(DEMO) --html reports/demo.html --pdf reports/demo.pdf \
	    --json reports/demo.json --rounds-out reports/demo-rounds.parquet --force
	@echo "reports: reports/demo.html reports/demo.pdf reports/demo.json"

lint: $(STAMP)
	$(BIN)/ruff check src tests bench
	$(BIN)/mypy

test: $(STAMP) lint
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup -m "not rig" tests --doctest-modules src/hiltime
	# fuzz: mutated real captures and scope CSVs through capinfo, scopeinfo, analyze (fixed
	# budget; the seed is printed: HILTIME_FUZZ_SEED=S make test repeats a run)
	$(BIN)/python tests/fuzz_inputs.py --budget $(HILTIME_FUZZ_BUDGET)
	# the real-time rig's tests alone, one at a time: their timing is part of what they check
	# (each measures its own precondition and may skip with the figure; more than one skip fails: conftest.py)
	$(BIN)/python -m pytest -q -m rig tests

fuzz: $(STAMP)
	$(BIN)/python tests/fuzz_inputs.py --budget $(HILTIME_FUZZ_BUDGET)

# mutation testing (mutmut, one worker) of the modules that produce the numbers a user sees; not
# part of `make test` (slow). Each group runs its fast targeted tests only; prints the kill rate
# per module and every survivor not listed in tests/mutation/equivalent.md (then exits 1).
# MUTATION_GROUPS="report clock" runs some groups; MUTANTS='hiltime.clock.fit.*' some mutants.
MUTATION_GROUPS ?=
MUTANTS ?=
$(VENV)/.mutation: pyproject.toml $(STAMP)
	$(BIN)/python -m pip install -q -e '.[test,mutation]'
	touch $@

mutation: $(VENV)/.mutation
	$(BIN)/python tests/mutation/run_mutmut.py $(MUTATION_GROUPS) $(if $(MUTANTS),--mutants $(MUTANTS))

bench: $(STAMP)
	for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache .mypy_cache .ruff_cache

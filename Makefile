# The quick start: `make run` and `make test` each create the venv on first use, from the lock.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := requirements/lock.txt
RUNTIME_LOCK := requirements/runtime.txt
# The resolver that writes the locks; only `make lock` and `make check-latest` use it, in throwaway venvs.
UV_VERSION := 0.13.15
LOCK_FLAGS := --universal --fork-strategy fewest --python-version 3.11 --generate-hashes --no-cache

.PHONY: run test test-unit test-integration lint bench venv lock check-latest clean

# Exactly the locked versions, hashes checked; the project itself is installed without a build sandbox so that
# its build backend is the locked hatchling too. `pip check` fails the install if the lock is inconsistent.
$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	PIP_NO_CACHE_DIR=1 $(BIN)/python -m pip install -q --require-hashes -r $(LOCK)
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/swarm run $(SCENARIO)

# Two pytest-xdist workers (one per core of the two-core CI machine), each taking the next test when it is free
# (the tests of one xdist_group, sharing a module-scoped run, on one worker); then the tests marked `realtime`, alone: they judge deliveries and deadlines against wall-clock time, which
# another test sharing the cores would distort (docs/development.md#tests).
JOBS ?= 2
PARALLEL := -n $(JOBS) --dist loadgroup

# The tests start a few hundred Python processes (world, agents, coordinators, CLI commands), each importing the
# project: with its bytecode compiled once here, none spends ~0.1 s of CPU compiling it again, which a host that
# sets PYTHONDONTWRITEBYTECODE (as this project's Dockerfile does, and some CI images) would cost every one of them.
# compileall rewrites only what changed; a stale .pyc is never used (Python checks it against the source).
COMPILE := $(BIN)/python -m compileall -q -j 0 swarm topology agent sim_world coordinator bench tests
# And pytest keeps its assertion-rewritten test modules only where Python may write bytecode: without it, each
# pytest process (each worker, then the realtime half) spends seconds rewriting every test module again.
test test-unit test-integration: export PYTHONDONTWRITEBYTECODE :=

test: $(STAMP)
	$(BIN)/ruff check .
	$(COMPILE)
	$(BIN)/python -m pytest -q $(PARALLEL) -m "not realtime"
	$(BIN)/python -m pytest -q -m realtime

# The two halves of `make test` (docs/development.md#tests): everything in one process, and the real processes
# over real zenoh on loopback; each with its realtime tests alone at the end.
test-unit: $(STAMP)
	$(COMPILE)
	$(BIN)/python -m pytest -q $(PARALLEL) -m "not integration and not realtime"
	$(BIN)/python -m pytest -q -m "realtime and not integration"

test-integration: $(STAMP)
	$(COMPILE)
	$(BIN)/python -m pytest -q $(PARALLEL) -m "integration and not realtime"
	$(BIN)/python -m pytest -q -m "integration and realtime"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python -m bench

# Re-resolve both locks from pyproject.toml's ranges (the runtime lock is constrained to the full one, so the
# two never disagree on a version).
lock:
	rm -rf $(VENV)-lock && $(PY) -m venv $(VENV)-lock
	PIP_NO_CACHE_DIR=1 $(VENV)-lock/bin/python -m pip install -q uv==$(UV_VERSION)
	$(VENV)-lock/bin/uv pip compile pyproject.toml requirements/build.in --extra test --extra bench \
		$(LOCK_FLAGS) -o $(LOCK)
	$(VENV)-lock/bin/uv pip compile pyproject.toml requirements/build.in -c $(LOCK) $(LOCK_FLAGS) -o $(RUNTIME_LOCK)
	rm -rf $(VENV)-lock

# Drift check, outside CI: throwaway venvs with the newest versions the ranges allow, and the newest regardless
# of upper bounds; runs the recording, transport and scenario tests in each and prints a table.
check-latest: $(STAMP)
	$(BIN)/python -m bench.check_latest

clean:
	rm -rf $(VENV) $(VENV)-lock .pytest_cache

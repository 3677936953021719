PY ?= python

.PHONY: install install-latest test test-fast bench smoke gpu-bench

# the package and its test dependencies at the versions the suite passed on (constraints.txt)
install:
	$(PY) -m pip install -c constraints.txt -e ".[test]"

# the newest releases inside pyproject.toml's ranges (a new mujoco or jax, tried on purpose):
# in a fresh virtual environment, then make test; docs/long_runs.md#versions says what moved before
install-latest:
	$(PY) -m pip install --upgrade --upgrade-strategy eager -e ".[test]"

# two to four worker processes, one test file each at a time (a file's compiled fixtures stay in
# one worker); the workers share the session's compilation cache (tests/conftest.py); the 25
# slowest tests are listed at the end, so a CI log shows where the suite's time goes
test:
	$(PY) -m pytest -q -n auto --maxprocesses 4 --dist loadfile --durations=25 tests

# the edit loop: the toy-env (pointmass) and pure tests, no MJX program compiled; under 3 minutes
# on 2 CPU cores. `make test` (the whole suite) is what CI runs.
FAST_TESTS = tests/test_imports.py tests/test_layout.py tests/test_losses.py tests/test_replay.py \
	tests/test_bandit.py tests/test_train.py tests/test_cli.py tests/test_evaluate.py tests/test_toy.py
test-fast:
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not slow" $(FAST_TESTS)

smoke:
	$(PY) -m expectjax.run preset=smoke

bench:
	$(PY) experiments/probes/bench.py

# the GPU benchmark suite (experiments/probes/gpu_suite.sh): make gpu-bench OUT=FOLDER [PHASE=bench|update|envstep|ant] [BUDGET_S=SECONDS]
PHASE ?= bench
gpu-bench:
	@if [ -z "$(OUT)" ]; then echo "make gpu-bench: set OUT=FOLDER, the folder that receives the JSON results" >&2; exit 2; fi
	OUT="$(OUT)" BUDGET_S="$(BUDGET_S)" PY="$(PY)" bash experiments/probes/gpu_suite.sh $(PHASE)

PY ?= python

.PHONY: install test bench smoke gpu-bench

install:
	$(PY) -m pip install -e ".[test]"

# two to four worker processes, one test file each at a time (a file's compiled fixtures stay in
# one worker); the workers share the session's compilation cache (tests/conftest.py)
test:
	$(PY) -m pytest -q -n auto --maxprocesses 4 --dist loadfile tests

smoke:
	$(PY) -m expectjax.run preset=smoke

bench:
	$(PY) experiments/bench.py

# the GPU benchmark suite (experiments/gpu_suite.sh): make gpu-bench OUT=FOLDER [PHASE=bench|update|envstep|ant] [BUDGET_S=SECONDS]
PHASE ?= bench
gpu-bench:
	@if [ -z "$(OUT)" ]; then echo "make gpu-bench: set OUT=FOLDER, the folder that receives the JSON results" >&2; exit 2; fi
	OUT="$(OUT)" BUDGET_S="$(BUDGET_S)" PY="$(PY)" bash experiments/gpu_suite.sh $(PHASE)

PY ?= python

.PHONY: install test bench smoke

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

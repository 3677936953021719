PY ?= python

.PHONY: install test bench smoke

install:
	$(PY) -m pip install -e ".[test]"

test:
	$(PY) -m pytest -q tests

smoke:
	$(PY) -m expectjax.run preset=smoke

bench:
	$(PY) experiments/bench.py

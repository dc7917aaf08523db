# The two commands of the README: `make demo` (the main job) and `make test` (the tests).
.PHONY: setup demo test lint test-all bench notebook

setup: .venv/.installed
.venv/.installed: pyproject.toml constraints-cpu.txt scripts/setup.sh
	bash scripts/setup.sh

demo: setup
	bash scripts/demo.sh

test: setup lint
	.venv/bin/python -m pytest -q

lint: setup
	.venv/bin/ruff check .

test-all: setup
	.venv/bin/python -m pytest -q --run-slow

bench: setup
	.venv/bin/python -m pytest -q --run-benchmark -m benchmark -s

notebook: setup
	.venv/bin/python scripts/run_notebook.py

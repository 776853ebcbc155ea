# Two entry points for a fresh machine: `make demo` runs the main job, `make test` runs the tests.
# Both create .venv and install what they need (system programs through .ci/system-deps when run as root).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench lint clean sysdeps browser

# small matrices: one BLAS thread per process is faster than many (and the tests run two processes)
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,plot]'
	touch $(STAMP)

# the benchmark peers (dynamax brings JAX, ~600 MB): only for `make bench`
$(VENV)/.bench: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[test,plot,bench]'
	touch $(VENV)/.bench

sysdeps:
	./.ci/system-deps

browser:
	./.ci/system-deps --browser

demo: $(STAMP) sysdeps
	MPLBACKEND=Agg $(BIN)/python -m i2c demo --out out/demo

test: $(STAMP) browser
	MPLBACKEND=Agg $(BIN)/python -m pytest -q -n 2

bench: $(VENV)/.bench
	$(BIN)/python benchmarks/performance.py

# the linter (the dev extra): only for `make lint`
$(VENV)/.dev: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[test,plot,dev]'
	touch $(VENV)/.dev

lint: $(VENV)/.dev
	$(BIN)/python -m ruff check fgraph kalman i2c tests examples benchmarks

clean:
	rm -rf $(VENV) out .pytest_cache

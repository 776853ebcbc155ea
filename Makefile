# Two entry points for a fresh machine: `make demo` runs the main job, `make test` runs the tests.
# Both create .venv and install what they need (system programs through .ci/system-deps when run as root).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast test-latest docs bench lint mutants clean sysdeps browser

# small matrices: one BLAS thread per process is faster than many (and the tests run two processes)
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

# installs from constraints.txt, the versions the suite was last run against; test-latest tries the newest
PIP := $(BIN)/python -m pip install -q -c constraints.txt

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(PIP) -e '.[test,plot,dask,fast]'
	touch $(STAMP)

# the benchmark peers (dynamax brings JAX, ~600 MB): only for `make bench`
$(VENV)/.bench: $(STAMP)
	$(PIP) -e '.[test,plot,bench]'
	touch $(VENV)/.bench

sysdeps:
	./.ci/system-deps

browser:
	./.ci/system-deps --browser

demo: $(STAMP) sysdeps
	MPLBACKEND=Agg $(BIN)/python -m i2c demo --out out/demo

test: $(STAMP) browser
	MPLBACKEND=Agg $(BIN)/python -m pytest -q -n 2

# the development loop: everything but the tests marked slow
test-fast: $(STAMP) sysdeps
	MPLBACKEND=Agg $(BIN)/python -m pytest -q -n 2 -m "not slow"

# the suite against the newest release of every dependency, in a venv of its own (.venv-latest)
test-latest: browser
	test -x .venv-latest/bin/python || $(PYTHON) -m venv .venv-latest
	.venv-latest/bin/python -m pip install -q --upgrade pip
	.venv-latest/bin/python -m pip install -q --upgrade --upgrade-strategy eager -e '.[test,plot,dask]'
	MPLBACKEND=Agg .venv-latest/bin/python -m pytest -q -n 2

# the documentation site (the docs extra: Sphinx, furo, numpydoc, myst-nb): docs/check.py checks the pages'
# links, module names and code blocks, then Sphinx builds docs/_build/html with warnings as errors, running
# every tutorial notebook (docs/tutorials/) on the way
$(VENV)/.docs: $(STAMP)
	$(PIP) -e '.[test,plot,docs]'
	touch $(VENV)/.docs

docs: $(VENV)/.docs sysdeps
	MPLBACKEND=Agg $(BIN)/python docs/check.py
	rm -rf docs/api/generated  # autosummary leaves the pages of names no longer public; -E rereads every page, so every tutorial runs
	MPLBACKEND=Agg $(BIN)/python -m sphinx -E -b html -W --keep-going -q docs docs/_build/html
	@echo "docs: the site is docs/_build/html/index.html"

bench: $(VENV)/.bench
	$(BIN)/python benchmarks/performance.py

# the linter (the dev extra): only for `make lint`
$(VENV)/.dev: $(STAMP)
	$(PIP) -e '.[test,plot,dev]'
	touch $(VENV)/.dev

lint: $(VENV)/.dev
	$(BIN)/python -m ruff check fgraph kalman i2c tests examples benchmarks

# mutation testing (the mutation extra) of the modules in pyproject's [tool.mutmut]: the whole set takes
# hours; MUTANTS='fgraph.chain.guard*' runs the mutants whose names match; then the kill rate and survivors
$(VENV)/.mutation: $(STAMP)
	$(PIP) -e '.[test,plot,mutation]'
	touch $(VENV)/.mutation

mutants: $(VENV)/.mutation
	OPENBLAS_NUM_THREADS=1 MPLBACKEND=Agg $(BIN)/mutmut run --max-children 2 $(MUTANTS) || true
	$(BIN)/python .ci/mutation_rate.py

clean:
	rm -rf $(VENV) .venv-latest out .pytest_cache mutants docs/_build docs/api/generated docs/api/fgraph.md docs/api/kalman.md docs/api/i2c.md

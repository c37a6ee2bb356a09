# Two commands on a fresh machine:  make demo   (set up + the paper scenario, distributed)
#                                   make test   (set up + lint + the docs site + the whole test suite)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= runs/paper

.PHONY: setup demo test lint docs-site bench bench-studies bench-scale docs clean

$(STAMP): pyproject.toml
	@command -v gcc >/dev/null || { echo "installing gcc"; apt-get update -q && apt-get install -y -q gcc libc6-dev; }
	@$(PYTHON) -m venv --help >/dev/null 2>&1 || { apt-get update -q && apt-get install -y -q python3-venv; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)
	$(BIN)/formation build-fmu

demo: setup   # the paper end to end, and the animation of its SMC-NDO run
	$(BIN)/formation paper --out $(OUT) --overwrite
	$(BIN)/formation animate $(OUT)/smc_ndo/run.mcap --out $(OUT)/smc_ndo/animation.gif

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

docs-site: setup   # the documentation site (mkdocs.yml) into site/; a broken link fails it
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

# the suite on every core (pytest-xdist), then alone the tests that time what they check
test: lint docs-site
	FORMATION_FMU_WERROR=1 $(BIN)/python -m pytest -n auto -m "not serial"; parallel=$$?; \
	FORMATION_FMU_WERROR=1 $(BIN)/python -m pytest -m serial; serial=$$?; \
	exit $$(( parallel || serial ))

bench: setup
	$(BIN)/python benchmarks/bench.py

bench-studies: setup   # sweep throughput against one run, and the Dask path's overhead per run
	$(BIN)/python benchmarks/bench_studies.py

bench-scale: setup   # 4 to 256 followers: ms/step in-process and lockstep, memory, set-up
	$(BIN)/python benchmarks/bench_scale.py

docs: setup   # docs/ figures and reports, the README's and the docs pages' tables, from a fresh run
	$(BIN)/python docs/make_docs.py

clean:
	rm -rf build runs

# Two commands a newcomer types: `make run` (the paper's experiment) and `make test`.
# Each does its own set-up: virtual environment, install, the plant FMU build.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out/paper
# one BLAS thread unless the caller asks for more (tools/portability.py runs the suite with 2 as well)
OPENBLAS_NUM_THREADS ?= 1
# pytest-xdist workers (tests/conftest.py groups them: a file each, the wall-clock tests one at a time):
# one per core: the wall-clock tests (HIL, one at a time on one worker) then share the machine with one CPU-bound
# worker, not two — with 3 their 75 ms latency margin was crossed in 4 of 5 suite runs on a noisy 2-core VM (0 of 1
# with 2, which took 6:05 against 5:49)
TEST_WORKERS ?= 2

.PHONY: run test test-all bench fmu clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	$(BIN)/python -m channel.dialect.tools install
	touch $(STAMP)

fmu: $(STAMP)
	$(BIN)/python -m cosim.plant.build --fmi 2.0
	$(BIN)/python -m cosim.plant.build --fmi 3.0

## the paper's experiment on the FMU plant: prints RMS and sparsity, writes $(OUT)/
run: fmu
	$(BIN)/cosim run paper --out $(OUT)

## the test suite, slow tests included (what CI runs)
test: fmu
	OPENBLAS_NUM_THREADS=$(OPENBLAS_NUM_THREADS) $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

## only the fast tests
test-fast: fmu
	OPENBLAS_NUM_THREADS=$(OPENBLAS_NUM_THREADS) $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup -m "not slow"

bench: fmu
	$(BIN)/python tools/bench.py

clean:
	rm -rf build out .pytest_cache

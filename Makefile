# Two entry points for a fresh machine (see README):  make demo   |   make test
# `make install` builds .venv once: the project with its declared dependencies and its test and
# scale extras (pytest with xdist; Ray and Optuna for `immmot sweep`), then
# nuscenes-devkit 1.2.0 without its own dependency list (its numpy<2 pin conflicts with
# rerun-sdk; pyproject.toml declares what the devkit needs instead), then compiles the tracker's
# numba kernels into numba's on-disk cache (python -m immmot.warmup), so that the first demo
# neither waits for them nor counts their compile time as tracking.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
DEVKIT := nuscenes-devkit==1.2.0

.PHONY: install demo test bench clean
install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,scale]'
	$(BIN)/pip install -q --no-deps $(DEVKIT)
	$(BIN)/python -c "import nuscenes.eval.tracking.evaluate, rerun, numpy; assert int(numpy.__version__.split('.')[0]) >= 2"
	$(BIN)/python -m immmot.warmup
	touch $@

demo: install
	CI=$${CI:-} $(BIN)/immmot demo

# The whole suite on TEST_WORKERS pytest-xdist worker processes (TEST_WORKERS=0: in one process),
# each test file on one worker (--dist loadfile: a module's fixtures are built once); a plain
# `pytest tests/test_x.py` runs in one process. pytest exit 5 means "no tests collected": a
# failure here, never a silent pass.
TEST_WORKERS ?= 2
test: install
	@$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; exit $$rc

clean:
	rm -rf $(VENV) .pytest_cache

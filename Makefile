# The two commands of the README: `make demo` (the main job) and `make test`.
# Each makes its own virtual environment and installs what it needs.
# `make test-fast` is the edit loop: every test but the tiers slow, train, ray and browser (tests/conftest.py TIERS).
# PYTEST_ARGS goes to pytest in both, e.g. `make test PYTEST_ARGS=--durations=25` (as .ci/run does); PYTEST_JOBS=1
# runs the tests in one process.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# A CPU build of torch; a bare `torch` requirement would pull a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0
# Where the index pip uses serves a CUDA build under that version: a CPU wheel index for torch alone, e.g.
# `make demo TORCH_INDEX=<url>` (empty: pip's own index and configuration).
TORCH_INDEX ?=
PYTEST_ARGS ?=
# Test processes (pytest-xdist): one per core. Most tests wait on processes they start, so two share a core well.
PYTEST_JOBS ?= auto
FAST_TIER := not slow and not train and not ray and not browser

.PHONY: demo test test-fast lint bench clean browser

$(BIN)/skena-bench: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet $(if $(TORCH_INDEX),--index-url "$(TORCH_INDEX)") "$(TORCH_SPEC)"
	$(BIN)/pip install --quiet -e ".[test,baselines,ray,mesh,web]"
	touch $@

demo: $(BIN)/skena-bench
	$(BIN)/skena-bench eval --agent oracle --split val_unseen_high --episodes 20 --out runs/demo.json --overwrite

test: $(BIN)/skena-bench browser
	$(BIN)/python -m pytest -q -n $(PYTEST_JOBS) $(PYTEST_ARGS)

test-fast: $(BIN)/skena-bench
	$(BIN)/python -m pytest -q -n $(PYTEST_JOBS) -m "$(FAST_TIER)" $(PYTEST_ARGS)

# The browser tests drive Debian's Chromium through playwright (playwright's own browser download is not used).
# Installed here when missing and this is a root shell with apt-get; otherwise those tests say why they skip.
browser:
	@command -v chromium >/dev/null || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && \
	  { DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null 2>&1 || \
	    { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null; }; }; } || \
	  echo "no Chromium (apt-get install chromium): the browser tests will be skipped"

lint: $(BIN)/skena-bench
	$(BIN)/ruff check skena_bench baselines tests benchmarks docs examples
	$(BIN)/ruff format --check skena_bench baselines tests benchmarks docs examples

bench: $(BIN)/skena-bench
	$(BIN)/skena-bench bench

clean:
	rm -rf $(VENV) runs

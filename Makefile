# Two commands: `make demo` and `make test`. Everything else is a helper.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)

.PHONY: demo test test-fast lint bench results venv clean browser llvm

# uv installs the same versions as pip (the same ranges, pyproject.toml) in 16 s where pip took 102 s from an
# empty cache (2026-12-24); pip where uv cannot
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	{ $(PY) -m pip install --quiet uv && $(VENV)/bin/uv pip install --quiet --python $(PY) -e '.[test]'; } \
	  || $(PY) -m pip install --quiet -e '.[test]'
	@$(MAKE) --no-print-directory llvm
	$(PY) -m allfreq._warmup
	rm -f $(VENV)/.installed-*
	touch $@

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/allfreq demo --out allfreq-demo

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

# Mitsuba's LLVM ray tracer (the default backend where it runs) needs a shared libLLVM: Debian's libllvm19. An
# older one that happens to be installed is not enough: libLLVM 15 aborts the process on Mitsuba's render kernels
# (allfreq.visibility.mitsuba.MIN_LLVM).
llvm:
	@ls /usr/lib/*/libLLVM*19* >/dev/null 2>&1 || { \
	  echo "installing libllvm19 for Mitsuba 3's LLVM ray tracer (apt-get)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq libllvm19 >/dev/null \
	  || echo "warning: libllvm19 could not be installed: precompute falls back to Embree"; }

# The viewer's browser tests drive Debian's chromium (never `playwright install`, which downloads a browser).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  echo "installing chromium for the viewer's browser tests (apt-get)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium >/dev/null \
	  || echo "warning: chromium could not be installed: the browser tests will be skipped (they fail under CI)"; }

# two pytest-xdist workers: the machine's two cores (the benchmark suites' quick rows are shared through the run's
# temporary folder, tests/conftest.py); work stealing, so that neither waits idle at the end while the other
# holds a queue of slow tests; `pytest tests/test_x.py` alone still runs in one process
test: $(STAMP) lint browser
	$(PY) -m pytest -q -n 2 --dist worksteal

# the day-to-day loop: the suite without the tests marked slow (make test runs them all)
test-fast: $(STAMP) lint browser
	$(PY) -m pytest -q -n 2 --dist worksteal -m "not slow"

bench: $(STAMP)
	$(VENV)/bin/allfreq bench

# the full evaluation (64 min on this 2-core machine in a slow sitting, 2026-12-25; the header of docs/results.md gives each run's minutes):
# docs/results.md, docs/results.json and the plots in docs/img/results/
results: $(STAMP) browser
	$(VENV)/bin/allfreq bench --results docs/results.md

clean:
	rm -rf $(VENV) allfreq-demo .pytest_cache

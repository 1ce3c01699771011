# Set-up and entry points. Every target creates .venv and installs what it needs from PyPI.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
BASE_STAMP := $(VENV)/.installed-base
TEST_STAMP := $(VENV)/.installed-test
BENCH_STAMP := $(VENV)/.installed-bench
DEMO_OUT ?= demo_out
WEB := examples/web
THREE_STAMP := $(WEB)/node_modules/.package-lock.json

.PHONY: demo test bench lint clean web web-deps web-screenshot

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(BASE_STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(TEST_STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install --quiet -e '.[test,cluster]'
	touch $@ $(BASE_STAMP)

$(BENCH_STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install --quiet -e '.[bench,cluster]'
	touch $@ $(BASE_STAMP)

# three.js for the web example and its browser tests, from npm at the version
# package-lock.json pins; without npm the browser tests skip (outside CI)
$(THREE_STAMP): $(WEB)/package.json $(WEB)/package-lock.json
	cd $(WEB) && npm ci --no-audit --no-fund --loglevel=error

web-deps:
	@if command -v npm >/dev/null 2>&1; then $(MAKE) --no-print-directory $(THREE_STAMP); \
	else echo "npm not found: the web example and its browser tests need it"; fi

demo: $(BASE_STAMP)
	$(BIN)/python examples/demo.py --out $(DEMO_OUT)

test: $(TEST_STAMP) web-deps
	$(BIN)/ruff check .
	$(BIN)/python -m pytest $(PYTEST_ARGS)

bench: $(BENCH_STAMP)
	$(BIN)/python -m benchmarks.run $(if $(QUICK),--quick)

web: $(BASE_STAMP) $(THREE_STAMP)
	@test -d $(DEMO_OUT)/leather_lpca || $(MAKE) --no-print-directory demo
	$(BIN)/btfcl web $(DEMO_OUT)/leather_laf $(DEMO_OUT)/leather_slaf $(DEMO_OUT)/leather_rf \
		$(DEMO_OUT)/leather_pca $(DEMO_OUT)/leather_lpca -o $(DEMO_OUT)/web
	$(BIN)/python $(WEB)/serve.py $(DEMO_OUT)/web

web-screenshot: $(TEST_STAMP) $(THREE_STAMP)
	$(BIN)/python $(WEB)/screenshot.py $(DEMO_OUT)/web docs/images/web_example.png \
		--materials leather_pca,leather_lpca,leather_rf

lint: $(TEST_STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) $(DEMO_OUT) $(WEB)/node_modules .pytest_cache .ruff_cache build dist

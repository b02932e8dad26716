# Two entry points: `make demo` and `make test`. Each creates .venv on first use and
# reinstalls only when pyproject.toml changes.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean browser

# The report test opens the demo page in Debian's Chromium (headless). Installed when missing and
# running as root (CI, a fresh machine); otherwise that one test is skipped with its reason.
browser:
	@if ! command -v chromium >/dev/null 2>&1; then \
		if [ "$$(id -u)" = 0 ]; then \
			apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
		else \
			echo "chromium not installed and not root: the browser test will be skipped"; \
		fi; \
	fi

# robosuite, myosuite and metaworld are installed for their object meshes only (see the data extra
# in pyproject.toml), without their simulator dependencies.
$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[data,dev,ray]'
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps 'robosuite==1.5.2'
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps 'myosuite==2.12.2'
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps 'metaworld==3.1.1'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/affordgrasp demo

test: $(STAMP) browser
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/fit.py
	$(BIN)/python benchmarks/predict.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info

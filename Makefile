# Set-up and everyday commands. `make demo` and `make test` each build .venv when it is missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint format clean syslibs

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

# open3d needs Debian's libusb-1.0-0 at import time (../shared/PITFALLS.md); the report's
# browser test (tests/test_report_browser.py) needs Debian's chromium. Both installed as root.
syslibs:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = "0" ]; then \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || \
	     (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libusb-1.0-0 >/dev/null)) \
	    || { echo "furrow: could not install libusb-1.0-0 with apt-get; install it by hand"; exit 1; }; \
	  else \
	    echo "furrow: open3d needs the system package libusb-1.0-0: run 'sudo apt-get install libusb-1.0-0'"; exit 1; \
	  fi; \
	fi
	@if ! command -v chromium >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = "0" ]; then \
	    (apt-get install -y -qq chromium >/dev/null 2>&1 || \
	     (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq chromium >/dev/null)) \
	    || { echo "furrow: could not install chromium with apt-get; install it by hand"; exit 1; }; \
	  else \
	    echo "furrow: the report's browser test needs chromium: run 'sudo apt-get install chromium'"; \
	  fi; \
	fi

demo: syslibs $(STAMP)
	$(VENV)/bin/furrow demo

test: syslibs $(STAMP)
	$(VENV)/bin/ruff check furrow tests bench
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check furrow tests bench
	$(VENV)/bin/ruff format --check furrow tests bench

format: $(STAMP)
	$(VENV)/bin/ruff format furrow tests bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

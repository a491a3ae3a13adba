# The two set-up commands of the README:  make demo  (the main job)  and  make test  (the tests).
# Both start from nothing: system library, virtualenv, package and its dependencies.

PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench-quick setup sysdeps lint clean

setup: sysdeps $(STAMP)

# open3d fails at import without libusb-1.0; install it when it is missing.
sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing libusb-1.0 (needed by open3d)"; \
	  SUDO=$$( [ "$$(id -u)" -eq 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0; \
	fi

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) (Python 3.11)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/rdv run scenarios/case_study.yaml

test: setup
	$(PY) -m pytest -m "not slow" -q

bench-quick: setup
	for b in bus plant timing slam planner mpc; do $(VENV)/bin/rdv bench $$b --quick --json | tail -n 1; done

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

# The README's two commands: `make demo` and `make test`. Everything installs itself into .venv.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install mavsdk3 demo test bench sitl clean record-golden fuzz


# A second, small venv for scripts written against MAVSDK-Python 3.x (the gRPC package with its bundled
# mavsdk_server): it has the same package name as the 4.x binding in .venv, so it cannot live there.
# It holds the pinned mavsdk and its dependencies only; the stamp names the version, so a new pin rebuilds it.
# tests/test_mavsdk3_scripts.py runs tests/mavsdk3/*.py with its python (MAVSDK3_PYTHON); the last step
# checks that the bundled mavsdk_server runs on this machine.
MAVSDK3_VERSION := 3.17.4
VENV3 := .venv-mavsdk3
PY3 := $(VENV3)/bin/python
STAMP3 := $(VENV3)/.installed-$(MAVSDK3_VERSION)

$(STAMP3):
	rm -rf $(VENV3)
	$(PYTHON) -m venv $(VENV3)
	$(PY3) -m pip install --quiet --disable-pip-version-check 'mavsdk==$(MAVSDK3_VERSION)'
	$(PY3) -W ignore -c 'import os, subprocess, mavsdk; \
		subprocess.run([os.path.join(os.path.dirname(mavsdk.__file__), "bin", "mavsdk_server"), "--help"], \
		               check=True, stdout=subprocess.DEVNULL, timeout=20)'
	touch $(STAMP3)

mavsdk3: $(STAMP3)

$(STAMP): pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The compiled plant library and autopilot loop (C, beside their sources): rebuilt when a source changes.
CSOURCES := $(wildcard bridge/plants/c/*.[ch] firmware_sim/c/*.[ch])
CBUILT := $(VENV)/.compiled

install: $(CBUILT)

$(CBUILT): $(STAMP) $(CSOURCES)
	$(PY) setup.py --quiet build_ext --inplace
	touch $(CBUILT)

# The cell-tower maintenance mission (UGV + helicopter) on the internal plant, flown as fast as
# lockstep allows, with a report and plots in runs/<timestamp>/. SPEEDUP=1 for QGroundControl to watch.
demo: install
	$(PY) -m gcs fly missions/cell_tower.json --speedup $(or $(SPEEDUP),max)

test: install $(STAMP3)
	MAVSDK3_PYTHON=$(abspath $(PY3)) $(PY) -m pytest -q tests

bench: install
	$(PY) -m tests.bench

# The long fuzz run (issue 17): FRAMES frames (default 1,000,000) on each of the GCS, MAVSDK, TCP and
# plant ports and the X-Plane decoder; fails on a lost process, a traceback or an unacknowledged change.
fuzz: install
	$(PY) -m tests.fuzz --frames $(or $(FRAMES),1000000) --seed $(or $(SEED),0)

# Regenerate the golden recordings in tests/data/ (tests/golden.py); commit them with the change
# that made the old ones wrong.
record-golden: install
	$(PY) -m tests.golden record

# The stack for interactive clients (QGroundControl, MAVProxy, MAVSDK) in real time.
sitl: install
	$(PY) -m bridge up --vehicles $(or $(VEHICLES),rover) --speedup $(or $(SPEEDUP),1)

clean:
	rm -rf $(VENV) $(VENV3) var runs .pytest_cache

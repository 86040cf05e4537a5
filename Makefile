# vascmesh: `make gui` serves the browser application on a bundled example, `make demo` runs the
# headless pipeline on it, `make test` runs the suite.
# Both create .venv with the pinned packages of requirements.lock when it is missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv demo gui test test-fast bench openfoam chromium clean

venv: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c requirements.lock -e '.[test]'
	touch $(STAMP)

# Debian's OpenFOAM (v1912) for the checkMesh / simpleFoam validation tests.
openfoam:
	@command -v checkMesh >/dev/null 2>&1 || test -x /usr/bin/checkMesh || \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq openfoam >/dev/null)

# Debian's Chromium for the GUI's browser tests (Playwright drives it; never `playwright install`).
chromium:
	@command -v chromium >/dev/null 2>&1 || test -x /usr/bin/chromium || \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null)

demo: venv
	$(VENV)/bin/vascmesh demo --output demo-output

# The GUI on the bundled example, served on 127.0.0.1 only (open the printed URL); the
# working folder (imports, exports, uploads, autosaved session) is demo-output/gui.
GUI_PORT ?= 8080
gui: venv
	$(VENV)/bin/vascmesh gui examples/ideal_bifurcation.txt --workdir demo-output/gui --host 127.0.0.1 --port $(GUI_PORT)

test: venv openfoam chromium
	$(PY) -m pytest -q

test-fast: venv
	$(PY) -m pytest -q -m "not openfoam and not slow"

bench: venv
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b; done

clean:
	rm -rf $(VENV) demo-output .pytest_cache

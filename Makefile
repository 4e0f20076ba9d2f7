# OmniSfM: `make run` opens the app on a sample project, `make test` runs every test.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SAMPLE ?= sample_projects/fisheye190_room
XVFB := $(shell command -v xvfb-run 2>/dev/null)
# The VTK tests include the 3D pane's framing test at the 1920x1080 screen of issue 19.
XVFB_SCREEN ?= 1920x1080x24

.PHONY: venv run test lint bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade --quiet pip==25.3
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: venv
	$(BIN)/omnisfm gui $(SAMPLE)

lint: venv
	$(BIN)/lint-imports

test: venv lint
	QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q -n 2 -m "not vtk and not serial" tests
ifneq ($(XVFB),)
	$(XVFB) -a -s "-screen 0 $(XVFB_SCREEN)" $(BIN)/python -m pytest -q -m "vtk and not serial" tests
	$(XVFB) -a -s "-screen 0 $(XVFB_SCREEN)" $(BIN)/python -m pytest -q -m serial tests
else
	@echo "xvfb-run not found: the VTK pane tests need it (.ci/run installs it)"; exit 1
endif

bench: venv
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache

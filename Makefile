# OmniSfM: `make run` opens the app on a sample project, `make test` runs every test.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SAMPLE ?= sample_projects/fisheye190_room
XVFB := $(shell command -v xvfb-run 2>/dev/null)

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
	$(XVFB) -a -s "-screen 0 1280x1024x24" $(BIN)/python -m pytest -q -m "vtk and not serial" tests
	$(XVFB) -a -s "-screen 0 1280x1024x24" $(BIN)/python -m pytest -q -m serial tests
else
	@echo "xvfb-run not found: the VTK pane tests need it (.ci/run installs it)"; exit 1
endif

bench: venv
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache

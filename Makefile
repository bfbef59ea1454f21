# Every target creates the virtual environment $(VENV) (default .venv) when missing and installs the project
# into it first. Python 3.10-3.12; the PyBullet cell (extra "sim") installs on 3.10 and 3.11 only, elsewhere its
# tests are skipped. Another interpreter beside the default one: make test PYTHON=python3.12 VENV=.venv312
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Test workers (pytest-xdist, one test file per worker at a time); make test TEST_WORKERS=0 runs in one process.
TEST_WORKERS ?= 2

.PHONY: demo test install clean bench

$(BIN)/python:
	@$(PYTHON) -c "" >/dev/null 2>&1 || { echo "cannot run $(PYTHON) (Python 3.10-3.12 needed; with pyenv, e.g. PYTHON=$$(pyenv root)/versions/3.12.1/bin/python3.12)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	@echo "installing robocell and its extras into $(VENV) (about two minutes on a fresh machine) ..."
	$(BIN)/python -m pip install --quiet -e ".[sim,test,kinematics,ros2,foxglove,peers]"
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/robocell demo --json out/demo.json

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

bench: $(STAMP)
	$(BIN)/robocell bench table1 --json out/table1.json --plots out/table1
	$(BIN)/robocell bench viapoints --json out/viapoints.json
	$(BIN)/robocell bench alignment --json out/alignment.json

clean:
	rm -rf $(VENV) out

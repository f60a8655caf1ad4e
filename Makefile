# Two entry points: `make demo` (the whole simulated calibration) and `make test`.
# Both create .venv in the repo root and install everything into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test study bench clean

$(STAMP): requirements.txt requirements-test.txt setup.py package.xml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt -r requirements-test.txt
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/orthocal demo

test: $(STAMP)
	$(BIN)/python -m pytest -q test

study: $(STAMP)
	$(BIN)/orthocal study --out study_out

bench: $(STAMP)
	$(BIN)/python scripts/benchmark.py

clean:
	rm -rf $(VENV) study_out

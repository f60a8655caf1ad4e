# Two entry points: `make demo` (the whole simulated calibration) and `make test` (the whole
# suite, what CI runs). `make check` is the developer's quick loop: the linter (ruff.toml) and
# the tests that start no ROS node and are not slow (pytest -m "not ros and not slow").
# Each creates .venv in the repo root and installs everything into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test check study bench clean

INTERFACES := requirements-interfaces.txt scripts/build_interfaces.py scripts/wheel_targets.cmake \
	$(wildcard vendor/tf2_msgs/* vendor/tf2_msgs/msg/*) \
	$(wildcard vendor/control_msgs/* vendor/control_msgs/msg/* vendor/control_msgs/action/*)

$(STAMP): requirements.txt requirements-test.txt setup.py package.xml $(INTERFACES)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt -r requirements-test.txt
	$(BIN)/python -m pip install --quiet --no-deps -e .
	$(BIN)/python -m pip install --quiet -r requirements-interfaces.txt
	$(BIN)/python scripts/build_interfaces.py
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/orthocal demo

test: $(STAMP)
	$(BIN)/python -m pytest -q --durations=25 test

check: $(STAMP)       # both run; either failing fails the target
	@status=0; \
	$(BIN)/ruff check . || status=1; \
	$(BIN)/python -m pytest -q -m "not ros and not slow" test || status=1; \
	exit $$status

study: $(STAMP)
	$(BIN)/orthocal study --out study_out

bench: $(STAMP)
	$(BIN)/python scripts/benchmark.py

clean:
	rm -rf $(VENV) study_out

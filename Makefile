# Every target builds its own virtual environment on first use (.venv), so a
# fresh clone needs only Python >= 3.11 and make.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: all sitl compare bench test test-fast clean

all: sitl

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[sim,test]'
	touch $(STAMP)

## sitl: a SITL dry run over the real wire (simulated PX4 on UDP, emulated servo bus on a pty)
sitl: $(STAMP)
	$(VENV)/bin/companion sitl

## compare: the paper's experiment in the lockstep simulator
compare: $(STAMP)
	$(VENV)/bin/companion compare --out out/compare

## bench: control-step, plant, lockstep, loop, replay and full-stack benchmarks (~15 min)
bench: $(STAMP)
	$(PY) bench/bench_control_step.py
	$(PY) bench/bench_plant.py
	$(PY) bench/bench_lockstep.py
	$(PY) bench/bench_loop.py
	$(PY) bench/bench_replay.py
	$(PY) bench/bench_fullstack.py

## test: run the whole test suite
test: $(STAMP)
	$(PY) -m pytest -q

## test-fast: the pure core, config, record, replay and output tests (no SITL, no closed-loop runs; ~1.5 min)
FAST_TESTS := control dynamics kinematics lamda trajectory frames servo_units states metrics \
              config record replay imports output
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(FAST_TESTS:%=tests/test_%.py)

clean:
	rm -rf $(VENV) build *.egg-info

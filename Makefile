# Every target bootstraps .venv when it is missing or older than pyproject.toml.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv check test lint demo bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	# Compile the planner's numba loops into __pycache__ now, not in a flight or a test.
	$(BIN)/python -c 'from companion.core import kernels; kernels.warm_up()'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy companion/core companion/wire companion/transport.py companion/log.py
	$(BIN)/mypy --follow-imports=silent companion/flight.py companion/onboard.py companion/pilot.py \
		companion/app.py companion/backends companion/sources companion/doctor.py companion/cli.py

# The fast tier: lint, types, and the unit and wire tests (no sockets, no subprocesses:
# tests/conftest.py refuses them there), without the slow batch-equivalence tests (make test
# runs them). Under a minute; run it before every commit.
check: lint
	$(BIN)/python -m pytest -q -m 'not slow' tests/unit tests/wire

# Everything CI runs: the fast tier plus the integration tests (loopback sockets,
# processes, MAVSDK, mavutil and MAVProxy against the mock).
test: lint
	$(BIN)/python -m pytest -q

# 4x sim speed; the companions' timers are wall-clock, so PX4's offboard-loss timeout (1 s of
# sim = 0.25 s of wall at 4x) is raised to 2 s: a loaded host can stall a process that long.
demo: $(STAMP)
	$(BIN)/python -m tools.fleet missions/default.toml --out out/demo --speed 4 \
		--param COM_OF_LOSS_T=2 --timeout 110

bench: $(STAMP)
	$(BIN)/python -m tools.bench

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache

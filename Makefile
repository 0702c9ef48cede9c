# Every target bootstraps .venv when it is missing or older than pyproject.toml.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv check test lint demo bench soak faults fuzz clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	# Compile the numba loops (the planner's, the disc fit's) into __pycache__ now, not in a
	# flight or a test.
	$(BIN)/python -c 'from companion.core import kernels; kernels.warm_up(); \
		from companion.sources import obstacles; obstacles.warm_up()'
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

# Not in make test: an hour of wall time (SOAK_S) of the default fleet at 4x against one
# sim-vehicle, the mission repeated; RSS, open files, log growth and replays (tools.soak).
# For an idle machine. COM_OF_LOSS_T=2 as in make demo.
SOAK_S ?= 3600
soak: $(STAMP)
	$(BIN)/python -m tools.soak missions/default.toml --out out/soak --duration-s $(SOAK_S) \
		--speed 4 --param COM_OF_LOSS_T=2

# Not in make test: the whole fault matrix at sim speed 1 (about 65 min on 2 idle cores),
# and the 1,000,000-frame / 100,000-datagram fuzz of the companion (a few CPU minutes).
faults: $(STAMP)
	$(BIN)/python -m tools.faults missions/default.toml --out out/faults

fuzz: $(STAMP)
	mkdir -p out
	$(BIN)/python -m tools.fuzz_companion --kinds garbage,mutated,foreign --json out/fuzz.json

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache

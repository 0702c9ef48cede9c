"""firewatch's tests, in tiers: `unit/` (pure) and `wire/` (in-memory MAVLink pairs) run in
`make check` with no socket and no subprocess (tests/conftest.py enforces it);
`integration/` adds real loopback sockets, processes and third-party clients (`make test`)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"

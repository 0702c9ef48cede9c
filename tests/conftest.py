"""Fixtures for every tier, and the rule of the fast tier: no sockets, no subprocesses.

A test under `tests/unit/` or `tests/wire/` that binds or connects a socket or starts a
process fails at once with a message saying so: those belong in `tests/integration/`. The
event loop's own self-pipe (a socketpair, never bound) is unaffected.
"""

from __future__ import annotations

import multiprocessing
import os
import socket
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

from companion.mission import Mission, load
from tests import MISSIONS, ROOT

FAST_TIERS = (ROOT / "tests" / "unit", ROOT / "tests" / "wire")


def _refuse(what: str) -> Callable[..., object]:
    def refuse(*_args: object, **_kwargs: object) -> object:
        raise AssertionError(f"{what} in the fast tier (unit/wire): move the test to "
                             "tests/integration/")
    return refuse


@pytest.fixture(autouse=True)
def _fast_tier_has_no_io(request: pytest.FixtureRequest,
                         monkeypatch: pytest.MonkeyPatch) -> None:
    path = Path(str(request.node.path)).resolve()
    if any(path.is_relative_to(tier) for tier in FAST_TIERS):
        for name in ("bind", "connect", "connect_ex", "sendto"):
            monkeypatch.setattr(socket.socket, name, _refuse(f"socket.{name}"))
        monkeypatch.setattr(subprocess.Popen, "__init__", _refuse("a subprocess"))
        for name in ("system", "posix_spawn", "posix_spawnp", "fork"):
            monkeypatch.setattr(os, name, _refuse(f"os.{name}"))
        monkeypatch.setattr(multiprocessing.Process, "start", _refuse("a process"))


@pytest.fixture
def missions_dir() -> Path:
    """The repository's missions/ folder, whatever the working directory."""
    return MISSIONS


@pytest.fixture
def load_mission() -> Callable[[str], Mission]:
    """`load_mission("fig2")`: a shipped mission by name."""
    return lambda name: load(MISSIONS / f"{name}.toml")

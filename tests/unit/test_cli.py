"""The installed ``companion`` console script: ``check`` exit codes and output; ``run`` args."""

from __future__ import annotations

import subprocess
import sys
import types
from pathlib import Path

import pytest

from companion import cli

SCRIPT = Path(sys.executable).with_name("companion")

GOOD = """\
[mission]
name = "cli"

[fire]
polygon = [[10.0, 0.0], [10.0, 10.0], [20.0, 10.0], [20.0, 0.0]]

[obstacles]
points = [[5.0, 5.0]]

[[drones]]
id = "a"
start = [0.0, 0.0]
"""


def companion(*args: str) -> subprocess.CompletedProcess[str]:
    assert SCRIPT.exists(), f"console script not installed next to {sys.executable}"
    return subprocess.run(
        [str(SCRIPT), *args], capture_output=True, text=True, timeout=60, check=False
    )


def test_run_parses_its_arguments_and_calls_the_app(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []
    fake = types.ModuleType("companion.app")

    class RunConfig:
        def __init__(self, **kwargs: object) -> None:
            self.__dict__.update(kwargs)

    class Companion:
        def __init__(self, cfg: RunConfig) -> None:
            seen.append(cfg)

        async def run(self) -> int:
            return 7

    fake.RunConfig = RunConfig  # type: ignore[attr-defined]
    fake.Companion = Companion  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "companion.app", fake)
    mission = str(Path(__file__).resolve().parents[2] / "missions" / "small.toml")
    code = cli.main(["run", mission, "--drone", "a", "--connect", "tcp:127.0.0.1:5760",
                     "--backend", "mavsdk", "--perception", "udpin:0.0.0.0:15540",
                     "--log", "logs/run1"])
    assert code == 7  # the app's exit code is the process's
    (cfg,) = seen
    assert cfg.mission.name == "small"
    assert cfg.drone_id == "a"
    assert cfg.connect == "tcp:127.0.0.1:5760"
    assert cfg.backend == "mavsdk"
    assert cfg.perception_url == "udpin:0.0.0.0:15540"
    assert cfg.log_dir == Path("logs/run1")


def test_run_defaults_and_backend_choices() -> None:
    parser = cli.build_parser()
    args = parser.parse_args(["run", "m.toml", "--drone", "a", "--connect", "udpin:0.0.0.0:14540"])
    assert (args.backend, args.perception, args.log) == ("pymavlink", None, None)
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["run", "m.toml", "--drone", "a", "--connect", "x", "--backend", "dji"])
    assert info.value.code == 2

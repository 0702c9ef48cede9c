"""The installed ``companion`` console script: ``check`` exit codes and output; ``run`` args."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from companion.mission import load
from tests.unit.test_cli import GOOD

SCRIPT = Path(sys.executable).with_name("companion")



def companion(*args: str) -> subprocess.CompletedProcess[str]:
    assert SCRIPT.exists(), f"console script not installed next to {sys.executable}"
    return subprocess.run(
        [str(SCRIPT), *args], capture_output=True, text=True, timeout=60, check=False
    )


def test_check_good_file_prints_one_line_summary(tmp_path: Path) -> None:
    path = tmp_path / "good.toml"
    path.write_text(GOOD, encoding="utf-8")
    proc = companion("check", str(path))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1
    # The line is the mission's own summary.
    assert lines[0] == load(path).summary()
    assert lines[0].startswith("cli: ")
    assert proc.stderr == ""


def test_check_bad_file_prints_the_error_and_exits_2(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    text = GOOD.replace('start = [0.0, 0.0]', 'start = [0.0, 0.0]\nspeed = 3')
    path.write_text(text, encoding="utf-8")
    line = text.splitlines().index("speed = 3") + 1
    proc = companion("check", str(path))
    assert proc.returncode == 2
    assert proc.stdout == ""
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"{path}:{line}: drones[0].speed: unknown key")
    assert "Traceback" not in proc.stderr


def test_check_syntax_error_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "syntax.toml"
    text = GOOD.replace('name = "cli"', 'name = "cli')
    path.write_text(text, encoding="utf-8")
    proc = companion("check", str(path))
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"{path}:2: ")
    missing = tmp_path / "missing.toml"
    proc = companion("check", str(missing))
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"{missing}: ")
    assert "Traceback" not in proc.stderr


def test_usage_errors_exit_2() -> None:
    assert companion().returncode == 2  # a subcommand is required
    assert companion("check").returncode == 2  # MISSION is required
    proc = companion("run", "m.toml", "--connect", "udpin:0.0.0.0:14540")
    assert proc.returncode == 2
    assert "--drone" in proc.stderr


def test_run_with_a_bad_signing_key_file_says_so_and_exits_2(tmp_path: Path) -> None:
    mission = tmp_path / "good.toml"
    mission.write_text(GOOD)
    key = tmp_path / "wrong.key"
    key.write_text("0123")  # two bytes of hex, not 32
    proc = subprocess.run(
        [str(SCRIPT), "run", str(mission), "--drone", "a", "--connect", "udpin:127.0.0.1:0",
         "--signing-key", str(key)],
        capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2
    assert str(key) in proc.stderr
    assert "Traceback" not in proc.stderr


def test_run_on_a_port_in_use_says_which_and_exits_1(tmp_path: Path) -> None:
    import json
    import socket

    mission = tmp_path / "good.toml"
    mission.write_text(GOOD)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        proc = subprocess.run(
            [str(SCRIPT), "run", str(mission), "--drone", "a",
             "--connect", f"udpin:127.0.0.1:{port}", "--log", str(tmp_path / "log")],
            capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 1
    assert f"cannot open udpin:127.0.0.1:{port}" in proc.stderr
    assert "Traceback" not in proc.stderr
    records = [json.loads(x) for x in (tmp_path / "log" / "decisions.jsonl").read_text().split("\n")
               if x]
    assert records[-1]["record"] == "end"
    assert "cannot open" in records[-1]["reason"]


def test_sigterm_while_waiting_for_the_vehicle_ends_cleanly(tmp_path: Path) -> None:
    import json
    import signal
    import time

    from tools._ports import free_block

    mission = tmp_path / "good.toml"
    mission.write_text(GOOD)
    port = free_block(1)  # nobody there: bring-up waits for a vehicle
    proc = subprocess.Popen(
        [str(SCRIPT), "run", str(mission), "--drone", "a", "--connect",
         f"udpin:127.0.0.1:{port}", "--log", str(tmp_path / "log")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log = tmp_path / "log" / "companion.log"
        deadline = time.monotonic() + 30.0
        while not (log.exists() and "connecting" in log.read_text()):
            assert time.monotonic() < deadline, "the companion never started"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 5  # EXIT_SIGNAL
    assert "Traceback" not in err
    records = [json.loads(x) for x in (tmp_path / "log" / "decisions.jsonl").read_text().split("\n")
               if x]
    assert records[-1]["record"] == "end"
    assert "bring-up" in records[-1]["reason"]

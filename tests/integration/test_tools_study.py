"""tools.study on real Dask clusters: the same CSV byte for byte with 1, 2 and 4 worker
processes and other chunkings, as in this process; the command line on a scheduler address.
Every cluster is ended whatever happens (``dask_client`` and ``LocalCluster`` are context
managers); timeouts are generous for a loaded machine."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests import MISSIONS, ROOT
from tools import study

pytestmark = pytest.mark.integration

STUDY = f"""\
[study]
name = "workers"
mission = "{MISSIONS / 'fig2.toml'}"
levels = [0, 60]
reps = 2
episodes = 8

[grid]
obstacles.collision_radius_m = [0.5, 1.0]
planner.case = ["I", "II"]
"""


@pytest.fixture
def small_study(tmp_path: Path) -> Path:
    path = tmp_path / "workers.toml"
    path.write_text(STUDY, encoding="utf-8")
    return path


def _csv(s: study.Study, client: object, chunk: int, path: Path) -> bytes:
    result = study.run_study(s, client, progress=False, chunk=chunk)  # type: ignore[arg-type]
    study.write_csv(result, path)
    return path.read_bytes()


def test_the_same_csv_with_1_2_and_4_workers(small_study: Path, tmp_path: Path) -> None:
    s = study.load(small_study)
    reference = _csv(s, None, 1000, tmp_path / "here.csv")  # in this process, one task a cell
    assert reference.count(b"\n") == 1 + 4 * 2 * 2  # cells x levels x drones
    for workers, chunk in ((1, 5), (2, 3), (4, 7)):
        with study.dask_client(None, workers) as client:
            assert client is not None
            client.wait_for_workers(workers, timeout=120)
            assert len(client.scheduler_info()["workers"]) == workers
            got = _csv(s, client, chunk, tmp_path / f"w{workers}.csv")
        assert got == reference, f"{workers} workers, chunk {chunk}"


def test_the_command_runs_on_a_scheduler_address(small_study: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    out = tmp_path / "out"
    here = tmp_path / "here"
    assert study.main([str(small_study), "--out", str(here), "--workers", "0", "--quiet"]) == 0
    # A scheduler and two workers of this process's, on loopback; the command connects to it.
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://",
                      host="127.0.0.1",
                      dashboard_address=None, scheduler_kwargs={"dashboard_address":
                                                                "127.0.0.1:0"}) as cluster:
        proc = subprocess.run(
            [sys.executable, "-m", "tools.study", str(small_study), "--out", str(out),
             "--scheduler", cluster.scheduler_address, "--chunk", "6", "--quiet"],
            cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    assert cluster.scheduler_address in proc.stdout
    assert (out / "study.csv").read_bytes() == (here / "study.csv").read_bytes()
    assert (out / "study.png").stat().st_size > 0


def test_an_unreachable_scheduler_is_one_line(small_study: Path, tmp_path: Path) -> None:
    import socket

    from tools._ports import free_block

    port = free_block(1, socket.SOCK_STREAM)  # free: nothing listens there
    proc = subprocess.run(
        [sys.executable, "-m", "tools.study", str(small_study), "--out", str(tmp_path / "o"),
         "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout-s", "2", "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith(f"study: tcp://127.0.0.1:{port}: "), proc.stderr
    assert not (tmp_path / "o").exists()

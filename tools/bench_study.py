"""Benchmark (not a test): a study on a local Dask cluster of 2 workers against 1 worker.

    python -m tools.bench_study [--study studies/fig5.toml] [--workers 1,2] [--chunk 1000]

Each cluster is started and warmed (its workers have imported the engine and run one small
task) before the clock starts, so the figures are the study's own: wall time, the workers'
CPU time (user + system, from each worker's getrusage), the speed-up of each cluster over
the first, and whether every cluster wrote the same CSV byte for byte. On a shared machine
the wall times and the speed-up depend on the others' load; the CPU times much less: a
CPU-time ratio near 1 means the cluster added little work of its own, and the first
cluster's CPU time over the busiest worker's estimates the speed-up with a core per worker.
``python -m tools.bench`` prints these rows too (``run()``).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tools import study
from tools._runtime import tune_allocator

Row = tuple[str, float | str, str]
STUDY = "studies/fig5.toml"


def _cpu_s() -> float:
    """This process's user + system CPU seconds (runs in each worker)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _warm(client: object, s: study.Study) -> None:
    """Every worker imports the engine and runs a few episodes before timing starts."""
    import distributed

    assert isinstance(client, distributed.Client)
    cell = study.cells(s)[0]
    ids = np.arange(2, dtype=np.int64)
    workers = list(client.scheduler_info()["workers"])
    futures = [client.submit(study.run_batch, cell.mission, ids, np.zeros(2), s.case, s.variant,
                             s.collision_check, workers=[w], pure=False) for w in workers]
    client.gather(futures)


def measure(s: study.Study, workers: int, chunk: int | None
            ) -> tuple[float, float, float, bytes]:
    """(wall s, workers' CPU s, the busiest worker's CPU s, CSV bytes) of ``s`` on a fresh
    local cluster."""
    with study.dask_client(None, workers) as client:
        assert client is not None
        client.wait_for_workers(workers, timeout=300)
        _warm(client, s)
        before = client.run(_cpu_s)
        t0 = time.perf_counter()
        result = study.run_study(s, client, progress=False, chunk=chunk)
        wall = time.perf_counter() - t0
        after = client.run(_cpu_s)
    per_worker = [after[w] - before[w] for w in after if w in before]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "study.csv"
        study.write_csv(result, path)
        return wall, sum(per_worker), max(per_worker), path.read_bytes()


def run(study_path: str = STUDY, worker_counts: Sequence[int] = (1, 2),
        chunk: int | None = 1000) -> list[Row]:
    tune_allocator()
    s = study.load(study_path)
    name = Path(study_path).stem
    rows: list[Row] = []
    first: tuple[float, float, float, bytes] | None = None
    same = True
    for n in worker_counts:
        wall, cpu, busiest, text = measure(s, n, chunk)
        rows.append((f"study {name}, local cluster of {n} worker(s), wall", wall, "s"))
        rows.append((f"study {name}, local cluster of {n} worker(s), workers' CPU", cpu, "s"))
        if first is None:
            first = (wall, cpu, busiest, text)
            continue
        k = worker_counts[0]
        rows.append((f"study {name}, {n} workers: speed-up over {k} (wall)", first[0] / wall,
                     "x"))
        # What the wall-time speed-up would be with a core per worker: the first cluster's
        # CPU time over the busiest worker's here (load imbalance and overheads included).
        rows.append((f"study {name}, {n} workers: speed-up over {k} (CPU-bound estimate: "
                     f"{k}'s CPU / busiest worker's)", first[1] / busiest, "x"))
        rows.append((f"study {name}, {n} workers: CPU time / {k}'s", cpu / first[1], "x"))
        same &= text == first[3]
    rows.append((f"study {name}: the same CSV on every cluster", "yes" if same else "NO", ""))
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    from tools.bench import print_table

    p = argparse.ArgumentParser(prog="python -m tools.bench_study",
                                description=__doc__.split("\n")[0])
    p.add_argument("--study", default=STUDY, help="study file")
    p.add_argument("--workers", default="1,2", help="worker counts to compare, e.g. 1,2")
    p.add_argument("--chunk", type=int, default=1000, help="episodes per task")
    args = p.parse_args(argv)
    counts = [int(w) for w in args.workers.split(",") if w.strip()]
    print_table(run(args.study, counts, args.chunk))
    return 0


# Run as ``tools.bench_study`` (not ``__main__``): tasks pickle by reference to its modules.
if __name__ == "__main__":
    from tools.bench_study import main as _main

    raise SystemExit(_main())

"""The mission log: one folder per drone and run.

    vehicle.tlog       every MAVLink frame, both directions, each preceded by its receive or
                       send time as an 8-byte big-endian count of microseconds since the UNIX
                       epoch (the tlog framing read by pymavlink's mavlogdump and MAVProxy)
    perception.jsonl   every observation as received, with its receive time
    decisions.jsonl    every decision with its inputs' time, phase, Q, p0, action, target

A folder that already holds a run's files gets the new run's; the earlier run's move into
``earlier-N/`` first (`set_aside_earlier_run`), so that runs never mix and none is lost. The
new run's start record names that folder (``earlier_run``, relative to the log folder), so a
companion restarted in flight continues the mission log: `run_chain` lists the runs, the
first first.

`MissionLog` is a context manager; `close()` runs on every exit path of the `with` block (it
flushes everything), and is idempotent. By default every record is flushed to the OS as it is
written (a crash or SIGKILL loses nothing already written). With ``flush_interval_s`` > 0 the
records are written in batches: the files are flushed when a record finds the oldest unflushed
one at least that old, and the owner is told (``on_pending(due_s)``, once per batch) when the
batch falls due, so that it flushes it then even if no record follows (`flush_due`); a SIGKILL
loses at most the records since the last flush (``flush_interval_s`` and the time to the
next record, or to the owner's timer: companion.app sets it one interval past due), and a
write costs no system call.
JSON lines are written by Python's `json` with NaN and Infinity allowed (invalid
observations are logged as received). The records themselves are described in
docs/mission-log.md.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import struct
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, is_dataclass
from enum import Enum
from pathlib import Path
from types import TracebackType
from typing import IO, Any

TLOG_NAME = "vehicle.tlog"
PERCEPTION_NAME = "perception.jsonl"
DECISIONS_NAME = "decisions.jsonl"
PROCESS_LOG_NAME = "companion.log"
#: The files of one run; a new run in the same directory moves an earlier run's aside.
RUN_FILES = (TLOG_NAME, PERCEPTION_NAME, DECISIONS_NAME, PROCESS_LOG_NAME)

#: The decisions-log event kinds that count as a failsafe: each time the companion stopped
#: flying the plan (a hold on stale or invalid perception or a link down, the link lost,
#: control taken by someone else). tools.fleet and tools.replay count the same ones.
FAILSAFE_EVENT_KINDS = frozenset({"hold", "link_lost", "released"})

_TIMESTAMP = struct.Struct(">Q")


def _jsonable(value: Any) -> Any:
    if is_dataclass(value) and not isinstance(value, type):
        return asdict(value)
    if isinstance(value, Enum):
        return value.name
    if isinstance(value, bytes | bytearray):
        return value.hex()
    if isinstance(value, Path):
        return str(value)
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars
    if callable(tolist):
        return tolist()
    raise TypeError(f"cannot log a {type(value).__name__}")


def set_aside_earlier_run(directory: Path) -> Path | None:
    """Move an earlier run's files out of ``directory`` into ``earlier-N/`` (the first free N)
    and return that folder, or None when there was none: a new run never appends to an old
    one (a replay would see two flights as one), and nothing already logged is lost."""
    present = [directory / name for name in RUN_FILES if (directory / name).exists()]
    if not present:
        return None
    n = 1
    while (directory / f"earlier-{n}").exists():
        n += 1
    dest = directory / f"earlier-{n}"
    dest.mkdir()
    for path in present:
        path.rename(dest / path.name)
    return dest


def run_chain(directory: str | Path) -> list[Path]:
    """The runs a log folder continues, oldest first, ending with the folder's own: each
    start record's ``earlier_run`` names the one before (a missing or unnamed link ends the
    chain; a loop is cut)."""
    root = Path(directory)
    chain: list[Path] = []
    current: Path | None = root
    while current is not None and current not in chain:
        chain.append(current)
        starts = [r for r in read_jsonl(current / DECISIONS_NAME, skip_bad=True,
                                        missing_ok=True) if r.get("record") == "start"]
        earlier = starts[0].get("earlier_run") if starts else None
        current = root / earlier if isinstance(earlier, str) and earlier else None
        if current is not None and not current.is_dir():
            current = None
    return chain[::-1]


#: The files' buffers when records are batched: a batch of 0.2 s at a few hundred frames a
#: second fits, so a write never reaches the OS between two flushes.
_BATCH_BUFFER_BYTES = 1 << 16


class MissionLog:
    def __init__(
        self,
        directory: str | Path,
        *,
        flush_interval_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        on_pending: Callable[[float], None] | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.earlier_run = set_aside_earlier_run(self.directory)
        self.flush_interval_s = flush_interval_s
        self._clock = clock
        self._on_pending = on_pending
        #: When the oldest unflushed record is due out (None: nothing unflushed).
        self._due_s: float | None = None
        buffering = _BATCH_BUFFER_BYTES if flush_interval_s > 0 else -1
        self._tlog: IO[bytes] | None = open(  # noqa: SIM115
            self.directory / TLOG_NAME, "ab", buffering=buffering)
        self._perception: IO[str] | None = open(  # noqa: SIM115
            self.directory / PERCEPTION_NAME, "a", encoding="utf-8", buffering=buffering)
        self._decisions: IO[str] | None = open(  # noqa: SIM115
            self.directory / DECISIONS_NAME, "a", encoding="utf-8", buffering=buffering)
        self.frames_logged = 0
        self.flushes = 0

    @property
    def closed(self) -> bool:
        return self._tlog is None

    def __enter__(self) -> MissionLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def frame(self, frame: bytes | bytearray, unix_time_s: float | None = None) -> None:
        """One MAVLink frame, sent or received, as the wire carried it."""
        f = self._tlog
        if f is None:
            return
        t = time.time() if unix_time_s is None else unix_time_s
        f.write(_TIMESTAMP.pack(max(0, round(t * 1e6))))
        f.write(frame)
        self.frames_logged += 1
        self._written()

    def perception(self, record: Mapping[str, Any], receive_time_s: float) -> None:
        self._line(self._perception, {"receive_time_s": receive_time_s, **record})

    def datagram(self, raw: bytes, document: Any, receive_time_s: float,
                 rejected: tuple[str, str] | None = None) -> None:
        """One perception datagram as received: its parsed document (else its raw text),
        and why it was rejected ((reason, detail)) when it was."""
        f = self._perception
        if (f is not None and rejected is None and isinstance(document, dict)
                and b"\n" not in raw and b"\r" not in raw):
            # The JSON object as received is the document: its text goes in as it is, one
            # line (a record reads back as the same document), rather than encoded again.
            f.write('{"receive_time_s": ' + repr(float(receive_time_s)) + ', "datagram": '
                    + raw.decode("utf-8") + ', "accepted": true}\n')
            self._written()
            return
        rec: dict[str, Any] = ({"datagram": document} if document is not None
                               else {"raw": raw.decode("utf-8", "replace")})
        if rejected is None:
            rec["accepted"] = True
        else:
            rec.update(accepted=False, reason=rejected[0], detail=rejected[1])
        self.perception(rec, receive_time_s)

    def decision(self, record: Mapping[str, Any]) -> None:
        self._line(self._decisions, dict(record))

    def _line(self, f: IO[str] | None, record: dict[str, Any]) -> None:
        if f is None:
            return
        f.write(json.dumps(record, default=_jsonable, allow_nan=True) + "\n")
        self._written()

    def _written(self) -> None:
        """A record went into a file's buffer: flush now, or once its batch is due."""
        if self.flush_interval_s <= 0:
            self.flush()
            return
        now = self._clock()
        due = self._due_s
        if due is None:
            self._due_s = due = now + self.flush_interval_s
            if self._on_pending is not None:
                self._on_pending(due)
        if now >= due:
            self.flush()

    def next_flush_s(self) -> float | None:
        """When the unflushed records are due out; None when everything is flushed."""
        return self._due_s

    def flush_due(self) -> None:
        """Flush if the oldest unflushed record is due (the owner's timer calls this)."""
        if self._due_s is not None and self._clock() >= self._due_s:
            self.flush()

    def flush(self) -> None:
        self._due_s = None
        self.flushes += 1
        for f in (self._tlog, self._perception, self._decisions):
            if f is not None:
                f.flush()

    def close(self) -> None:
        files = (self._tlog, self._perception, self._decisions)
        self._tlog = self._perception = self._decisions = None
        self._due_s = None
        for f in files:
            if f is not None:
                f.close()


@contextlib.contextmanager
def process_log(logger: logging.Logger, path: Path) -> Iterator[None]:
    """companion.log: one drone's process log, every level, closed on every exit path."""
    logger.setLevel(logging.DEBUG)
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setLevel(logging.DEBUG)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logger.addHandler(handler)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        handler.close()


def mission_identity(path: str | Path) -> dict[str, str]:
    """Where a mission file is (absolute: a replay may run from elsewhere) and its SHA-256,
    for the start record, so that a replay knows when the file has changed since the flight."""
    p = Path(path)
    if not p.is_file():
        return {"mission_path": str(path)}
    return {"mission_path": str(p.resolve()),
            "mission_sha256": hashlib.sha256(p.read_bytes()).hexdigest()}


class LogError(ValueError):
    """A log that cannot be read back: the message names the file (and the line at fault)."""


def read_jsonl(
    path: str | Path, *, skip_bad: bool = False, missing_ok: bool = False
) -> list[dict[str, Any]]:
    """Read back a JSON-lines log (NaN/Infinity accepted as written).

    A missing file is a LogError, or no records with ``missing_ok`` (a log a process had not
    begun yet). A line that is not a JSON object raises LogError naming the file, the line and
    whether it is a cut last line (a process killed mid-write) or corruption; with
    ``skip_bad`` such lines are skipped instead (for tools that draw or summarise what is
    there).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        if missing_ok:
            return []
        raise LogError(f"{path}: missing") from None
    except UnicodeDecodeError as exc:
        raise LogError(f"{path}: not UTF-8 text at byte {exc.start}") from None
    lines = text.split("\n")
    out: list[dict[str, Any]] = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            if skip_bad:
                continue
            cut = n == len(lines) and not text.endswith("\n")
            what = "truncated last line" if cut else "corrupt line"
            raise LogError(f"{path}:{n}: {what} ({exc.msg})") from None
        if not isinstance(rec, dict):
            if skip_bad:
                continue
            raise LogError(f"{path}:{n}: not a JSON object")
        out.append(rec)
    return out

"""The mission log: tlog framing readable by pymavlink's mavlogdump, JSON lines, exit paths."""

from __future__ import annotations

import json
import math
import struct
from enum import IntEnum
from pathlib import Path

import pytest

from companion.log import MissionLog, read_jsonl, run_chain
from companion.wire.codec import Codec, dialect


class Action(IntEnum):
    NORTH = 1


def write_flight(directory: Path) -> list[bytes]:
    vehicle, companion = Codec(1, 1), Codec(1, 191)
    frames = [
        vehicle.encode(dialect.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3)),
        companion.encode(dialect.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)),
        vehicle.encode(dialect.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -10.0,
                                                                  0, 0, 0)),
        companion.encode(dialect.MAVLink_set_position_target_local_ned_message(
            5, 1, 1, 1, 3576, 3.0, 4.0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0)),
    ]
    with MissionLog(directory) as log:
        for i, frame in enumerate(frames):
            log.frame(frame, unix_time_s=1_800_000_000.0 + i * 0.25)
        log.perception({"drone_id": 1, "front": [[0.0, 1.0]], "bad": math.nan}, 1.8e9)
        log.decision({"step": 0, "action": Action.NORTH, "q": (0.1, 0.2), "target": [3.0, 4.0]})
    return frames


def test_tlog_framing_is_timestamp_then_frame(tmp_path: Path) -> None:
    frames = write_flight(tmp_path)
    data = (tmp_path / "vehicle.tlog").read_bytes()
    pos = 0
    for i, frame in enumerate(frames):
        (stamp_us,) = struct.unpack(">Q", data[pos : pos + 8])
        assert stamp_us == 1_800_000_000_000_000 + i * 250_000
        assert data[pos + 8 : pos + 8 + len(frame)] == frame
        pos += 8 + len(frame)
    assert pos == len(data)


def test_jsonl_records(tmp_path: Path) -> None:
    write_flight(tmp_path)
    [obs] = read_jsonl(tmp_path / "perception.jsonl")
    assert obs["receive_time_s"] == 1.8e9
    assert obs["front"] == [[0.0, 1.0]]
    assert math.isnan(obs["bad"])
    [decision] = read_jsonl(tmp_path / "decisions.jsonl")
    assert decision == {"step": 0, "action": 1, "q": [0.1, 0.2], "target": [3.0, 4.0]}


def test_records_survive_an_exception_and_close_is_idempotent(tmp_path: Path) -> None:
    log = MissionLog(tmp_path)

    def fly() -> None:
        with log:
            log.decision({"step": 1})
            log.frame(Codec(1, 1).encode(dialect.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)))
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        fly()
    assert log.closed
    log.close()
    log.decision({"step": 2})  # after close: dropped, no error
    assert read_jsonl(tmp_path / "decisions.jsonl") == [{"step": 1}]
    assert (tmp_path / "vehicle.tlog").stat().st_size == 8 + 21


def test_each_record_is_flushed_before_close(tmp_path: Path) -> None:
    with MissionLog(tmp_path) as log:
        log.decision({"step": 7})
        # another reader sees it at once: a crash here would not lose it
        assert read_jsonl(tmp_path / "decisions.jsonl") == [{"step": 7}]
        log.frame(b"\xfd" * 12, unix_time_s=1.0)
        assert (tmp_path / "vehicle.tlog").stat().st_size == 20


def test_unloggable_value_is_an_error(tmp_path: Path) -> None:
    with MissionLog(tmp_path) as log, pytest.raises(TypeError, match="cannot log"):
        log.decision({"x": object()})


def test_read_jsonl_names_a_cut_line_or_skips_it(tmp_path):
    from companion.log import read_jsonl

    path = tmp_path / "x.jsonl"
    path.write_text('{"a": 1}\n{"b": 2}\n{"c": ')
    with pytest.raises(ValueError, match=r"x.jsonl:3: truncated last line"):
        read_jsonl(path)
    assert read_jsonl(path, skip_bad=True) == [{"a": 1}, {"b": 2}]
    path.write_text('{"a": 1}\nnot json\n{"b": 2}\n')
    with pytest.raises(ValueError, match=r"x.jsonl:2: corrupt line"):
        read_jsonl(path)
    path.write_text('[1, 2]\n')
    with pytest.raises(ValueError, match="not a JSON object"):
        read_jsonl(path)


def test_read_jsonl_names_a_missing_log_unless_told_it_may_be(tmp_path: Path) -> None:
    from companion.log import LogError, read_jsonl

    with pytest.raises(LogError, match=r"nothing.jsonl: missing"):
        read_jsonl(tmp_path / "nothing.jsonl")
    assert read_jsonl(tmp_path / "nothing.jsonl", missing_ok=True) == []
    (tmp_path / "bytes.jsonl").write_bytes(b'{"a": 1}\n\xff\n')
    with pytest.raises(LogError, match=r"bytes.jsonl: not UTF-8"):
        read_jsonl(tmp_path / "bytes.jsonl")


def test_a_second_run_in_the_same_folder_sets_the_first_aside(tmp_path: Path) -> None:
    for run in ("first", "second", "third"):
        with MissionLog(tmp_path) as log:
            log.decision({"record": "decision", "run": run})
            log.perception({"run": run}, 1.0)
        (tmp_path / "companion.log").write_text(f"{run}\n")  # as the app's process log
    assert [r["run"] for r in read_jsonl(tmp_path / "decisions.jsonl")] == ["third"]
    assert [r["run"] for r in read_jsonl(tmp_path / "earlier-1" / "decisions.jsonl")] == ["first"]
    assert [r["run"] for r in read_jsonl(tmp_path / "earlier-2" / "perception.jsonl")] == [
        "second"]
    assert (tmp_path / "earlier-2" / "companion.log").read_text() == "second\n"
    assert (tmp_path / "earlier-1" / "vehicle.tlog").exists()


def test_a_datagram_is_logged_as_parsed_or_raw_with_its_rejection(tmp_path: Path) -> None:
    with MissionLog(tmp_path) as log:
        log.datagram(b'{"seq": 1}', {"seq": 1}, 2.0)
        log.datagram(b"\xff{garbage", None, 2.5, ("json", "not JSON"))
    good, bad = read_jsonl(tmp_path / "perception.jsonl")
    assert good == {"receive_time_s": 2.0, "datagram": {"seq": 1}, "accepted": True}
    assert bad["receive_time_s"] == 2.5
    assert bad["raw"] == "\ufffd{garbage"
    assert (bad["accepted"], bad["reason"], bad["detail"]) == (False, "json", "not JSON")


def test_a_datagram_s_text_logged_as_it_came_reads_back_as_its_document(tmp_path: Path) -> None:
    """An accepted datagram's JSON text goes into its record as received (not encoded again):
    on one line, with what json.loads made of it (NaN, a duplicate key's last value) the
    record's; a text of several lines is encoded from its document instead."""
    texts = [b'{"seq":2,"front":[[1.5,-0.0]],"x":NaN,"x":3}',
             b'{\n  "seq": 3,\r\n  "obstacles": [[1e300, 2]]\n}',
             b'  {"seq": 4, "s": "caf\xc3\xa9 \\n"}  ']
    docs = [json.loads(t) for t in texts]
    with MissionLog(tmp_path) as log:
        for k, (text, doc) in enumerate(zip(texts, docs, strict=True)):
            log.datagram(text, doc, 10.0 + k / 3)
    lines = (tmp_path / "perception.jsonl").read_text(encoding="utf-8").splitlines()
    assert len(lines) == 3
    records = read_jsonl(tmp_path / "perception.jsonl")
    assert [r["datagram"] for r in records] == docs
    assert [r["receive_time_s"] for r in records] == [10.0 + k / 3 for k in range(3)]
    assert all(r["accepted"] is True for r in records)


def test_restarted_runs_chain_through_their_start_records(tmp_path: Path) -> None:
    """Three runs in one folder (a companion killed twice and started again): each start
    record names the run it continues; run_chain walks them oldest first."""
    for run in range(3):
        with MissionLog(tmp_path) as log:
            earlier = None if log.earlier_run is None else log.earlier_run.name
            log.decision({"record": "start", "time_s": 0.0, "run": run,
                          **({} if earlier is None else {"earlier_run": earlier})})
    chain = run_chain(tmp_path)
    assert chain == [tmp_path / "earlier-1", tmp_path / "earlier-2", tmp_path]
    runs = [read_jsonl(p / "decisions.jsonl")[0]["run"] for p in chain]
    assert runs == [0, 1, 2]
    assert run_chain(tmp_path / "earlier-1") == [tmp_path / "earlier-1"]


def test_batched_records_are_flushed_when_due_and_on_close(tmp_path: Path) -> None:
    """With flush_interval_s, records wait in the buffer until the batch is due (the owner
    is told when, once per batch), then go out together; close flushes the rest."""
    now = [100.0]
    pending: list[float] = []
    log = MissionLog(tmp_path, flush_interval_s=0.2, clock=lambda: now[0],
                     on_pending=pending.append)
    tlog = tmp_path / "vehicle.tlog"
    log.frame(b"\xfd" * 12, unix_time_s=1.0)
    log.decision({"step": 1})
    assert pending == [100.2]  # once for the batch, not per record
    assert log.next_flush_s() == 100.2
    assert tlog.stat().st_size == 0  # not yet written: no system call per record
    now[0] = 100.1
    log.flush_due()  # not due yet: nothing happens
    assert tlog.stat().st_size == 0
    now[0] = 100.2
    log.frame(b"\xfd" * 12, unix_time_s=1.1)  # a record that finds the batch due flushes it
    assert tlog.stat().st_size == 40
    assert read_jsonl(tmp_path / "decisions.jsonl") == [{"step": 1}]
    assert log.next_flush_s() is None
    log.perception({"seq": 1}, 2.0)  # a new batch, announced again
    assert pending == [100.2, 100.4]
    now[0] = 100.5
    log.flush_due()  # the owner's timer: no record followed, the batch still goes out
    assert read_jsonl(tmp_path / "perception.jsonl") == [{"receive_time_s": 2.0, "seq": 1}]
    log.decision({"step": 2})
    log.close()
    assert read_jsonl(tmp_path / "decisions.jsonl") == [{"step": 1}, {"step": 2}]

"""Bring-up asks for the streams the companion reads and, on PX4, turns the rest off."""

from __future__ import annotations

import pytest

from companion.wire import link as L
from companion.wire.bringup import (
    PX4_STREAMS_OFF,
    STREAM_RATES_HZ,
    BringupConfig,
    BringupState,
    stream_requests,
)
from companion.wire.codec import dialect
from tests.wire.mock_pair import MockAutopilot, Pair
from tests.wire.test_bringup import attach, run_until_finished


def test_stream_requests_per_autopilot() -> None:
    cfg = BringupConfig(altitude_m=5.0)
    px4 = stream_requests(cfg, L.Autopilot.PX4)
    assert {m: r for m, r in px4.items() if r > 0} == STREAM_RATES_HZ
    assert {m for m, r in px4.items() if r == 0} == set(PX4_STREAMS_OFF)
    # ArduPilot streams nothing unasked: only the wanted streams are asked for.
    assert stream_requests(cfg, L.Autopilot.ARDUPILOT) == STREAM_RATES_HZ
    # A rate the config asks for wins over the PX4 off list.
    gpi = dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    cfg2 = BringupConfig(altitude_m=5.0, stream_rates_hz={**STREAM_RATES_HZ, gpi: 1.0})
    assert stream_requests(cfg2, L.Autopilot.PX4)[gpi] == 1.0


@pytest.mark.parametrize("autopilot", [L.Autopilot.PX4, L.Autopilot.ARDUPILOT])
def test_the_vehicle_sends_only_what_the_companion_reads(autopilot: L.Autopilot) -> None:
    """Against the mock (which answers interval requests as the autopilot does): every
    request accepted, no warning, and once configured only the wanted streams flow."""
    ap = MockAutopilot.of(autopilot)
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=5.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    assert bringup.warnings == []
    start = len(ap.sent)
    pair.run(3.0)
    seen = {m.get_type() for m in ap.sent[start:]}
    assert seen >= {"HEARTBEAT", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"}
    unused = {"ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYS_STATUS", "VFR_HUD",
              "POSITION_TARGET_LOCAL_NED", "BATTERY_STATUS", "SYSTEM_TIME"}
    assert not seen & unused

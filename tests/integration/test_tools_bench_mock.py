"""The bench's client-side count: a decoder process on a free port, always ended."""

from __future__ import annotations

import pytest

from tools import bench_mock as bench

pytestmark = pytest.mark.integration


@pytest.mark.asyncio
async def test_bench_trial_counts_frames_a_client_decoded() -> None:
    decoder = await bench._Decoder.start()
    try:
        assert decoder.port > 0
        trial = await bench._trial(decoder, 2)
    finally:
        await decoder.stop()
    assert decoder.proc.returncode is not None  # the decoder process is gone
    # Two vehicles are far below capacity: nearly all frames sent, and decoded by the client.
    # (Loose bounds: other work on the machine delays the loop now and then.)
    assert 0.7 < trial.sent_fraction < 1.05
    assert 0.7 < trial.decoded_fraction <= trial.sent_fraction + 0.02

"""The team link's thin asyncio adapter: a connection of its own (any mavutil URL the
companion's transports take: a mesh radio's serial port, mavlink-router's UDP), decoded by a
codec of its own, every message handed to the sensor sources with ``team=True``. It sends
nothing: the vehicle link carries the companion's own traffic (`companion.wire.link` is not
involved). When the team URL is the vehicle's own, no second connection is opened: the
vehicle link's messages already reach the sources.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.transport import Transport, open_transport
from companion.wire.codec import Codec


class TeamLink:
    def __init__(self, url: str, system_id: int, component_id: int,
                 on_message: Callable[[Any], None]) -> None:
        self.url = url
        # Our ids, for the codec only: nothing is sent on this link.
        self.codec = Codec(system_id, component_id)
        self._on_message = on_message
        self.transport: Transport = open_transport(url, self._on_data)
        self.messages = 0

    def _on_data(self, data: bytes) -> None:
        for msg in self.codec.feed(data):
            self.messages += 1
            self._on_message(msg)

    async def run(self) -> None:
        await self.transport.run()

    def close(self) -> None:
        self.transport.close()


__all__ = ["TeamLink"]

"""A UDP relay between the emulator's MAVSDK and its client, for the fault ``fence_busy_once``.

MAVSDK's ``MissionRawServer`` answers every upload itself, at once: a MISSION_ACK of ours
comes too late to make the client's upload fail. To answer an upload as PX4 does while it
re-checks its mission ("IGN MISSION_COUNT: Busy"), the emulator has to be the first to see
the MISSION_COUNT: with the fault on, its MAVSDK talks to the client through this relay,
which hands each datagram from the client to a ``refuse`` callback first and drops the
ones it refuses (the server never sees them).

``udpout://HOST:PORT`` only (the emulator's usual connection): MAVSDK is connected to
``udpout://127.0.0.1:<relay>``, and the relay sends what it gets on to HOST:PORT and what
comes back to MAVSDK.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

MSG_MISSION_COUNT = 44
_V1, _V2 = 0xFE, 0xFD


@dataclass(frozen=True)
class MissionCount:
    """A MISSION_COUNT as received: who sent it and for which kind of plan."""

    sysid: int
    compid: int
    count: int
    mission_type: int  # 0 mission, 1 fence, 2 rally


def udpout_address(url: str) -> tuple[str, int]:
    """``udpout://HOST:PORT`` → (HOST, PORT); ValueError for any other URL."""
    scheme, _, rest = url.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme != "udpout" or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"not a udpout://HOST:PORT URL: {url!r}")
    return host, int(port)


def mission_count(datagram: bytes) -> MissionCount | None:
    """The MISSION_COUNT this datagram starts with (MAVLink 1 or 2), None if it is not one.
    Payload: count (uint16), target system, target component, then the MAVLink 2
    extension mission_type (trailing zero bytes are cut off on the wire: absent means 0)."""
    if len(datagram) >= 10 and datagram[0] == _V2:
        size, sysid, compid = datagram[1], datagram[5], datagram[6]
        msgid = int.from_bytes(datagram[7:10], "little")
        payload = datagram[10:10 + size]
    elif len(datagram) >= 6 and datagram[0] == _V1:
        size, sysid, compid, msgid = datagram[1], datagram[3], datagram[4], datagram[5]
        payload = datagram[6:6 + size]
    else:
        return None
    if msgid != MSG_MISSION_COUNT:
        return None
    padded = payload + bytes(max(0, 5 - len(payload)))
    return MissionCount(sysid, compid, int.from_bytes(padded[0:2], "little"), padded[4])


class _Side(asyncio.DatagramProtocol):
    def __init__(self, received: Callable[[bytes, Any], None]) -> None:
        self._received = received

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._received(data, addr)


class Relay:
    """MAVSDK ⇄ relay ⇄ the client; ``refuse(datagram)`` True drops a datagram from the
    client before MAVSDK sees it."""

    def __init__(self, client: tuple[str, int], refuse: Callable[[bytes], bool]) -> None:
        self.client = client
        self._refuse = refuse
        self._inner: asyncio.DatagramTransport | None = None
        self._outer: asyncio.DatagramTransport | None = None
        self._mavsdk_addr: Any = None

    async def start(self) -> str:
        """Open both sockets; returns the URL MAVSDK is to connect to."""
        loop = asyncio.get_running_loop()
        self._inner, _ = await loop.create_datagram_endpoint(
            lambda: _Side(self._from_mavsdk), local_addr=("127.0.0.1", 0))
        self._outer, _ = await loop.create_datagram_endpoint(
            lambda: _Side(self._from_client), local_addr=("0.0.0.0", 0))
        port = self._inner.get_extra_info("sockname")[1]
        return f"udpout://127.0.0.1:{port}"

    def close(self) -> None:
        for transport in (self._inner, self._outer):
            if transport is not None:
                transport.close()

    def _from_mavsdk(self, data: bytes, addr: Any) -> None:
        self._mavsdk_addr = addr
        if self._outer is not None:
            self._outer.sendto(data, self.client)

    def _from_client(self, data: bytes, _addr: Any) -> None:
        if self._refuse(data):
            return
        if self._inner is not None and self._mavsdk_addr is not None:
            self._inner.sendto(data, self._mavsdk_addr)

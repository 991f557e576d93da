"""The bus-to-cloud link as the on-board agent sees it, and an in-process fake.

The agent never opens a socket: it is handed an :class:`Uplink` (the protocol of
:mod:`busenergy.uplink.protocol`, re-exported here; the HTTP, NATS and MQTT senders of
:func:`busenergy.uplink.open_uplink` implement it), exactly as httpx tests hand a client a
``MockTransport``. :class:`MemoryUplink` is the in-process fake the tests and the
benchmark use; it can be switched down and up to simulate a 2G outage, and can reject
messages as a service does with one it cannot decode.

Errors of the on-board side::

    BusEnergyError
     ├── OnboardError (RuntimeError)     the agent cannot go on (bad source, broken queue)
     └── UplinkError (ConnectionError)   busenergy.uplink.protocol: the link is down or did
                                         not acknowledge (``transient`` False: the receiver
                                         rejected the message and a resend will not help)
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from busenergy.errors import BusEnergyError
from busenergy.uplink.protocol import KINDS, Uplink, UplinkError


class OnboardError(BusEnergyError, RuntimeError):
    """The on-board agent cannot go on: a source that cannot be opened, a broken queue."""


@dataclass(frozen=True)
class Delivered:
    """One message a :class:`MemoryUplink` accepted.

    Attributes
    ----------
    kind, vehicle_id : str
        As passed to ``send``.
    payload : bytes
        The message body.
    """

    kind: str
    vehicle_id: str
    payload: bytes


class MemoryUplink:
    """An in-process uplink for tests and benchmarks: keeps what it accepted, can go down.

    Parameters
    ----------
    up : bool
        Whether the link starts up; :meth:`set_up` switches it. Set :attr:`rejecting` to
        refuse every message as undecodable (a non-transient :class:`UplinkError`).
    latency_s : float
        Time each accepted send takes [s].
    """

    def __init__(self, up: bool = True, latency_s: float = 0.0) -> None:
        if latency_s < 0:
            raise ValueError(f"latency_s must be >= 0, got {latency_s}")
        self.up = up
        self.rejecting = False
        self.latency_s = latency_s
        self.delivered: list[Delivered] = []
        self.refused = 0
        self.closed = False
        self.bytes_accepted = 0

    def set_up(self, up: bool) -> None:
        """Switch the link up (True) or down (False)."""
        self.up = up

    async def send(self, kind: str, vehicle_id: str, payload: bytes) -> None:
        """Accept the message; :class:`UplinkError` while down (or rejecting: not transient)."""
        if self.closed:
            raise UplinkError("the uplink is closed; create a new one")
        if kind not in KINDS:
            raise ValueError(f"unknown message kind {kind!r}; known kinds: {', '.join(KINDS)}")
        if self.latency_s:
            await asyncio.sleep(self.latency_s)
        else:
            await asyncio.sleep(0)
        if not self.up:
            self.refused += 1
            raise UplinkError("link down (MemoryUplink switched off)")
        if self.rejecting:
            self.refused += 1
            raise UplinkError("rejected (MemoryUplink.rejecting)", transient=False)
        self.delivered.append(Delivered(kind, vehicle_id, bytes(payload)))
        self.bytes_accepted += len(payload)

    async def close(self) -> None:
        """Refuse further sends."""
        self.closed = True

    def of_kind(self, kind: str) -> list[bytes]:
        """Payloads accepted of one kind, in arrival order."""
        return [d.payload for d in self.delivered if d.kind == kind]


__all__ = ["KINDS", "Delivered", "MemoryUplink", "OnboardError", "Uplink", "UplinkError"]

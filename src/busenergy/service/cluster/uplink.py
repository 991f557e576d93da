"""The JetStream uplink: telemetry stored in the group's stream, the stream's ack as the ack.

``busenergy publish --to jetstream://HOST:PORT`` and the benchmarks send through it. Each
telemetry batch is published with ``js.publish`` on ``P.telemetry.<vehicle_id>`` (``P``:
``--subject-prefix``, ``busenergy`` by default)
and the header ``Nats-Msg-Id: <vehicle_id>/<boot_id>/<seq>``: the stream stores it once
(a batch sent again within the stream's duplicate window is answered ``duplicate``) and
answers once it is stored (file storage), so ``accepted`` means durable. Which worker
processes it, and when, is the group's business (:mod:`busenergy.service.cluster.worker`).
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING
from urllib.parse import urlsplit, urlunsplit

from busenergy.uplink.auth import NO_AUTH, BrokerAuth, redact_url
from busenergy.uplink.protocol import (
    PREFIX,
    Ack,
    UplinkError,
    check_kind,
    check_prefix,
    nats_subject,
)

if TYPE_CHECKING:
    from nats.aio.client import Client
    from nats.js.client import JetStreamContext

log = logging.getLogger("busenergy.uplink.jetstream")


def message_id(vehicle_id: str, boot_id: str, seq: int) -> str:
    """The ``Nats-Msg-Id`` of a telemetry batch."""
    return f"{vehicle_id}/{boot_id}/{seq}"


class JetStreamUplink:
    """Telemetry into the group's JetStream stream.

    Parameters
    ----------
    url : str
        ``jetstream://HOST:PORT`` (or ``nats://HOST:PORT``; ``jetstream://USER:PASSWORD@...``
        for user/password) of a server of the group.
    ack_timeout_s : float
        Time to wait for the stream's ack [s].
    connect_timeout_s : float
        Time for each connection attempt [s].
    name : str
        Connection name shown by the server's monitoring.
    prefix : str
        First token of the subjects (``--subject-prefix``; the group's).
    auth : BrokerAuth
        The bus's NATS credentials (its NKey seed, user/password), TLS (``tls_ca``, a
        client certificate) and inbox prefix (:mod:`busenergy.uplink.auth`).
    tls : bool
        Require TLS (also implied by ``auth.tls_ca`` or a client certificate).
    """

    #: One connection: messages are stored in the order sent.
    ordered = True

    def __init__(
        self,
        url: str,
        ack_timeout_s: float = 5.0,
        connect_timeout_s: float = 2.0,
        name: str = "busenergy-uplink-js",
        prefix: str = PREFIX,
        auth: BrokerAuth = NO_AUTH,
        tls: bool = False,
    ) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("jetstream", "nats") or not parts.hostname:
            raise UplinkError(
                f"{url!r} is not a JetStream URL; give jetstream://HOST:PORT", transient=False
            )
        if ack_timeout_s <= 0 or connect_timeout_s <= 0:
            raise ValueError("ack_timeout_s and connect_timeout_s must be > 0")
        self.url = redact_url(url)
        self.prefix = check_prefix(prefix)
        self.auth = auth
        self._server = urlunsplit(("tls" if tls else "nats", parts.netloc, "", "", ""))
        self.ack_timeout_s = ack_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.name = name
        self._nc: Client | None = None
        self._js: JetStreamContext | None = None
        self._lock = asyncio.Lock()
        self._closed = False

    async def _connection(self) -> JetStreamContext:
        if self._closed:
            raise UplinkError(f"the uplink to {self.url} is closed", transient=False)
        async with self._lock:
            if self._js is None or self._nc is None or self._nc.is_closed:
                import nats

                try:
                    # bounded: nats-py retries a failed TLS handshake or authorisation
                    nc = await asyncio.wait_for(
                        nats.connect(
                            self._server,
                            name=self.name,
                            connect_timeout=self.connect_timeout_s,
                            max_reconnect_attempts=2,
                            reconnect_time_wait=0.25,
                            pending_size=0,
                            **self.auth.nats_options(self._server),
                        ),
                        3 * (self.connect_timeout_s + 0.25) + 1.0,
                    )
                except (TimeoutError, OSError, nats.errors.Error) as exc:
                    raise UplinkError(
                        f"cannot connect to NATS at {redact_url(self._server)} "
                        f"({exc or type(exc).__name__}); check the URL and the credentials "
                        "(--nats-creds / --nats-user / --nats-password)"
                    ) from None
                nc.options["max_reconnect_attempts"] = -1
                self._nc = nc
                self._js = self._nc.jetstream(timeout=self.ack_timeout_s)
            return self._js

    async def send(self, kind: str, vehicle_id: str, payload: bytes) -> None:
        """Send one message; return once it was stored (see :meth:`deliver`)."""
        (await self.deliver(kind, vehicle_id, payload)).raise_for_outcome(self.url)

    async def deliver(self, kind: str, vehicle_id: str, payload: bytes) -> Ack:
        """Send one message; ``accepted`` once the stream stored it, ``duplicate`` when it
        had it (``rejected`` for telemetry that is not a batch of this vehicle).

        Raises
        ------
        UplinkError
            Transient: no connection, no stream on the subject, no ack in time.
        """
        from nats import errors
        from nats.js import errors as js_errors

        from busenergy.wire import WireError, decode_batch

        check_kind(kind)
        subject = nats_subject(kind, vehicle_id, self.prefix)
        js = await self._connection()
        try:
            if kind != "telemetry":
                nc = self._nc
                assert nc is not None
                await nc.publish(subject, payload)
                return Ack("accepted", vehicle_id)
            try:
                batch = decode_batch(payload)
            except WireError as exc:
                return Ack("rejected", vehicle_id, error=str(exc))
            if batch.vehicle_id != vehicle_id:
                return Ack("rejected", vehicle_id, error="batch of another vehicle")
            msg_id = message_id(vehicle_id, batch.boot_id, batch.seq)
            pa = await js.publish(
                subject, payload, timeout=self.ack_timeout_s, headers={"Nats-Msg-Id": msg_id}
            )
        except js_errors.NoStreamResponseError:
            raise UplinkError(
                f"no JetStream stream takes {subject} at {self.url}; start a worker with "
                "busenergy serve --nats ... --group NAME (it creates the stream)"
            ) from None
        except (TimeoutError, errors.TimeoutError):
            raise UplinkError(
                f"no ack from the stream on {subject} within {self.ack_timeout_s:g} s"
            ) from None
        except (errors.Error, OSError) as exc:
            raise UplinkError(f"NATS at {self.url}: {exc or type(exc).__name__}") from None
        outcome = "duplicate" if pa.duplicate else "accepted"
        return Ack(outcome, vehicle_id, batch.boot_id, batch.seq)

    async def close(self) -> None:
        """Flush and close the connection; later sends raise :class:`UplinkError`."""
        self._closed = True
        nc, self._nc = self._nc, None
        self._js = None
        if nc is None or nc.is_closed:
            return
        try:
            await nc.close()
        except (TimeoutError, OSError) as exc:
            log.debug("jetstream %s: close: %s", self.url, exc)

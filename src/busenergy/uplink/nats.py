"""The NATS uplink: telemetry as request/reply, the service's reply as the ack.

- ``telemetry``: ``nc.request("busenergy.telemetry.<vehicle_id>", batch)``; the service's
  NATS transport answers with the JSON ack of :mod:`busenergy.uplink.protocol`. No answer
  within ``ack_timeout_s``, no responder (no service subscribed), or a lost connection
  raise a transient :class:`UplinkError`: the sender sends the batch again, the service
  answers ``duplicate`` if it had it.
- ``predictions`` and ``trips``: published on ``busenergy.predictions.<vehicle_id>`` /
  ``busenergy.trips.<vehicle_id>`` and flushed; core NATS has no end-to-end ack, so
  "accepted" means the server took the message (its PONG after the flush).

The connection is opened on the first send; while it is lost nothing is buffered
(``pending_size=0``): sends fail at once and requests in flight fail when the loss is seen,
so a sender never has batches delivered behind its back after a reconnect, out of order.
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING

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

log = logging.getLogger("busenergy.uplink.nats")


class NatsUplink:
    """Telemetry, predictions and trips to a ``busenergy serve --nats`` over NATS.

    Parameters
    ----------
    url : str
        The NATS server, ``nats://HOST:PORT``.
    ack_timeout_s : float
        Time to wait for each ack (and each flush) [s].
    connect_timeout_s : float
        Time for each connection attempt [s].
    reconnect_wait_s : float
        Pause between reconnection attempts once connected [s].
    name : str
        Connection name shown by the server's monitoring.
    prefix : str
        First token of the subjects (``--subject-prefix``; default ``busenergy``).
    auth : BrokerAuth
        NKey seed / creds file or user and password, reply-subject prefix, TLS.
    """

    #: One connection: messages arrive in the order sent.
    ordered = True

    def __init__(
        self,
        url: str,
        ack_timeout_s: float = 5.0,
        connect_timeout_s: float = 2.0,
        reconnect_wait_s: float = 0.25,
        name: str = "busenergy-uplink",
        prefix: str = PREFIX,
        auth: BrokerAuth = NO_AUTH,
    ) -> None:
        if ack_timeout_s <= 0 or connect_timeout_s <= 0 or reconnect_wait_s <= 0:
            raise ValueError("ack_timeout_s, connect_timeout_s and reconnect_wait_s must be > 0")
        self._url = url
        self.url = redact_url(url)  # in messages; the password stays out of logs
        self.auth = auth
        self.ack_timeout_s = ack_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.reconnect_wait_s = reconnect_wait_s
        self.name = name
        self.prefix = check_prefix(prefix)
        self._nc: Client | None = None
        self._lost: asyncio.Future[None] | None = None
        self._lock: asyncio.Lock | None = None
        self._closed = False
        #: Permission violations the server reported (sends it refused), newest last.
        self.permission_errors: list[str] = []

    async def _connection(self) -> tuple[Client, asyncio.Future[None]]:
        import nats

        if self._closed:
            raise UplinkError("the uplink is closed; open a new one", transient=False)
        nc = self._nc
        if nc is not None and not nc.is_closed and self._lost is not None:
            return nc, self._lost
        if self._lock is None:
            self._lock = asyncio.Lock()
        async with self._lock:
            if self._nc is not None and not self._nc.is_closed and self._lost is not None:
                return self._nc, self._lost
            loop = asyncio.get_running_loop()
            self._lost = loop.create_future()

            async def on_disconnect() -> None:
                lost = self._lost
                if lost is not None and not lost.done():
                    lost.set_result(None)

            async def on_reconnect() -> None:
                self._lost = asyncio.get_running_loop().create_future()

            seen: list[str] = []

            async def on_error(exc: Exception) -> None:
                text = str(exc)
                seen.append(text)
                if "permissions violation" in text.lower():
                    self.permission_errors.append(text)
                    log.warning("nats %s: %s", self.url, text)
                    return
                log.debug("nats %s: %s", self.url, text or type(exc).__name__)

            try:
                # bounded: nats-py retries a failed TLS handshake without end
                nc = await asyncio.wait_for(
                    nats.connect(
                        self._url,
                        name=self.name,
                        connect_timeout=self.connect_timeout_s,
                        reconnect_time_wait=self.reconnect_wait_s,
                        max_reconnect_attempts=1,  # at connect: two quick tries, then give up
                        pending_size=0,  # nothing buffered while disconnected (docstring)
                        disconnected_cb=on_disconnect,
                        reconnected_cb=on_reconnect,
                        error_cb=on_error,
                        **self.auth.nats_options(self._url),
                    ),
                    2 * self.connect_timeout_s + self.reconnect_wait_s + 1.0,
                )
            except nats.errors.Error as exc:
                if any("authorization" in t.lower() for t in (str(exc), *seen)):
                    raise UplinkError(
                        f"NATS at {self.url} refused the credentials ({exc}); check "
                        "--nats-creds / --nats-user / --nats-password",
                        transient=False,
                    ) from None
                raise UplinkError(
                    f"cannot connect to NATS at {self.url} ({exc or type(exc).__name__}); "
                    "check that nats-server runs there and the URL's host and port"
                ) from None
            except (TimeoutError, OSError) as exc:
                tls = " and, for tls://, --broker-ca" if self._url.startswith("tls:") else ""
                raise UplinkError(
                    f"cannot connect to NATS at {self.url} ({exc or type(exc).__name__}); "
                    f"check that nats-server runs there, the URL's host and port{tls}"
                ) from None
            nc.options["max_reconnect_attempts"] = -1  # once connected: reconnect forever
            self._nc = nc
            return nc, self._lost

    async def send(self, kind: str, vehicle_id: str, payload: bytes) -> None:
        """Send one message; return once it was taken (see :meth:`deliver`)."""
        (await self.deliver(kind, vehicle_id, payload)).raise_for_outcome(self.url)

    async def deliver(self, kind: str, vehicle_id: str, payload: bytes) -> Ack:
        """Send one message; the service's ack (``accepted`` for predictions and trips).

        Raises
        ------
        UplinkError
            Transient: no connection, no service subscribed, no ack in time, connection
            lost while waiting. Not transient: the uplink is closed, or the answer is not
            an ack.
        """
        from nats import errors

        check_kind(kind)
        subject = nats_subject(kind, vehicle_id, self.prefix)
        nc, lost = await self._connection()
        try:
            if kind != "telemetry":
                await nc.publish(subject, payload)
                await nc.flush(timeout=self.ack_timeout_s)  # type: ignore[arg-type]
                return Ack("accepted", vehicle_id)
            request = asyncio.ensure_future(
                nc.request(subject, payload, timeout=self.ack_timeout_s)
            )
            done, _ = await asyncio.wait((request, lost), return_when=asyncio.FIRST_COMPLETED)
            if request not in done:
                request.cancel()
                await asyncio.wait((request,))
                raise UplinkError(f"connection to NATS at {self.url} lost while waiting for an ack")
            reply = request.result()
        except errors.NoRespondersError:
            raise UplinkError(
                f"no service takes telemetry on {subject} at {self.url}; check that "
                f"busenergy serve runs with --nats {self.url} and --subject-prefix {self.prefix}"
            ) from None
        except (TimeoutError, errors.TimeoutError, errors.FlushTimeoutError):
            raise UplinkError(
                f"no acknowledgement on {subject} from {self.url} within {self.ack_timeout_s:g} s"
            ) from None
        except (
            errors.OutboundBufferLimitError,
            errors.ConnectionClosedError,
            errors.ConnectionReconnectingError,
            errors.StaleConnectionError,
            errors.ConnectionDrainingError,
        ):
            raise UplinkError(f"connection to NATS at {self.url} is down (reconnecting)") from None
        except (errors.Error, OSError) as exc:
            raise UplinkError(f"NATS at {self.url}: {exc or type(exc).__name__}") from None
        return Ack.from_json(reply.data)

    async def close(self) -> None:
        """Flush and close the connection; later sends raise :class:`UplinkError`."""
        self._closed = True
        nc, self._nc = self._nc, None
        if nc is None or nc.is_closed:
            return
        try:
            await nc.close()
        except (TimeoutError, OSError) as exc:
            log.debug("nats %s: close: %s", self.url, exc)

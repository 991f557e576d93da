"""The NATS transport: telemetry in on ``busenergy.telemetry.*``, predictions and trips out.

A thin adapter between core NATS (nats-py) and :class:`~busenergy.service.FleetService`,
one subscription per concern as in nats-py's examples:

- **telemetry in**: one subscription to ``busenergy.telemetry.*`` (optionally in a queue
  group), its messages handled one at a time, in arrival order: decoded, handed to
  ``service.submit(batch, "nats")``; a message that is not a valid batch goes to
  ``service.reject("nats", reason)`` and the transport goes on.
- **the ack** (explicit, per message): a message with a reply subject (``nc.request``) is
  answered with the JSON ack of :mod:`busenergy.uplink.protocol`, e.g.
  ``{"vehicle_id":"bus7","boot_id":"...","seq":12,"outcome":"accepted"}``. This
  request/reply is how ``busenergy publish`` gets back-pressure and knows every batch was
  taken; a message without a reply subject is ingested all the same, unanswered.
- **outputs**: the transport is one of the service's listeners; per processed batch with
  predictions it publishes one ``PredictionBatch`` on ``busenergy.predictions.<vehicle_id>``
  and per trip that ended one ``PredictionBatch`` with the trip on
  ``busenergy.trips.<vehicle_id>``.
- **broker restarts**: nats-py reconnects on its own (``reconnect_wait_s``, forever); the
  subscription is restored by the client. Outputs published while disconnected are buffered
  by nats-py up to ``pending_bytes`` and counted in :attr:`NatsTransport.stats` when they
  cannot be (``publish_failed``); acks that cannot be sent are counted too (the sender times
  out and sends the batch again: the service answers ``duplicate``).
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from busenergy.errors import InputError
from busenergy.service.security import IngestGuard, attach_guard
from busenergy.service.transports._common import (
    Outbox,
    StatsCollector,
    TransportStats,
    dead_letter_sink,
    encode_alert,
    encode_predictions,
    encode_trip,
    ingest_message,
    register_stats,
    unregister_stats,
)
from busenergy.uplink.auth import NO_AUTH, BrokerAuth, redact_url
from busenergy.uplink.protocol import PREFIX, UplinkError, check_prefix, nats_subject

if TYPE_CHECKING:
    from nats.aio.client import Client
    from nats.aio.msg import Msg
    from nats.aio.subscription import Subscription

    from busenergy.planning.alerts import Alert
    from busenergy.records import Prediction, TripSummary
    from busenergy.service.core import FleetService

log = logging.getLogger("busenergy.service.nats")

#: What the transport subscribes to (with the default prefix).
TELEMETRY_SUBJECT = f"{PREFIX}.telemetry.*"


def check_nats_url(url: str) -> str:
    """Return ``url`` when it is a ``nats://`` (or ``tls://``) URL; else InputError."""
    parts = urlsplit(url)
    if parts.scheme not in ("nats", "tls") or not parts.hostname:
        raise InputError(
            f"--nats {redact_url(url)!r} is not a NATS URL; give e.g. nats://127.0.0.1:4222 "
            "(tls:// for TLS)"
        )
    return url


class NatsTransport:
    """Telemetry from NATS into a :class:`~busenergy.service.FleetService`, outputs back.

    Parameters
    ----------
    url : str
        The NATS server, e.g. ``nats://127.0.0.1:4222``.
    queue : str
        Queue group of the telemetry subscription (``""``: none). Services in one group share
        the messages (each vehicle's order then needs a partitioned subject space).
    name : str
        Connection name shown by the server's monitoring.
    connect_timeout_s : float
        Time for each connection attempt [s].
    connect_attempts : int
        Attempts at :meth:`start` before it gives up (later losses are retried forever) [1].
    reconnect_wait_s : float
        Pause between reconnection attempts [s].
    pending_bytes : int
        Outputs nats-py buffers while reconnecting [bytes].
    outbox : int
        Prediction/trip messages waiting to be published at most [1].
    prefix : str
        First token of the subjects (``--subject-prefix``; default ``busenergy``).
    auth : BrokerAuth
        The service's NATS credentials and TLS (:mod:`busenergy.uplink.auth`).
    guard : IngestGuard, optional
        Limits and dead letters shared with the service's other transports (default: one
        of this transport's own, :class:`~busenergy.service.security.IngestLimits`).
    """

    transport = "nats"

    def __init__(
        self,
        url: str = "nats://127.0.0.1:4222",
        *,
        queue: str = "",
        name: str = "busenergy-serve",
        connect_timeout_s: float = 2.0,
        connect_attempts: int = 3,
        reconnect_wait_s: float = 0.5,
        pending_bytes: int = 4 * 1024 * 1024,
        outbox: int = 20_000,
        prefix: str = PREFIX,
        auth: BrokerAuth = NO_AUTH,
        guard: IngestGuard | None = None,
    ) -> None:
        self._url = check_nats_url(url)
        self.url = redact_url(url)  # in logs and /healthz
        self.auth = auth
        self.guard = guard if guard is not None else IngestGuard()
        self.prefix = check_prefix(prefix)
        self.subject = nats_subject("telemetry", "*", self.prefix)
        if connect_timeout_s <= 0 or reconnect_wait_s <= 0:
            raise InputError("connect_timeout_s and reconnect_wait_s must be > 0 s")
        if connect_attempts < 1:
            raise InputError(f"connect_attempts must be >= 1, got {connect_attempts}")
        self.queue = queue
        self.name = name
        self.connect_timeout_s = connect_timeout_s
        self.connect_attempts = connect_attempts
        self.reconnect_wait_s = reconnect_wait_s
        self.pending_bytes = pending_bytes
        self.stats = TransportStats()
        self.service: FleetService | None = None
        self._nc: Client | None = None
        self._sub: Subscription | None = None
        self._errors: tuple[type[BaseException], ...] = (
            *self._publish_errors(),
            ConnectionError,
        )
        self._outbox = Outbox("nats", self.stats, outbox, errors=self._errors)
        self._collector = StatsCollector("nats", self.stats, lambda: self.connected)
        self._sink = dead_letter_sink(
            "nats", self._outbox, lambda reason: f"{self.prefix}.deadletter.{reason}", 0
        )

    @staticmethod
    def _publish_errors() -> tuple[type[BaseException], ...]:
        from nats import errors

        return (errors.Error, OSError, asyncio.TimeoutError)

    @property
    def connected(self) -> bool:
        """Whether the client is connected to a server now."""
        return self._nc is not None and self._nc.is_connected

    async def start(self, service: FleetService) -> None:
        """Connect, subscribe to telemetry and register as the service's listener.

        Raises
        ------
        UplinkError
            When no server answers at ``url`` after ``connect_attempts`` attempts (says
            what to check).
        """
        import nats

        if self._nc is not None:
            raise RuntimeError("NatsTransport.start called twice; stop it first")
        self.service = service

        async def on_error(exc: Exception) -> None:
            log.warning("nats %s: %s", self.url, exc or type(exc).__name__)

        async def on_disconnect() -> None:
            if self._nc is None:  # our own close in stop()
                return
            self.stats.disconnects += 1
            log.warning("nats: disconnected from %s; reconnecting", self.url)

        async def on_reconnect() -> None:
            self.stats.reconnects += 1
            log.info("nats: reconnected to %s", self.url)

        try:
            # a finite number of attempts now; once connected, reconnect forever (below)
            # bounded: nats-py retries a failed TLS handshake without end
            nc = await asyncio.wait_for(
                nats.connect(
                    self._url,
                    name=self.name,
                    connect_timeout=self.connect_timeout_s,
                    reconnect_time_wait=self.reconnect_wait_s,
                    max_reconnect_attempts=self.connect_attempts,
                    pending_size=self.pending_bytes,
                    error_cb=on_error,
                    disconnected_cb=on_disconnect,
                    reconnected_cb=on_reconnect,
                    **self.auth.nats_options(self._url),
                ),
                (self.connect_attempts + 1) * (self.connect_timeout_s + self.reconnect_wait_s)
                + 1.0,
            )
        except (TimeoutError, OSError, nats.errors.Error) as exc:
            raise UplinkError(
                f"cannot connect to NATS at {self.url} ({exc or type(exc).__name__}); "
                "check that nats-server is running there, the URL's host and port, and the "
                "credentials (--nats-creds / --nats-user / --nats-password)"
            ) from None
        nc.options["max_reconnect_attempts"] = -1
        self._nc = nc
        self._sub = await nc.subscribe(self.subject, queue=self.queue, cb=self._on_message)
        await nc.flush()
        self._outbox.start(self._publish)
        service.listeners.append(self)
        register_stats(service, self._collector)
        attach_guard(service, self.guard)
        self.guard.sinks.append(self._sink)
        log.info(
            "nats: taking telemetry on %s at %s%s",
            self.subject,
            self.url,
            f" (queue group {self.queue})" if self.queue else "",
        )

    async def stop(self) -> None:
        """Stop taking telemetry, publish what is queued, close the connection.

        Call ``service.stop()`` first to have the trips it ends published too (telemetry
        arriving in between is answered ``unavailable``, so senders retry later).
        """
        nc = self._nc
        if nc is None:
            return
        service = self.service
        if service is not None and self in service.listeners:
            service.listeners.remove(self)
        if self._sink in self.guard.sinks:
            self.guard.sinks.remove(self._sink)
        sub, self._sub = self._sub, None
        if sub is not None and nc.is_connected:
            try:
                await sub.unsubscribe()
            except Exception as exc:  # nats-py raises its own and OS errors alike
                log.warning("nats: unsubscribe failed: %s", exc)
        await self._outbox.stop()  # publishes through self._nc, so it goes first
        self._nc = None
        try:
            if nc.is_connected:
                await asyncio.wait_for(nc.flush(), 2.0)
        except Exception as exc:  # flush failures are reported, the close goes on
            log.warning("nats: final flush failed: %s", exc)
        await nc.close()
        if service is not None:
            unregister_stats(service, self._collector)
        log.info(
            "nats: stopped (%s)", ", ".join(f"{k}={v}" for k, v in self.stats.to_dict().items())
        )

    # ------------------------------------------------------------------ telemetry in
    async def _on_message(self, msg: Msg) -> None:
        service = self.service
        if service is None:
            return
        vehicle_id = msg.subject.rsplit(".", 1)[-1]
        ack = ingest_message(service, "nats", msg.data, self.stats, vehicle_id, self.guard)
        if msg.reply:
            nc = self._nc
            try:
                if nc is None:
                    raise ConnectionError("transport stopped")
                await nc.publish(msg.reply, ack.to_json())
            except self._errors as exc:
                self.stats.acks_failed += 1
                log.debug("nats: ack to %s not sent: %s", msg.reply, exc)
            else:
                self.stats.acks += 1

    # ------------------------------------------------------------------ outputs
    def on_predictions(self, vehicle_id: str, predictions: list[Prediction]) -> None:
        """Queue one PredictionBatch on ``busenergy.predictions.<vehicle_id>``."""
        self._outbox.put(
            nats_subject("predictions", vehicle_id, self.prefix), encode_predictions(predictions)
        )

    def on_trip(self, summary: TripSummary) -> None:
        """Queue the trip event on ``busenergy.trips.<vehicle_id>``."""
        self._outbox.put(
            nats_subject("trips", summary.vehicle_id, self.prefix), encode_trip(summary)
        )

    def on_alert(self, alert: Alert) -> None:
        """Queue a re-scheduling alert (JSON) on ``busenergy.alerts.<vehicle_id>``."""
        self._outbox.put(
            nats_subject("alerts", alert.vehicle_id, self.prefix), encode_alert(alert)
        )

    async def _publish(self, subject: str, payload: bytes, qos: int) -> None:
        nc = self._nc
        if nc is None:
            raise ConnectionError("the NATS transport is stopped")
        await nc.publish(subject, payload)

    def health(self) -> dict[str, Any]:
        """The transport's state and counters (for ``/healthz``)."""
        return {"url": self.url, "connected": self.connected, **self.stats.to_dict()}


#: The transport class of this module (``busenergy serve`` builds it with the URL).
TRANSPORT = NatsTransport

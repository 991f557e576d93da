"""What the broker transports share: one telemetry message in, one ack out; an outbox.

- :func:`ingest_message`: decode a telemetry message, hand it to the service, and say
  what happened as an :class:`~busenergy.uplink.protocol.Ack` (never raises for bad input:
  a bad message is counted by ``service.reject`` and answered ``rejected``).
- :class:`Outbox`: the service calls its listeners synchronously on the event loop; a
  transport queues what to publish there and a task publishes it, counting what could
  not be published (queue full, broker away).
- :class:`TransportStats`: a transport's counters, also exported to the service's
  Prometheus registry by :class:`StatsCollector`.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

from busenergy.errors import BusEnergyError
from busenergy.uplink.protocol import REJECTED, UNAVAILABLE, Ack

if TYPE_CHECKING:
    from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

    from busenergy.planning.alerts import Alert
    from busenergy.records import Prediction, TripSummary
    from busenergy.service.core import FleetService
    from busenergy.service.security import DeadLetter, IngestGuard

log = logging.getLogger("busenergy.service.transports")


@dataclass
class TransportStats:
    """Counters of one broker transport since it was started.

    Attributes
    ----------
    messages : int
        Telemetry messages received [1].
    bad_messages : int
        Of those, messages that could not be decoded (answered ``rejected``) [1].
    unavailable : int
        Of those, messages the service could not take (answered ``unavailable``) [1].
    acks : int
        Acks sent [1].
    acks_failed : int
        Acks that could not be sent (the broker went away) [1].
    published : int
        Prediction and trip messages published [1].
    publish_failed : int
        Prediction and trip messages that could not be published (broker away) [1].
    dropped : int
        Prediction and trip messages dropped because the outbox was full [1].
    disconnects : int
        Times the broker connection was lost [1].
    reconnects : int
        Times it was established again [1].
    """

    messages: int = 0
    bad_messages: int = 0
    unavailable: int = 0
    acks: int = 0
    acks_failed: int = 0
    published: int = 0
    publish_failed: int = 0
    dropped: int = 0
    disconnects: int = 0
    reconnects: int = 0

    def to_dict(self) -> dict[str, int]:
        """The counters by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def not_published(self) -> int:
        """Outputs lost: failed plus dropped [1]."""
        return self.publish_failed + self.dropped


class StatsCollector:
    """Exports a transport's :class:`TransportStats` as ``busenergy_<transport>_*_total``.

    Parameters
    ----------
    transport : str
        ``nats`` or ``mqtt`` (one collector per transport and registry).
    stats : TransportStats
        Read at scrape time.
    connected : callable
        Whether the transport is connected now (``busenergy_<transport>_connected``).
    """

    def __init__(
        self, transport: str, stats: TransportStats, connected: Callable[[], bool]
    ) -> None:
        self.transport = transport
        self.stats = stats
        self.connected = connected

    def collect(self) -> Iterator[CounterMetricFamily | GaugeMetricFamily]:
        """The counters and the connection gauge."""
        from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

        for name, value in self.stats.to_dict().items():
            yield CounterMetricFamily(
                f"busenergy_{self.transport}_{name}",
                f"{self.transport} transport: {name.replace('_', ' ')}.",
                value=value,
            )
        yield GaugeMetricFamily(
            f"busenergy_{self.transport}_connected",
            f"1 while the {self.transport} transport is connected to its broker.",
            value=1.0 if self.connected() else 0.0,
        )


def register_stats(service: FleetService, collector: StatsCollector) -> bool:
    """Add ``collector`` to the service's registry (False when one is there already)."""
    registry: Any = getattr(getattr(service, "metrics", None), "registry", None)
    if registry is None:
        return False
    try:
        registry.register(collector)
    except ValueError:  # a collector of that transport is registered already
        return False
    return True


def unregister_stats(service: FleetService, collector: StatsCollector) -> None:
    """Remove ``collector`` from the service's registry (nothing when it is not there)."""
    registry: Any = getattr(getattr(service, "metrics", None), "registry", None)
    if registry is None:
        return
    try:
        registry.unregister(collector)
    except KeyError:
        return


def ingest_message(
    service: FleetService,
    transport: str,
    data: bytes,
    stats: TransportStats,
    topic_vehicle_id: str | None = None,
    guard: IngestGuard | None = None,
) -> Ack:
    """Screen and decode one telemetry message, submit it, and say what happened.

    Parameters
    ----------
    service : FleetService
        Where the batch goes.
    transport : str
        ``nats`` or ``mqtt`` (in the service's counters and logs).
    data : bytes
        The message: ``busenergy.v1.TelemetryBatch`` bytes.
    stats : TransportStats
        The transport's counters.
    topic_vehicle_id : str, optional
        The vehicle named by the subject or topic; a batch of another vehicle is rejected
        (it would be routed, and ordered, as the wrong bus).
    guard : IngestGuard, optional
        Size, plausibility and rate limits; refused messages become dead letters
        (:mod:`busenergy.service.security`). Default: the limits' defaults, no rate limit.

    Returns
    -------
    Ack
        The ingest's outcome, ``rejected`` for a message that is not a valid batch (it is
        counted by ``service.reject`` and the guard's dead letters), ``unavailable`` when
        the service cannot take it or the vehicle is over its rate (send again later).
    """
    from busenergy.wire import WireError, decode_batch

    guard = guard if guard is not None else _default_guard()
    stats.messages += 1
    where = f" on {transport} {topic_vehicle_id}" if topic_vehicle_id else ""

    def refuse(reason: str, error: str, vehicle_id: str = "") -> None:
        stats.bad_messages += 1
        service.reject(transport, f"{error}{where}")
        guard.refuse(transport, reason, error, data, topic_vehicle_id or vehicle_id)

    too_large = guard.check_size(len(data))
    if too_large is not None:
        refuse("too_large", too_large)
        return Ack(REJECTED, error=too_large)
    try:
        batch = decode_batch(data, max_bytes=guard.limits.max_message_bytes)
    except WireError as exc:
        refuse("malformed", str(exc))
        return Ack(REJECTED, error=str(exc))
    if topic_vehicle_id is not None and topic_vehicle_id != batch.vehicle_id:
        reason = (
            f"batch of vehicle {batch.vehicle_id!r} sent on the topic of {topic_vehicle_id!r}; "
            "send each vehicle's telemetry on its own subject/topic"
        )
        refuse("wrong_vehicle", reason, batch.vehicle_id)
        return Ack(REJECTED, batch.vehicle_id, batch.boot_id, batch.seq, reason)
    implausible = guard.check_batch(batch)
    if implausible is not None:
        refuse("implausible", implausible, batch.vehicle_id)
        return Ack(REJECTED, batch.vehicle_id, batch.boot_id, batch.seq, implausible)
    over = guard.admit(batch.vehicle_id, len(batch.samples))
    if over is not None:
        stats.unavailable += 1
        guard.refuse(transport, "rate_limited", over, data, batch.vehicle_id)
        return Ack(UNAVAILABLE, batch.vehicle_id, batch.boot_id, batch.seq, over)
    try:
        outcome = service.submit(batch, transport)
    except BusEnergyError as exc:  # the service is stopping
        stats.unavailable += 1
        return Ack(UNAVAILABLE, batch.vehicle_id, batch.boot_id, batch.seq, str(exc))
    except Exception as exc:  # a defect: logged with its traceback, the transport goes on
        stats.unavailable += 1
        log.exception(
            "%s: internal error on batch %s/%d of %s",
            transport,
            batch.boot_id,
            batch.seq,
            batch.vehicle_id,
        )
        return Ack(
            UNAVAILABLE, batch.vehicle_id, batch.boot_id, batch.seq, f"internal error: {exc}"
        )
    return Ack(outcome.value, batch.vehicle_id, batch.boot_id, batch.seq)


_DEFAULT_GUARD: list[IngestGuard] = []


def _default_guard() -> IngestGuard:
    """A guard with the default limits, for callers that give none (no sinks, no rate)."""
    if not _DEFAULT_GUARD:
        from busenergy.service.security import IngestGuard

        _DEFAULT_GUARD.append(IngestGuard())
    return _DEFAULT_GUARD[0]


def dead_letter_sink(
    transport: str, outbox: Outbox, target: Callable[[str], str], qos: int = 1
) -> Callable[[DeadLetter], None]:
    """A guard sink publishing the dead letters of ``transport`` (and of the HTTP ingest)
    through ``outbox`` on ``target(reason)``."""

    def sink(letter: DeadLetter) -> None:
        if letter.transport in (transport, "http", "ws"):
            outbox.put(target(letter.reason), letter.to_json(), qos)

    return sink


def encode_predictions(predictions: list[Prediction]) -> bytes:
    """A ``PredictionBatch`` holding ``predictions`` (the predictions subject's payload)."""
    from busenergy.wire import encode_prediction_batch

    return encode_prediction_batch(predictions)


def encode_trip(summary: TripSummary) -> bytes:
    """A ``PredictionBatch`` holding one trip event (the trips subject's payload)."""
    from busenergy.wire import encode_prediction_batch

    return encode_prediction_batch([], [summary])


def encode_alert(alert: Alert) -> bytes:
    """A re-scheduling alert as the alerts subject's payload: UTF-8 JSON, NaN as null
    (docs/formats.md "Alerts"; the protobuf schema has no alert message)."""
    from busenergy.service.stream import dumps

    return dumps(alert.to_dict()).encode("utf-8")


#: Publishes one message: (target subject or topic, payload, MQTT QoS).
PublishFn = Callable[[str, bytes, int], Awaitable[None]]


class Outbox:
    """Messages to publish, queued by synchronous listener calls, sent by one task.

    Parameters
    ----------
    name : str
        The transport (in log lines).
    stats : TransportStats
        Where ``published``, ``publish_failed`` and ``dropped`` are counted.
    capacity : int
        Most messages waiting; more are dropped and counted [1].
    errors : tuple of exception types
        What a failed publish raises (counted as ``publish_failed``, not raised).
    """

    def __init__(
        self,
        name: str,
        stats: TransportStats,
        capacity: int = 10_000,
        errors: tuple[type[BaseException], ...] = (OSError,),
    ) -> None:
        if capacity < 1:
            raise ValueError(f"outbox capacity must be >= 1 message, got {capacity}")
        self.name = name
        self.stats = stats
        self.capacity = capacity
        self.errors = errors
        self._queue: deque[tuple[str, bytes, int]] = deque()
        self._wake = asyncio.Event()
        self._idle = asyncio.Event()
        self._idle.set()
        self._task: asyncio.Task[None] | None = None
        self._warned_at = 0

    def __len__(self) -> int:
        return len(self._queue)

    def put(self, target: str, payload: bytes, qos: int = 0) -> None:
        """Queue one message (drop and count it when the outbox is full)."""
        if len(self._queue) >= self.capacity:
            self.stats.dropped += 1
            if self.stats.dropped >= 2 * self._warned_at:  # 1, 2, 4, 8, ... lines, not a flood
                self._warned_at = self.stats.dropped
                log.warning(
                    "%s: outbox full (%d messages): %d prediction/trip messages dropped so far",
                    self.name,
                    self.capacity,
                    self.stats.dropped,
                )
            return
        self._queue.append((target, payload, qos))
        self._idle.clear()
        self._wake.set()

    def start(self, publish: PublishFn) -> None:
        """Start the task that publishes with ``publish``."""
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(
                self._run(publish), name=f"busenergy-{self.name}-outbox"
            )

    async def _run(self, publish: PublishFn) -> None:
        queue = self._queue
        while True:
            await self._wake.wait()
            self._wake.clear()
            while queue:
                target, payload, qos = queue.popleft()
                try:
                    await publish(target, payload, qos)
                except self.errors as exc:
                    self.stats.publish_failed += 1
                    if self.stats.publish_failed >= 2 * self._warned_at:
                        self._warned_at = self.stats.publish_failed
                        log.warning(
                            "%s: could not publish on %s (%s); %d not published so far",
                            self.name,
                            target,
                            exc,
                            self.stats.publish_failed,
                        )
                else:
                    self.stats.published += 1
            self._idle.set()

    async def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until the queue is empty (False when ``timeout_s`` passed first)."""
        if self._task is None or self._task.done():
            return not self._queue
        try:
            await asyncio.wait_for(self._idle.wait(), timeout_s)
        except TimeoutError:
            return False
        return True

    async def stop(self, timeout_s: float = 5.0) -> None:
        """Publish what is queued (up to ``timeout_s``), then end the task."""
        await self.flush(timeout_s)
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            await asyncio.wait([task])
        if self._queue:
            self.stats.publish_failed += len(self._queue)
            log.warning(
                "%s: %d prediction/trip messages not published at stop",
                self.name,
                len(self._queue),
            )
            self._queue.clear()

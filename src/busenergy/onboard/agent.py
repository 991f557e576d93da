"""The on-board agent: source -> (engine) -> disk queue -> uplink, with outages survived.

Two modes (SYSTEM.md 1, GR-9: it runs locally on the on-board unit):

- ``engine``: the :class:`~busenergy.engine.VehicleEngine` runs on board (with its local
  store); predictions are thinned to one per ``prediction_interval_s`` of sample time
  (:class:`PredictionThinner`: the first of each trip, then the first at least that long
  after the last kept one) and sent with the trips that ended, one message per interval.
  :attr:`OnboardAgent.latest` holds the newest unthinned prediction for a local display.
- ``forward``: raw telemetry in one-second batches (``busenergy.wire.batching``'s rule),
  for a fleet service that runs the engine.

Everything goes through the :class:`~busenergy.onboard.queue.DiskQueue` (durable when
put); one sender task takes the queue's next message (in ``engine`` mode newest first,
then the backlog oldest first, so the dispatcher sees the present at once; in ``forward``
mode oldest first, because the service's engine needs raw samples in order and a newest
batch sent first would push the backlog out of its reorder window), sends it and deletes
it only after the uplink acknowledged it. A message
the receiver rejects for good (a non-transient ``UplinkError``) is moved aside in the
queue and counted, never retried. A failed send is retried with exponential backoff
(``backoff_initial_s`` doubling up to ``backoff_max_s``, +-20 % jitter), so a 2G outage
costs nothing but delay; a backlog over the queue's disk budget drops the oldest messages,
counted. When a finite source (a log,
a CSV) ends, the running trip is ended (abandoned, as in replay), the open batch is
flushed, and the sender keeps draining for up to ``drain_timeout_s``.
"""

from __future__ import annotations

import asyncio
import logging
import random
import uuid
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from busenergy.onboard.codec import Codec, wire_codec
from busenergy.onboard.queue import DiskQueue, QueueStats
from busenergy.onboard.sources import SampleSource
from busenergy.onboard.uplink import OnboardError, Uplink, UplinkError
from busenergy.records import Prediction, Sample, TripSummary

if TYPE_CHECKING:  # the engine (numpy, pandas) is imported by whoever makes one
    from busenergy.engine import VehicleEngine

log = logging.getLogger("busenergy.onboard")

#: Agent modes.
MODES: tuple[str, ...] = ("engine", "forward")

#: Times closer than this count as equal when thinning (float sample clocks) [s].
_TIME_EPS_S = 1e-3


@dataclass(frozen=True)
class AgentSettings:
    """How the agent thins, sends and retries.

    Attributes
    ----------
    prediction_interval_s : float
        Engine mode: at most one prediction per this much sample time [s].
    send_timeout_s : float
        A send not acknowledged within this counts as failed [s].
    backoff_initial_s, backoff_max_s : float
        Wait after the first failed send, and the longest wait [s].
    backoff_factor : float
        Each further failure multiplies the wait by this [1].
    drain_timeout_s : float
        After a finite source ends, keep sending the backlog for at most this long [s].
    idle_poll_s : float
        An idle sender looks at the queue at least this often [s].
    """

    prediction_interval_s: float = 1.0
    send_timeout_s: float = 30.0
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 60.0
    backoff_factor: float = 2.0
    drain_timeout_s: float = 30.0
    idle_poll_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "prediction_interval_s",
            "send_timeout_s",
            "backoff_initial_s",
            "backoff_max_s",
            "idle_poll_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be >= backoff_initial_s")
        if self.backoff_factor < 1:
            raise ValueError(f"backoff_factor must be >= 1, got {self.backoff_factor}")
        if self.drain_timeout_s < 0:
            raise ValueError(f"drain_timeout_s must be >= 0, got {self.drain_timeout_s}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AgentSettings:
        """Inverse of :meth:`to_dict` (unknown keys are an error)."""
        return cls(**data)


@dataclass
class AgentCounters:
    """What the agent did in this run.

    Attributes
    ----------
    samples : int
        Samples taken from the source [1].
    predictions : int
        Predictions the engine made (before thinning) [1].
    trips : int
        Trips that ended [1].
    queued : int
        Messages put in the queue [1].
    sent : int
        Messages the uplink acknowledged [1].
    retried : int
        Failed send attempts (each retried later) [1].
    dropped : int
        Messages the queue dropped over its disk budget [1].
    rejected : int
        Messages the receiver refused for good, moved aside in the queue [1].
    bytes_sent : int
        Payload bytes acknowledged [bytes].
    """

    samples: int = 0
    predictions: int = 0
    trips: int = 0
    queued: int = 0
    sent: int = 0
    retried: int = 0
    dropped: int = 0
    rejected: int = 0
    bytes_sent: int = 0

    def to_dict(self) -> dict[str, int]:
        """Counter name -> count."""
        return asdict(self)


class PredictionThinner:
    """Keeps the first prediction of each trip, then one per ``interval_s`` of sample time.

    Parameters
    ----------
    interval_s : float
        Minimum sample time between kept predictions of a trip [s].
    """

    def __init__(self, interval_s: float = 1.0) -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s}")
        self.interval_s = interval_s
        self._trip = ""
        self._last_s = 0.0

    def keep(self, pred: Prediction) -> bool:
        """Whether to send this prediction."""
        if pred.trip != self._trip or pred.time - self._last_s >= self.interval_s - _TIME_EPS_S:
            self._trip = pred.trip
            self._last_s = pred.time
            return True
        return False


def thin(predictions: list[Prediction], interval_s: float = 1.0) -> list[Prediction]:
    """The predictions :class:`PredictionThinner` keeps, in order."""
    t = PredictionThinner(interval_s)
    return [p for p in predictions if t.keep(p)]


def new_boot_id() -> str:
    """A fresh boot id: 16 hex digits, random."""
    return uuid.uuid4().hex[:16]


@dataclass
class _Backoff:
    initial_s: float
    max_s: float
    factor: float
    rng: random.Random
    current_s: float = field(init=False)

    def __post_init__(self) -> None:
        self.current_s = self.initial_s

    def next_s(self) -> float:
        wait = self.current_s * self.rng.uniform(0.8, 1.2)
        self.current_s = min(self.current_s * self.factor, self.max_s)
        return min(wait, self.max_s)

    def reset(self) -> None:
        self.current_s = self.initial_s


class OnboardAgent:
    """Runs one bus: samples in, messages out through a durable queue.

    Parameters
    ----------
    source : SampleSource
        Samples of one vehicle, in time order.
    uplink : Uplink
        The link to the cloud (closed when :meth:`run` ends).
    queue : DiskQueue
        The store-and-forward queue (left open: the caller owns it).
    mode : str
        ``engine`` or ``forward``.
    engine : VehicleEngine, optional
        Required in engine mode: the vehicle's engine on its local store.
    settings : AgentSettings, optional
        Thinning, timeouts and backoff.
    codec : Codec, optional
        Records to bytes (default: :func:`~busenergy.onboard.codec.wire_codec`).
    boot_id : str, optional
        This run's boot id (default: a random one).
    seed : int, optional
        Seed of the backoff jitter.
    """

    def __init__(
        self,
        source: SampleSource,
        uplink: Uplink,
        queue: DiskQueue,
        mode: str = "engine",
        engine: VehicleEngine | None = None,
        settings: AgentSettings | None = None,
        codec: Codec | None = None,
        boot_id: str | None = None,
        seed: int | None = None,
    ) -> None:
        if mode not in MODES:
            raise OnboardError(f"unknown mode {mode!r}; use one of: {', '.join(MODES)}")
        if mode == "engine" and engine is None:
            raise OnboardError("engine mode needs an engine (routes and a local store)")
        if engine is not None and engine.vehicle_id != source.vehicle_id:
            raise OnboardError(
                f"the engine is vehicle {engine.vehicle_id!r} but the source is "
                f"{source.vehicle_id!r}; give both the same --vehicle-id"
            )
        self.source = source
        self.uplink = uplink
        self.queue = queue
        self.mode = mode
        self.engine = engine
        self.settings = settings or AgentSettings()
        self.codec = codec if codec is not None else wire_codec()
        self.boot_id = boot_id or new_boot_id()
        self.vehicle_id = source.vehicle_id
        self.counters = AgentCounters()
        self.latest: Prediction | None = None
        self.latest_trip: TripSummary | None = None
        self._thinner = PredictionThinner(self.settings.prediction_interval_s)
        self._pending: list[Prediction] = []
        self._seq = {"telemetry": 0, "predictions": 0, "trips": 0}
        self._batcher: Any = None
        if mode == "forward":
            from busenergy.wire.batching import SecondBatcher

            self._batcher = SecondBatcher(self.boot_id, source.columns)
        s = self.settings
        self._backoff = _Backoff(
            s.backoff_initial_s, s.backoff_max_s, s.backoff_factor, random.Random(seed)
        )
        self._wake = asyncio.Event()
        self._producing = True
        self._dropped_at_start = queue.dropped
        self.link_up = False

    # ------------------------------------------------------------------ run
    async def run(self) -> AgentCounters:
        """Take every sample of the source, then drain the queue; returns the counters."""
        sender = asyncio.create_task(self._send_loop(), name="busenergy-onboard-sender")
        try:
            async for sample in self.source.samples():
                await self._on_sample(sample)
                if sender.done():  # the sender died of a bug: stop, and raise it below
                    break
            if not sender.done():
                await self._end_of_stream()
            self._producing = False
            self._wake.set()
            try:
                await asyncio.wait_for(asyncio.shield(sender), self.settings.drain_timeout_s)
            except TimeoutError:
                left = len(self.queue)
                log.warning(
                    "stopped with %d messages still queued in %s; they are sent at the next start",
                    left,
                    self.queue.path,
                )
        finally:
            if not sender.done():
                sender.cancel()
            try:
                await sender
            except asyncio.CancelledError:
                pass
            finally:
                self.counters.dropped = self.queue.dropped - self._dropped_at_start
                await self.uplink.close()
        return self.counters

    def stop(self) -> None:
        """Stop taking samples (SIGTERM): the agent then flushes and drains as at the end."""
        self.source.stop()

    def state(self) -> dict[str, Any]:
        """What a local display shows: latest prediction, trip state, link, counters, queue."""
        latest = self.latest
        on_trip = self.engine is not None and self.engine.trip is not None
        stats: QueueStats = self.queue.stats()
        return {
            "vehicle_id": self.vehicle_id,
            "mode": self.mode,
            "state": "on_trip" if on_trip else "idle",
            "prediction": latest.to_dict() if latest is not None and on_trip else None,
            "last_trip": self.latest_trip.to_dict() if self.latest_trip is not None else None,
            "link_up": self.link_up,
            "queued_messages": stats.messages,
            "queued_bytes": stats.bytes,
            "counters": self.counters.to_dict(),
        }

    # ------------------------------------------------------------------ producing
    async def _on_sample(self, sample: Sample) -> None:
        self.counters.samples += 1
        if self.mode == "forward":
            batch = self._batcher.push(sample)
            if batch is not None:
                await self._put("telemetry", self.codec.encode_batch(batch), batch.seq)
            return
        eng = self.engine
        if eng is None:  # guarded in __init__
            raise OnboardError("engine mode needs an engine")
        pred = eng.step_sample(sample)
        if pred is not None:
            self.counters.predictions += 1
            self.latest = pred
            if self._thinner.keep(pred):
                self._pending.append(pred)
        if self._pending or eng.completed:
            await self._send_predictions()

    async def _send_predictions(self) -> None:
        if self._pending:
            preds, self._pending = self._pending, []
            seq = self._seq["predictions"]
            await self._put("predictions", self.codec.encode_predictions(preds), seq)
        eng = self.engine
        if eng is not None and eng.completed:
            trips = list(eng.completed)
            eng.completed.clear()
            self.counters.trips += len(trips)
            self.latest_trip = trips[-1]
            await self._put("trips", self.codec.encode_trips(trips), self._seq["trips"])

    async def _end_of_stream(self) -> None:
        if self.mode == "forward":
            batch = self._batcher.flush()
            if batch is not None:
                await self._put("telemetry", self.codec.encode_batch(batch), batch.seq)
            return
        if self.engine is not None:
            self.engine.finish()
        await self._send_predictions()

    async def _put(self, kind: str, payload: bytes, seq: int) -> None:
        await asyncio.to_thread(self.queue.put, kind, self.vehicle_id, self.boot_id, seq, payload)
        self._seq[kind] = seq + 1
        self.counters.queued += 1
        self._wake.set()

    # ------------------------------------------------------------------ sending
    async def _send_loop(self) -> None:
        s = self.settings
        c = self.counters
        while True:
            self._wake.clear()
            msg = await asyncio.to_thread(self.queue.next)
            if msg is None:
                if not self._producing:
                    return
                try:
                    await asyncio.wait_for(self._wake.wait(), s.idle_poll_s)
                except TimeoutError:
                    pass
                continue
            try:
                await asyncio.wait_for(
                    self.uplink.send(msg.kind, msg.vehicle_id, msg.payload), s.send_timeout_s
                )
            except UplinkError as exc:
                if not exc.transient:  # refused for good: a resend cannot help
                    await asyncio.to_thread(self.queue.reject, msg.id, str(exc))
                    c.rejected += 1
                    continue
                await self._failed(exc)
                continue
            except (TimeoutError, ConnectionError) as exc:
                await self._failed(exc)
                continue
            await asyncio.to_thread(self.queue.ack, msg.id)
            self.link_up = True
            self._backoff.reset()
            c.sent += 1
            c.bytes_sent += len(msg.payload)

    async def _failed(self, exc: BaseException) -> None:
        c = self.counters
        c.retried += 1
        wait = self._backoff.next_s()
        if self.link_up or c.retried == 1:  # log the change, not every retry
            log.warning("uplink failed (%s); %d queued, retrying", exc, len(self.queue))
        self.link_up = False
        await asyncio.sleep(wait)

"""The event hub: predictions and trip events fanned out to live subscribers.

Every event gets a monotonic id and is kept in a ring of the last ``ring_size`` events, so
a client that lost its stream resumes after the last id it saw (SSE ``Last-Event-ID``).
A subscriber filters by vehicle, route and kind, and may thin predictions to one per
``min_interval_s`` of sample time per bus. A subscriber that does not keep up is never
waited for: when its queue is full it is closed (``overflowed``), so one slow display
cannot slow the fleet; it reconnects and resumes from its last id.

Runs on the service's event loop (not thread-safe by design: everything that publishes
runs on that loop).
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field

from busenergy.planning.alerts import Alert
from busenergy.records import Prediction, TripSummary

#: Event kinds on the stream (``alert``: re-scheduling messages, busenergy.service.planning).
EVENT_KINDS: tuple[str, ...] = ("prediction", "trip", "alert")


@dataclass(frozen=True, slots=True)
class Event:
    """One stream event.

    Attributes
    ----------
    id : int
        Monotonic event id within this service run [1].
    kind : str
        ``prediction``, ``trip`` or ``alert``.
    data : Prediction, TripSummary or Alert
        The payload.
    """

    id: int
    kind: str
    data: Prediction | TripSummary | Alert

    @property
    def vehicle_id(self) -> str:
        return self.data.vehicle_id

    @property
    def route_id(self) -> str:
        return self.data.route_id


@dataclass
class Subscription:
    """One subscriber's filtered, bounded view of the stream (async-iterable).

    Attributes
    ----------
    vehicle_ids, route_ids : frozenset of str or None
        Only events of these vehicles / routes (None: all).
    kinds : frozenset of str
        Event kinds wanted.
    min_interval_s : float
        At most one prediction per vehicle per this much sample time (0: every one) [s].
    gap : bool
        True when a resume asked for events older than the ring still holds.
    """

    vehicle_ids: frozenset[str] | None
    route_ids: frozenset[str] | None
    kinds: frozenset[str]
    min_interval_s: float
    queue: asyncio.Queue[Event | None]
    gap: bool = False
    overflowed: bool = False
    _last_time: dict[str, float] = field(default_factory=dict)

    def wants(self, event: Event) -> bool:
        """Whether the event passes this subscription's filters (and thinning)."""
        if event.kind not in self.kinds:
            return False
        data = event.data
        if self.vehicle_ids is not None and data.vehicle_id not in self.vehicle_ids:
            return False
        if self.route_ids is not None and data.route_id not in self.route_ids:
            return False
        if self.min_interval_s > 0.0 and isinstance(data, Prediction):
            last = self._last_time.get(data.vehicle_id)
            if last is not None and data.time - last < self.min_interval_s:
                return False
            self._last_time[data.vehicle_id] = data.time
        return True

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> Event:
        item = await self.queue.get()
        if item is None:
            raise StopAsyncIteration
        return item

    async def get(self, timeout_s: float) -> Event | None:
        """The next event, or None after ``timeout_s`` without one (raises when closed)."""
        try:
            item = await asyncio.wait_for(self.queue.get(), timeout_s)
        except TimeoutError:
            return None
        if item is None:
            raise StopAsyncIteration
        return item


class EventHub:
    """Assigns event ids, keeps the resume ring, fans events out to subscriptions.

    Parameters
    ----------
    ring_size : int
        Events kept for resuming [1].
    queue_size : int
        Events a subscriber may have waiting before it is closed as too slow [1].
    """

    def __init__(self, ring_size: int = 20_000, queue_size: int = 5_000) -> None:
        if ring_size < 1 or queue_size < 1:
            raise ValueError("ring_size and queue_size must be >= 1")
        self.ring: deque[Event] = deque(maxlen=ring_size)
        self.queue_size = queue_size
        self.last_id = 0
        self.subscriptions: list[Subscription] = []
        self.overflowed_total = 0

    def publish(self, kind: str, data: Prediction | TripSummary | Alert) -> Event:
        """Make an event of ``data``, keep it in the ring and hand it to every subscriber."""
        self.last_id += 1
        event = Event(self.last_id, kind, data)
        self.ring.append(event)
        for sub in self.subscriptions:
            if sub.wants(event):
                self._put(sub, event)
        return event

    def publish_many(self, kind: str, items: Iterable[Prediction | TripSummary]) -> None:
        """:meth:`publish` for each item."""
        for item in items:
            self.publish(kind, item)

    def subscribe(
        self,
        vehicle_ids: Iterable[str] | None = None,
        route_ids: Iterable[str] | None = None,
        kinds: Iterable[str] = EVENT_KINDS,
        min_interval_s: float = 0.0,
        last_event_id: int | None = None,
    ) -> Subscription:
        """A new subscription; with ``last_event_id``, the ring's later events come first."""
        wanted = frozenset(kinds)
        unknown = wanted - set(EVENT_KINDS)
        if unknown:
            raise ValueError(
                f"unknown event kinds {sorted(unknown)}; known: {', '.join(EVENT_KINDS)}"
            )
        if not min_interval_s >= 0.0:
            raise ValueError(f"min_interval_s must be >= 0, got {min_interval_s}")
        sub = Subscription(
            frozenset(vehicle_ids) if vehicle_ids is not None else None,
            frozenset(route_ids) if route_ids is not None else None,
            wanted,
            float(min_interval_s),
            asyncio.Queue(maxsize=self.queue_size),
        )
        if last_event_id is not None and last_event_id < self.last_id:
            oldest = self.ring[0].id if self.ring else self.last_id + 1
            sub.gap = last_event_id + 1 < oldest
            for event in self.ring:
                if event.id > last_event_id and sub.wants(event):
                    self._put(sub, event)
        self.subscriptions.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """Stop delivering to ``sub`` (idempotent)."""
        if sub in self.subscriptions:
            self.subscriptions.remove(sub)

    def close(self) -> None:
        """End every subscription (service shutdown)."""
        for sub in list(self.subscriptions):
            self._end(sub)
        self.subscriptions.clear()

    def _put(self, sub: Subscription, event: Event) -> None:
        try:
            sub.queue.put_nowait(event)
        except asyncio.QueueFull:
            sub.overflowed = True
            self.overflowed_total += 1
            self.unsubscribe(sub)
            self._end(sub)

    @staticmethod
    def _end(sub: Subscription) -> None:
        # make room for the end marker: the subscriber sees it after what it already has
        if sub.queue.full():
            sub.queue.get_nowait()
        sub.queue.put_nowait(None)

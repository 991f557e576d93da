"""The Server-Sent Events stream (``GET /api/stream``): hub events as ``text/event-stream``.

What a client gets, in order:

1. ``retry: <ms>`` (how long a browser's EventSource waits before reconnecting);
2. on a fresh connection (no ``Last-Event-ID``), the **snapshot**: every matching vehicle's
   latest prediction of its running trip, as ``prediction`` events carrying the id of the
   newest event at connection time (so a client that reconnects right after the snapshot
   resumes from there and gets exactly what it missed);
3. on a resumed connection (``Last-Event-ID`` header, or the ``last_event_id`` query
   parameter), instead the events after that id still in the hub's ring; when the ring no
   longer reaches back that far, a ``: gap`` comment first and then the snapshot, so the
   client's state is whole again (an id newer than the service's newest, from an earlier
   run of the service, counts as a fresh connection);
4. the live events: ``event: prediction`` (the predictions CSV's fields and extras) and
   ``event: trip`` when a trip ends (the trips CSV's columns and extras), each with its
   ``id:``; data is one line of JSON, NaN as ``null``;
5. ``: keep-alive`` comments when nothing happened for ``keepalive_s``.

A client too slow to keep up is dropped by the hub (its queue overflowed): the stream ends
with a ``: overflow`` comment and the client reconnects with its last id. The stream also
ends when the service stops.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from collections.abc import AsyncIterator, Callable, Iterable
from typing import Any

from busenergy.planning.alerts import Alert
from busenergy.records import Prediction, TripSummary
from busenergy.service.core import FleetService
from busenergy.service.hub import Event, Subscription

#: Encoded events kept for other subscribers of the same event [1].
ENCODED_CACHE: int = 4096


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, infinity) replaced by None, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def dumps(value: Any) -> str:
    """Compact JSON of ``value`` with NaN as null (strict JSON, no ``NaN`` token)."""
    return json.dumps(json_safe(value), separators=(",", ":"), allow_nan=False)


def record_json(data: Prediction | TripSummary | Alert) -> dict[str, Any]:
    """A prediction, trip or alert as the API's JSON object (the wire's JSON mapping)."""
    from busenergy.wire import prediction_to_json, trip_to_json

    if isinstance(data, Alert):
        return data.to_dict()
    if isinstance(data, Prediction):
        return prediction_to_json(data)
    return trip_to_json(data)


class EventEncoder:
    """SSE text of hub events, each encoded once however many clients receive it."""

    def __init__(self, size: int = ENCODED_CACHE) -> None:
        self.size = size
        self._cache: OrderedDict[int, str] = OrderedDict()

    def encode(self, event: Event) -> str:
        """``id:``, ``event:`` and ``data:`` lines of one event, with the blank line."""
        text = self._cache.get(event.id)
        if text is None:
            text = frame(event.kind, record_json(event.data), event.id)
            self._cache[event.id] = text
            if len(self._cache) > self.size:
                self._cache.popitem(last=False)
        return text


def frame(kind: str, data: dict[str, Any], event_id: int | None) -> str:
    """One SSE frame (JSON data on one line)."""
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {kind}\ndata: {dumps(data)}\n\n"


def snapshot_frames(
    service: FleetService,
    vehicle_ids: frozenset[str] | None,
    route_ids: frozenset[str] | None,
    event_id: int,
) -> list[str]:
    """The snapshot: every matching vehicle's latest prediction, as ``prediction`` frames."""
    out = []
    for status in service.vehicles():
        p = status.prediction
        if p is None:
            continue
        if vehicle_ids is not None and p.vehicle_id not in vehicle_ids:
            continue
        if route_ids is not None and p.route_id not in route_ids:
            continue
        out.append(frame("prediction", record_json(p), event_id))
    return out


async def event_stream(
    sub: Subscription,
    first: Iterable[str],
    encoder: EventEncoder,
    keepalive_s: float,
    max_chunk: int,
    on_end: Callable[[], None],
) -> AsyncIterator[str]:
    """The stream's text: ``first`` frames, then the subscription's events as they come.

    Events already waiting are sent together (up to ``max_chunk`` per write), so a busy
    stream costs one write per burst, not one per event. ``on_end`` runs however the stream
    ends (client gone, overflow, service stopping).
    """
    try:
        head = "".join(first)
        if head:
            yield head
        queue = sub.queue
        while True:
            try:
                event = await sub.get(keepalive_s)
            except StopAsyncIteration:
                break
            if event is None:
                yield ": keep-alive\n\n"
                continue
            parts = [encoder.encode(event)]
            ended = False
            while len(parts) < max_chunk and not queue.empty():
                item = queue.get_nowait()
                if item is None:
                    ended = True
                    break
                parts.append(encoder.encode(item))
            yield "".join(parts)
            if ended:
                break
        if sub.overflowed:
            yield ": overflow: this client fell too far behind; reconnect with Last-Event-ID\n\n"
    finally:
        on_end()


__all__ = [
    "EventEncoder",
    "dumps",
    "event_stream",
    "frame",
    "json_safe",
    "record_json",
    "snapshot_frames",
]

"""The fleet service's HTTP API (CONTRACT.md "Live service"), built by :func:`create_app`.

=========================================  =================================================
endpoint                                   what it does
=========================================  =================================================
``GET /healthz``                           counters and state (:meth:`FleetService.health`)
``GET /api/vehicles``                      every vehicle (``?route_id=`` filters)
``GET /api/vehicles/{vehicle_id}``         one vehicle; 404 for an unknown one
``GET /api/trips``                         stored trips; ``vehicle_id``, ``route_id``,
                                           ``status`` filters, ``limit`` (newest N)
``GET /api/stream``                        Server-Sent Events (:mod:`busenergy.service.stream`)
``GET /metrics``                           Prometheus text format
``GET /openapi.json``                      this API's OpenAPI schema (``/docs`` renders it)
``GET /gtfs-rt/vehicle-positions``         GTFS-Realtime VehiclePositions (protobuf;
                                           ``?format=json`` for a readable view)
``POST /api/telemetry``                    one telemetry batch, protobuf or JSON -> 202
``WS /api/telemetry/ws``                   one batch per message (binary protobuf, text
                                           JSON), each answered with an ack
``GET /``                                  a minimal page listing the vehicles
=========================================  =================================================

The app knows no socket and creates nothing at import time (STYLE.md "Services"): the
service is injected, and every handler runs on the service's event loop (``async def``:
the service is not thread-safe by design). Bad telemetry is answered with a 4xx and a
one-line ``detail`` message, counted through :meth:`FleetService.reject`, and the service
goes on.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from fastapi import FastAPI, Header, HTTPException, Query, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response, StreamingResponse
from starlette.background import BackgroundTask
from starlette.websockets import WebSocketDisconnect

from busenergy import __version__
from busenergy.errors import BusEnergyError
from busenergy.records import TelemetryBatch
from busenergy.service.core import FleetService
from busenergy.service.hub import EVENT_KINDS
from busenergy.service.metrics import CONTENT_TYPE as METRICS_CONTENT_TYPE
from busenergy.service.schemas import (
    ErrorModel,
    HealthModel,
    IngestAck,
    IngestRefusal,
    TripModel,
    VehicleModel,
)
from busenergy.service.security import ApiTokens, IngestGuard, TokenGuard, attach_guard
from busenergy.service.stream import (
    EventEncoder,
    dumps,
    event_stream,
    snapshot_frames,
)
from busenergy.uplink.protocol import REJECTED, UNAVAILABLE, Ack

#: Content types the ingest reads as a protobuf ``busenergy.v1.TelemetryBatch``.
PROTOBUF_TYPES: frozenset[str] = frozenset(
    {"application/x-protobuf", "application/protobuf", "application/octet-stream"}
)
#: Content type of the GTFS-Realtime feed.
GTFS_RT_CONTENT_TYPE = "application/x-protobuf"
#: Trip statuses of the trips CSV.
TRIP_STATUSES: tuple[str, ...] = ("complete", "abandoned")


@dataclass(frozen=True)
class ApiSettings:
    """Settings of the HTTP API, validated once at start-up.

    Attributes
    ----------
    max_body_bytes : int
        Largest telemetry message taken over HTTP or WebSocket [bytes].
    keepalive_s : float
        A stream with no event for this long gets a keep-alive comment [s].
    retry_ms : int
        Reconnection delay the stream advises clients (SSE ``retry:``) [ms].
    stream_chunk : int
        Most events written to a stream client at once [1].
    """

    max_body_bytes: int = 1 << 20
    keepalive_s: float = 15.0
    retry_ms: int = 2000
    stream_chunk: int = 500

    def __post_init__(self) -> None:
        if self.max_body_bytes < 1024:
            raise ValueError(f"max_body_bytes must be >= 1024 bytes, got {self.max_body_bytes}")
        if not self.keepalive_s > 0.0:
            raise ValueError(f"keepalive_s must be > 0 s, got {self.keepalive_s}")
        if self.retry_ms < 0 or self.stream_chunk < 1:
            raise ValueError("retry_ms must be >= 0 and stream_chunk >= 1")


class BadMessage(Exception):
    """A telemetry message that cannot be taken: HTTP status and a one-line reason."""

    def __init__(self, status: int, reason: str) -> None:
        if len(reason) > MAX_REASON_CHARS:  # a reason that quotes a long input, cut
            cut = len(reason) - MAX_REASON_CHARS
            reason = f"{reason[:MAX_REASON_CHARS]}... ({cut} more characters)"
        super().__init__(reason)
        self.status = status
        self.reason = reason


#: Longest reason an ingest refusal gives, in characters [1].
MAX_REASON_CHARS = 500


def _json(content: Any, status_code: int = 200) -> Response:
    """Strict JSON (NaN as null), compact."""
    return Response(dumps(content), status_code=status_code, media_type="application/json")


def _split(values: Iterable[str] | None) -> frozenset[str] | None:
    """Repeated and comma-separated query values as one set (None: no filter)."""
    if not values:
        return None
    out = frozenset(v.strip() for item in values for v in item.split(",") if v.strip())
    return out or None


def _media_type(request_type: str | None) -> str:
    return (request_type or "").split(";", 1)[0].strip().lower()


def decode_message(body: bytes, kind: Literal["protobuf", "json"], limit: int) -> TelemetryBatch:
    """Decode one telemetry message; :class:`BadMessage` (400/413) when it cannot be taken."""
    from busenergy.uplink.protocol import UplinkError, check_vehicle_id
    from busenergy.wire import WireError, batch_from_json, decode_batch

    if len(body) > limit:
        raise BadMessage(413, f"message of {len(body)} bytes exceeds the limit of {limit} bytes")
    try:
        if kind == "protobuf":
            batch = decode_batch(body, max_bytes=limit)
        else:
            try:
                data = json.loads(body)
            except (ValueError, RecursionError) as exc:
                raise BadMessage(400, f"body is not JSON: {exc}") from None
            if not isinstance(data, dict):
                kind_of = type(data).__name__
                raise BadMessage(400, f"a JSON telemetry batch is an object, got {kind_of}")
            batch = batch_from_json(data)
    except WireError as exc:
        raise BadMessage(400, str(exc)) from None
    except ValueError as exc:  # a record that cannot be made (e.g. negative seq)
        raise BadMessage(400, f"invalid telemetry batch: {exc}") from None
    # the bus's predictions go out on busenergy.predictions.<vehicle_id> (CONTRACT.md), as its
    # telemetry comes in on the brokers: an id with '.', '/', a wildcard, a blank or NUL
    # names no subject or topic (it was taken over HTTP, bad-input sweep)
    try:
        check_vehicle_id(batch.vehicle_id)
    except UplinkError as exc:
        raise BadMessage(400, str(exc)) from None
    return batch


async def _read_body(request: Request, limit: int) -> bytes:
    """The request body, refusing (413) to read more than ``limit`` bytes."""
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            size = int(declared)
        except ValueError:
            raise BadMessage(400, f"Content-Length {declared!r} is not a number") from None
        if size > limit:
            raise BadMessage(413, f"body of {size} bytes exceeds the limit of {limit} bytes")
    chunks: list[bytes] = []
    total = 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit:
            raise BadMessage(413, f"body exceeds the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def _ack(batch: TelemetryBatch, outcome: str) -> dict[str, Any]:
    """The ingest's answer: the broker transports' ack (busenergy.uplink.protocol) and the
    number of samples."""
    out = Ack(outcome, batch.vehicle_id, batch.boot_id, batch.seq).to_dict()
    out["samples"] = len(batch.samples)
    return out


def _refusal(reason: str, status: int, batch: TelemetryBatch | None = None) -> dict[str, Any]:
    """An error answer of the ingest: ``detail`` (as every error of the API) and the ack
    fields, ``outcome`` ``rejected`` (bad message) or ``unavailable`` (service stopping)."""
    outcome = UNAVAILABLE if status >= 500 or status == 429 else REJECTED
    if batch is None:
        ack = Ack(outcome, error=reason)
    else:
        ack = Ack(outcome, batch.vehicle_id, batch.boot_id, batch.seq, reason)
    return {"detail": reason, **ack.to_dict(), "status": status}


_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": IngestRefusal, "description": "Malformed message or unknown wire version."},
    401: {"model": ErrorModel, "description": "No token, and a write token is configured."},
    403: {"model": ErrorModel, "description": "A token that is not the write token."},
    413: {"model": IngestRefusal, "description": "Message larger than the service's limit."},
    415: {"model": IngestRefusal, "description": "Content type neither protobuf nor JSON."},
    429: {"model": IngestRefusal, "description": "The vehicle is over its rate limit."},
    503: {"model": IngestRefusal, "description": "The service is stopping."},
}


def _json_batch_schema() -> dict[str, Any]:
    """The JSON telemetry batch (busenergy.wire.json_mapping) as a JSON Schema."""
    from busenergy.service.security import MAX_TIME_S
    from busenergy.wire import MAX_SAMPLES
    from busenergy.wire.telemetry import CHANNELS

    number_or_null = {"type": ["number", "null"]}
    sample = {
        "type": "object",
        "required": ["time"],
        "additionalProperties": False,
        "properties": {
            "time": {"type": "number", "minimum": 0, "maximum": MAX_TIME_S},
            "route_id": {"type": "string"},
            **{name: number_or_null for name in CHANNELS},
        },
    }
    return {
        "type": "object",
        "required": ["vehicle_id", "boot_id", "seq", "samples"],
        "properties": {
            "vehicle_id": {"type": "string", "minLength": 1, "pattern": "^[A-Za-z0-9_-]+$"},
            "boot_id": {"type": "string"},
            "seq": {"type": "integer", "minimum": 0},
            "route_id": {"type": "string"},
            "samples": {"type": "array", "maxItems": MAX_SAMPLES, "items": sample},
        },
    }


_TELEMETRY_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "One telemetry batch: a protobuf busenergy.v1.TelemetryBatch "
        "(proto/busenergy/v1/telemetry.proto) or its JSON mapping (busenergy.wire); its "
        "samples in time order, within IngestLimits.max_batch_span_s of each other.",
        "content": {
            "application/x-protobuf": {"schema": {"type": "string", "format": "binary"}},
            "application/json": {"schema": _json_batch_schema()},
        },
    }
}


def create_app(
    service: FleetService,
    settings: ApiSettings | None = None,
    guard: IngestGuard | None = None,
    tokens: ApiTokens | None = None,
) -> FastAPI:
    """The HTTP API of ``service``.

    Parameters
    ----------
    service : FleetService
        The fleet service the API shows and feeds.
    settings : ApiSettings, optional
        Body limit, stream keep-alive and chunking.
    guard : IngestGuard, optional
        Plausibility and rate limits of the HTTP ingest, and its dead letters (shared with
        the broker transports; default: one of the API's own, no rate limit).
    tokens : ApiTokens, optional
        Read and write tokens (:mod:`busenergy.service.security`; default: open).

    Returns
    -------
    FastAPI
        The ASGI app; serve it with uvicorn (:func:`busenergy.service.run.run_service`).
    """
    cfg = settings or ApiSettings()
    encoder = EventEncoder()
    app = FastAPI(
        title="busenergy fleet service",
        version=__version__,
        description="Live trip-energy predictions of battery-electric buses "
        "(CONTRACT.md 'Live service'). Field names as in the predictions and trips CSVs; "
        "times in seconds; unknown values are null.",
    )
    app.state.service = service
    app.state.settings = cfg
    guard = guard if guard is not None else IngestGuard()
    app.state.guard = guard
    attach_guard(service, guard)  # busenergy_deadletter_total in /metrics
    if tokens is not None and tokens.enabled:
        app.add_middleware(TokenGuard, tokens=tokens)

    def refuse(transport: str, exc: BadMessage, body: bytes) -> None:
        service.reject(transport, exc.reason)
        reason = {413: "too_large"}.get(exc.status, "malformed")
        guard.refuse(transport, reason, exc.reason, body)

    def screen(transport: str, batch: TelemetryBatch, body: bytes) -> BadMessage | None:
        """Plausibility (400) and the vehicle's rate (429) of a decoded batch."""
        implausible = guard.check_batch(batch)
        if implausible is not None:
            service.reject(transport, implausible)
            guard.refuse(transport, "implausible", implausible, body, batch.vehicle_id)
            return BadMessage(400, implausible)
        over = guard.admit(batch.vehicle_id, len(batch.samples))
        if over is not None:
            guard.refuse(transport, "rate_limited", over, body, batch.vehicle_id)
            return BadMessage(429, over)
        return None

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> Response:
        lines = []
        for err in exc.errors():
            where = ".".join(str(p) for p in err.get("loc", ()) if p not in ("query", "path"))
            lines.append(f"{where}: {err.get('msg', 'invalid')}")
        return _json({"detail": "; ".join(lines), "errors": exc.errors()}, 422)

    # ------------------------------------------------------------ state and queries
    @app.get("/healthz", response_model=HealthModel, tags=["service"])
    async def healthz() -> Response:
        """Counters and state of the service: samples received and processed, vehicles,
        batches by outcome, bad messages, store errors."""
        return _json(service.health())

    @app.get("/api/vehicles", response_model=list[VehicleModel], tags=["vehicles"])
    async def vehicles(
        route_id: Annotated[
            list[str] | None, Query(description="Only these routes (repeat or comma-separate).")
        ] = None,
    ) -> Response:
        """Every vehicle seen: identity, state, latest position and latest prediction."""
        routes = _split(route_id)
        found = service.vehicles()
        if routes is not None:
            found = [v for v in found if v.route_id in routes]
        return _json([v.to_dict() for v in found])

    @app.get(
        "/api/vehicles/{vehicle_id}",
        response_model=VehicleModel,
        responses={404: {"model": ErrorModel, "description": "Unknown vehicle."}},
        tags=["vehicles"],
    )
    async def vehicle(vehicle_id: str) -> Response:
        """One vehicle; 404 when the service has not seen it."""
        status = service.vehicle(vehicle_id)
        if status is None:
            known = [v.vehicle_id for v in service.vehicles()]
            shown = ", ".join(known[:20]) + (", ..." if len(known) > 20 else "")
            raise HTTPException(
                404, f"unknown vehicle {vehicle_id!r}; known vehicles: {shown or '(none yet)'}"
            )
        return _json(status.to_dict())

    @app.get(
        "/api/trips",
        response_model=list[TripModel],
        responses={503: {"model": ErrorModel, "description": "The store cannot be read."}},
        tags=["trips"],
    )
    async def trips(
        vehicle_id: Annotated[str | None, Query(description="Only this vehicle.")] = None,
        route_id: Annotated[str | None, Query(description="Only this route.")] = None,
        status: Annotated[
            Literal["complete", "abandoned"] | None, Query(description="complete or abandoned.")
        ] = None,
        limit: Annotated[
            int | None, Query(ge=1, description="Only the newest N (by start time).")
        ] = None,
    ) -> Response:
        """Stored trips (this run's and earlier ones), by start time; filters combine."""
        try:
            found = service.trips(vehicle_id=vehicle_id, route_id=route_id, status=status)
        except BusEnergyError as exc:
            raise HTTPException(503, f"cannot read trips: {exc}") from None
        if limit is not None:
            found = found[-limit:]
        return _json([t.to_dict() for t in found])

    # ------------------------------------------------------------ the stream
    @app.get(
        "/api/stream",
        response_class=StreamingResponse,
        responses={
            200: {
                "content": {"text/event-stream": {"schema": {"type": "string"}}},
                "description": "Server-Sent Events: 'prediction' events (PredictionModel "
                "fields), 'trip' events (TripModel fields), each with an id.",
            },
            400: {"model": ErrorModel, "description": "Bad Last-Event-ID or kind."},
        },
        tags=["stream"],
    )
    async def stream(
        vehicle_id: Annotated[
            list[str] | None,
            Query(description="Only these vehicles (repeat or comma-separate)."),
        ] = None,
        route_id: Annotated[
            list[str] | None, Query(description="Only these routes (repeat or comma-separate).")
        ] = None,
        kind: Annotated[
            list[str] | None, Query(description="Event kinds: prediction, trip (default both).")
        ] = None,
        interval: Annotated[
            float,
            Query(
                ge=0.0,
                description="At most one prediction per bus per this many seconds "
                "of sample time (0: every one).",
            ),
        ] = 0.0,
        snapshot: Annotated[
            bool, Query(description="Start with each vehicle's latest prediction.")
        ] = True,
        last_event_id: Annotated[
            int | None, Query(ge=0, description="Resume after this event id.")
        ] = None,
        last_event_header: Annotated[
            str | None, Header(alias="Last-Event-ID", include_in_schema=False)
        ] = None,
    ) -> StreamingResponse:
        """Predictions and trip events as they happen (see busenergy.service.stream)."""
        resume = last_event_id
        if last_event_header is not None and last_event_header.strip():
            try:
                resume = int(last_event_header.strip())
            except ValueError:
                raise HTTPException(
                    400,
                    f"Last-Event-ID must be an event id (an integer), got {last_event_header!r}",
                ) from None
        kinds = _split(kind) or frozenset(EVENT_KINDS)
        unknown = kinds - set(EVENT_KINDS)
        if unknown:
            raise HTTPException(
                400,
                f"unknown event kind {', '.join(sorted(unknown))}; known: "
                + ", ".join(EVENT_KINDS),
            )
        if service.stopped:
            raise HTTPException(503, "the service is stopping")
        vids, rids = _split(vehicle_id), _split(route_id)
        hub = service.hub
        if resume is not None and resume > hub.last_id:
            resume = None  # an id of an earlier run of the service: start afresh
        now_id = hub.last_id
        sub = hub.subscribe(vids, rids, kinds, interval, resume)
        first = [f"retry: {cfg.retry_ms}\n\n"]
        if resume is None or sub.gap:
            if sub.gap:
                first.append(f": gap: events before {hub.ring[0].id} are gone\n\n")
                # the ring's events are older than the snapshot: drop them, send the state
                while not sub.queue.empty():
                    sub.queue.get_nowait()
            if snapshot and "prediction" in kinds:
                first.extend(snapshot_frames(service, vids, rids, now_id))
        return StreamingResponse(
            event_stream(
                sub,
                first,
                encoder,
                cfg.keepalive_s,
                cfg.stream_chunk,
                lambda: hub.unsubscribe(sub),
            ),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
            # also when the client left before the stream's first byte (the generator's own
            # clean-up then never runs): the subscription must not linger in the hub
            background=BackgroundTask(hub.unsubscribe, sub),
        )

    # ------------------------------------------------------------ metrics and feeds
    @app.get(
        "/metrics",
        response_class=Response,
        responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text."}},
        tags=["service"],
    )
    async def metrics() -> Response:
        """The service's metrics in Prometheus text format."""
        return Response(service.metrics.exposition(), media_type=METRICS_CONTENT_TYPE)

    @app.get(
        "/gtfs-rt/vehicle-positions",
        response_class=Response,
        responses={
            200: {
                "content": {GTFS_RT_CONTENT_TYPE: {}, "application/json": {}},
                "description": "A GTFS-Realtime FeedMessage of VehiclePositions, with "
                "busenergy's extension 9401 (proto/busenergy/v1/gtfs_rt_ext.proto).",
            }
        },
        tags=["feeds"],
    )
    async def vehicle_positions(
        format: Annotated[
            Literal["protobuf", "json"], Query(description="protobuf (default) or json.")
        ] = "protobuf",
    ) -> Response:
        """The vehicles' positions as GTFS-Realtime, state of charge and predicted trip
        energy in busenergy's extension."""
        from busenergy.service.gtfs import feed_bytes, feed_json

        statuses = service.vehicles()
        now = service.clock()
        if format == "json":
            return _json(feed_json(statuses, now))
        return Response(feed_bytes(statuses, now), media_type=GTFS_RT_CONTENT_TYPE)

    # ------------------------------------------------------------ ingest
    @app.post(
        "/api/telemetry",
        status_code=202,
        response_model=IngestAck,
        responses=_ERRORS,
        openapi_extra=_TELEMETRY_BODY,
        tags=["ingest"],
    )
    async def ingest(request: Request) -> Response:
        """Take one telemetry batch (protobuf or JSON). 202 with the ingest's outcome."""
        media = _media_type(request.headers.get("content-type"))
        body = b""
        try:
            if media in PROTOBUF_TYPES:
                kind: Literal["protobuf", "json"] = "protobuf"
            elif media == "application/json" or media.endswith("+json"):
                kind = "json"
            else:
                raise BadMessage(
                    415,
                    f"content type {media or '(none)'!r} is not taken; send "
                    "application/x-protobuf (busenergy.v1.TelemetryBatch) or application/json",
                )
            body = await _read_body(request, cfg.max_body_bytes)
            batch = decode_message(body, kind, cfg.max_body_bytes)
        except BadMessage as exc:
            refuse("http", exc, body)
            return _json(_refusal(exc.reason, exc.status), exc.status)
        screened = screen("http", batch, body)
        if screened is not None:
            return _json(_refusal(screened.reason, screened.status, batch), screened.status)
        try:
            outcome = service.submit(batch, "http")
        except BusEnergyError as exc:  # the service is stopping
            return _json(_refusal(str(exc), 503, batch), 503)
        return _json(_ack(batch, outcome.value), 202)

    @app.websocket("/api/telemetry/ws")
    async def ingest_ws(ws: WebSocket) -> None:
        """One telemetry batch per message: binary = protobuf, text = JSON. Each message is
        answered with an ack ``{"vehicle_id", "boot_id", "seq", "outcome", "samples"}``, a
        bad one with ``{"outcome": "rejected", "error", "detail", "status"}`` (and the
        connection stays open); when the service stops, ``unavailable`` and close 1012."""
        await ws.accept()
        limit = cfg.max_body_bytes
        try:
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                raw_bytes = msg.get("bytes")
                raw_text = msg.get("text")
                raw = raw_bytes if raw_bytes is not None else (raw_text or "").encode()
                try:
                    if raw_bytes is not None:
                        batch = decode_message(raw_bytes, "protobuf", limit)
                    elif raw_text is not None:
                        batch = decode_message(raw, "json", limit)
                    else:
                        raise BadMessage(400, "empty WebSocket message")
                except BadMessage as exc:
                    refuse("ws", exc, raw)
                    await ws.send_text(dumps(_refusal(exc.reason, exc.status)))
                    continue
                screened = screen("ws", batch, raw)
                if screened is not None:
                    await ws.send_text(dumps(_refusal(screened.reason, screened.status, batch)))
                    continue
                try:
                    outcome = service.submit(batch, "ws")
                except BusEnergyError as exc:  # the service is stopping
                    await ws.send_text(dumps(_refusal(str(exc), 503, batch)))
                    await ws.close(1012, "service stopping")
                    return
                await ws.send_text(dumps(_ack(batch, outcome.value)))
        except WebSocketDisconnect:
            return

    # planning (busenergy.service.planning): block plans, alerts, energy maps
    from busenergy.service.planning import add_planning_routes

    add_planning_routes(app, service)

    # the display (busenergy.web): the page at /, its files at /static, its read-only API
    from busenergy.web import mount_web

    mount_web(app, service)
    return app

"""The live service's guards: ingest limits, dead letters, and the HTTP API's tokens.

- :class:`IngestLimits` / :class:`IngestGuard`: every telemetry message, whatever the
  transport, is screened before it reaches the engines: its size, its decoding, the
  vehicle of its subject/topic against the one in the payload, plausible sample times,
  and a per-vehicle rate (two token buckets: samples/s and batches/s). A message that
  fails is not taken (ack ``rejected``; ``unavailable`` when over the rate, so the sender
  slows down and sends again), counted in ``busenergy_deadletter_total{transport,reason}``
  and handed to the dead-letter sinks: each broker transport publishes it on
  ``<prefix>.deadletter.<reason>`` (NATS) / ``<prefix>/deadletter/<reason>`` (MQTT) as a
  JSON envelope (docs/formats.md "Dead letters"). Nothing here raises for bad input.
- :class:`ApiTokens` / :class:`TokenGuard`: with a read token configured, every request
  needs ``Authorization: Bearer <read or write token>`` (the display's page and static
  files at ``/`` and ``/static`` excepted: they hold no data); with a write token, every
  change (``POST``/``PUT``/``PATCH``/``DELETE``, the telemetry WebSocket) needs it. 401
  without a token, 403 with a wrong one, both with a ``detail`` saying what to send.
  ``GET /api/stream`` also takes the read token as ``?access_token=`` (a browser's
  EventSource cannot send headers; the display does so).
"""

from __future__ import annotations

import base64
import hmac
import json
import logging
import math
import time
from collections.abc import Awaitable, Callable, Iterator, MutableMapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Final

if TYPE_CHECKING:
    from prometheus_client.core import CounterMetricFamily

    from busenergy.records import TelemetryBatch

log = logging.getLogger("busenergy.service.security")

#: Why a message was set aside (the last token of the dead-letter subject/topic).
DEADLETTER_REASONS: Final[tuple[str, ...]] = (
    "too_large",  # larger than IngestLimits.max_message_bytes
    "malformed",  # not a valid busenergy.v1.TelemetryBatch (or JSON batch)
    "wrong_vehicle",  # the payload's vehicle is not the subject's/topic's
    "implausible",  # sample times not finite, outside 1970..2100 or spanning too long
    "rate_limited",  # over the vehicle's samples/s or batches/s
)

#: Latest sample time taken, 2100-01-01 UTC [s].
MAX_TIME_S: Final = 4_102_444_800.0


@dataclass(frozen=True)
class IngestLimits:
    """What a telemetry message may be, checked before the engines see it.

    Attributes
    ----------
    max_message_bytes : int
        Largest message [bytes].
    max_batch_span_s : float
        Longest time from a batch's first to its last sample [s].
    rate_samples_s : float
        Samples per second one vehicle may send on average (0: no limit) [1/s].
    rate_batches_s : float
        Batches per second one vehicle may send on average (0: no limit) [1/s].
    burst_s : float
        Each bucket holds this many seconds of its rate: a bus back from a dead zone may
        send its backlog that much faster [s].
    dead_letter_bytes : int
        The first this many bytes of a refused message go into its dead letter [bytes].
    """

    max_message_bytes: int = 65_536
    max_batch_span_s: float = 600.0
    rate_samples_s: float = 0.0
    rate_batches_s: float = 0.0
    burst_s: float = 30.0
    dead_letter_bytes: int = 4096

    def __post_init__(self) -> None:
        if self.max_message_bytes < 1024:
            raise ValueError(
                f"max_message_bytes must be >= 1024 bytes, got {self.max_message_bytes}"
            )
        if not self.max_batch_span_s > 0.0:
            raise ValueError(f"max_batch_span_s must be > 0 s, got {self.max_batch_span_s}")
        for name in ("rate_samples_s", "rate_batches_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0 (0: no limit), got {value}")
        if not self.burst_s >= 1.0 or not math.isfinite(self.burst_s):
            raise ValueError(f"burst_s must be >= 1 s, got {self.burst_s}")
        if self.dead_letter_bytes < 0:
            raise ValueError(f"dead_letter_bytes must be >= 0, got {self.dead_letter_bytes}")


class TokenBucket:
    """A token bucket: ``rate`` tokens a second, at most ``capacity`` saved up.

    Parameters
    ----------
    rate : float
        Tokens added per second [1/s].
    capacity : float
        Most tokens held (the burst) [1].
    now : float
        Time of creation (the bucket starts full) [s].
    """

    __slots__ = ("capacity", "last", "rate", "tokens")

    def __init__(self, rate: float, capacity: float, now: float) -> None:
        self.rate = rate
        self.capacity = capacity
        self.tokens = capacity
        self.last = now

    def take(self, n: float, now: float) -> bool:
        """Take ``n`` tokens if there are that many (True), else take none (False)."""
        if now > self.last:
            self.tokens = min(self.capacity, self.tokens + (now - self.last) * self.rate)
            self.last = now
        if self.tokens >= n:
            self.tokens -= n
            return True
        return False


@dataclass(frozen=True)
class DeadLetter:
    """A telemetry message the service did not take, and why.

    Attributes
    ----------
    reason : str
        One of :data:`DEADLETTER_REASONS`.
    error : str
        What was wrong (the ack's ``error``).
    transport : str
        ``nats``, ``mqtt``, ``http`` or ``ws``.
    vehicle_id : str
        The vehicle of the subject/topic, else of the payload (``""``: unknown).
    size_bytes : int
        Size of the message [bytes].
    payload : bytes
        Its first :attr:`IngestLimits.dead_letter_bytes` bytes.
    time_s : float
        When it was refused (UNIX time) [s].
    """

    reason: str
    error: str
    transport: str
    vehicle_id: str
    size_bytes: int
    payload: bytes
    time_s: float

    def to_json(self) -> bytes:
        """The dead-letter envelope (docs/formats.md "Dead letters"), UTF-8 JSON."""
        return json.dumps(
            {
                "reason": self.reason,
                "error": self.error,
                "transport": self.transport,
                "vehicle_id": self.vehicle_id,
                "size_bytes": self.size_bytes,
                "truncated": len(self.payload) < self.size_bytes,
                "payload_b64": base64.b64encode(self.payload).decode(),
                "time_s": round(self.time_s, 3),
            },
            separators=(",", ":"),
        ).encode()


#: Receives every dead letter (a broker transport publishes it).
DeadLetterSink = Callable[[DeadLetter], None]


class IngestGuard:
    """Screens telemetry messages against :class:`IngestLimits` and records what it refuses.

    One guard is shared by all the transports of a service (``busenergy serve`` makes it),
    so the rate of a vehicle counts whatever way its messages come.

    Parameters
    ----------
    limits : IngestLimits
        What a message may be.
    clock : callable
        Monotonic time for the rate buckets [s].
    """

    def __init__(
        self,
        limits: IngestLimits | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.limits = limits or IngestLimits()
        self.clock = clock
        self.sinks: list[DeadLetterSink] = []
        self.counts: dict[tuple[str, str], int] = {}
        self._samples: dict[str, TokenBucket] = {}
        self._batches: dict[str, TokenBucket] = {}
        self._warned: dict[str, int] = {}

    @property
    def total(self) -> int:
        """Messages refused so far [1]."""
        return sum(self.counts.values())

    def check_size(self, size_bytes: int) -> str | None:
        """Why a message of ``size_bytes`` is too large (None: it is not)."""
        limit = self.limits.max_message_bytes
        if size_bytes > limit:
            return f"message of {size_bytes} bytes exceeds the limit of {limit} bytes"
        return None

    def check_batch(self, batch: TelemetryBatch) -> str | None:
        """Why a decoded batch's sample times are implausible (None: they are fine)."""
        times = [s.time for s in batch.samples]
        if not times:
            return None
        bad = [t for t in times if not (math.isfinite(t) and 0.0 <= t <= MAX_TIME_S)]
        if bad:
            return (
                f"sample time {bad[0]!r} s is not a UNIX time between 1970 and 2100; "
                "send seconds since the epoch"
            )
        span = max(times) - min(times)
        if span > self.limits.max_batch_span_s:
            return (
                f"batch spans {span:.0f} s, more than {self.limits.max_batch_span_s:g} s; "
                "send about one second of samples per batch"
            )
        return None

    def admit(self, vehicle_id: str, n_samples: int) -> str | None:
        """Take one batch of ``n_samples`` from the vehicle's buckets (None), or say why not."""
        lim = self.limits
        now = self.clock()
        batches: TokenBucket | None = None
        if lim.rate_batches_s > 0.0:
            batches = self._batches.get(vehicle_id)
            if batches is None:
                capacity = max(1.0, lim.rate_batches_s * lim.burst_s)
                batches = self._batches[vehicle_id] = TokenBucket(lim.rate_batches_s, capacity, now)
            if not batches.take(1.0, now):
                return (
                    f"vehicle {vehicle_id} is over {lim.rate_batches_s:g} batches/s; "
                    "send again later"
                )
        if lim.rate_samples_s > 0.0:
            bucket = self._samples.get(vehicle_id)
            if bucket is None:
                capacity = max(float(n_samples), lim.rate_samples_s * lim.burst_s)
                bucket = self._samples[vehicle_id] = TokenBucket(lim.rate_samples_s, capacity, now)
            if not bucket.take(float(n_samples), now):
                if batches is not None:  # the batch was not taken: give its token back
                    batches.tokens = min(batches.capacity, batches.tokens + 1.0)
                return (
                    f"vehicle {vehicle_id} is over {lim.rate_samples_s:g} samples/s; "
                    "send again later"
                )
        return None

    def refuse(
        self, transport: str, reason: str, error: str, data: bytes, vehicle_id: str = ""
    ) -> DeadLetter:
        """Count a refused message and hand its dead letter to every sink."""
        key = (transport, reason)
        self.counts[key] = self.counts.get(key, 0) + 1
        letter = DeadLetter(
            reason,
            error,
            transport,
            vehicle_id,
            len(data),
            bytes(data[: self.limits.dead_letter_bytes]),
            time.time(),
        )
        n = self.counts[key]
        if n >= 2 * self._warned.get(reason, 0):  # 1, 2, 4, 8, ... lines, not a flood
            self._warned[reason] = n
            log.warning("dead letter (%s, %s, %d so far): %s", transport, reason, n, error[:200])
        for sink in list(self.sinks):
            try:
                sink(letter)
            except Exception:  # a sink failing must not stop the ingest
                log.exception("dead-letter sink failed")
        return letter

    def collect(self) -> Iterator[CounterMetricFamily]:
        """``busenergy_deadletter_total{transport,reason}`` (a Prometheus collector)."""
        from prometheus_client.core import CounterMetricFamily

        family = CounterMetricFamily(
            "busenergy_deadletter",
            "Telemetry messages refused and sent to the dead letters, by transport and reason.",
            labels=["transport", "reason"],
        )
        for (transport, reason), n in sorted(self.counts.items()):
            family.add_metric([transport, reason], n)
        yield family


def attach_guard(service: Any, guard: IngestGuard) -> bool:
    """Export the guard's counter on the service's registry (False when already there)."""
    registry: Any = getattr(getattr(service, "metrics", None), "registry", None)
    if registry is None:
        return False
    try:
        registry.register(guard)
    except ValueError:  # this or another guard is registered already
        return False
    return True


# ---------------------------------------------------------------------------- HTTP tokens
@dataclass(frozen=True)
class ApiTokens:
    """Bearer tokens of the HTTP API (None: that kind of access is open).

    Attributes
    ----------
    read : str or None
        Needed (or the write token) for every request but the page and its files.
    write : str or None
        Needed for every change: HTTP ingest, its WebSocket, any POST/PUT/PATCH/DELETE.
    open_paths : tuple of str
        Path prefixes readable without a token (the display's page and static files).
    """

    read: str | None = None
    write: str | None = None
    open_paths: tuple[str, ...] = field(default=("/static/",))

    def __post_init__(self) -> None:
        for name in ("read", "write"):
            token = getattr(self, name)
            if token is not None and len(token) < 16:
                raise ValueError(
                    f"the {name} token is {len(token)} characters; use at least 16 (e.g. "
                    "python -c 'import secrets; print(secrets.token_urlsafe(32))')"
                )
        if self.read is not None and self.read == self.write:
            raise ValueError("the read and write tokens must differ")

    @property
    def enabled(self) -> bool:
        """Whether any token is configured."""
        return self.read is not None or self.write is not None


def _query_token(scope: Scope) -> str:
    """The ``access_token`` query parameter of the request ("" when none)."""
    from urllib.parse import parse_qs

    query = scope.get("query_string", b"").decode("latin-1")
    values = parse_qs(query).get("access_token")
    return values[-1].strip() if values else ""


def _same(given: str, token: str | None) -> bool:
    return token is not None and hmac.compare_digest(given.encode(), token.encode())


Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: HTTP methods that read.
_READ_METHODS: Final = frozenset({"GET", "HEAD", "OPTIONS"})


class TokenGuard:
    """ASGI middleware enforcing :class:`ApiTokens` (the module docstring).

    Parameters
    ----------
    app : ASGI app
        The API.
    tokens : ApiTokens
        The tokens.
    """

    #: Paths that also take the read token as the ``access_token`` query parameter (a
    #: browser's EventSource cannot send an Authorization header).
    query_token_paths: Final = frozenset({"/api/stream"})

    def __init__(self, app: ASGIApp, tokens: ApiTokens) -> None:
        self.app = app
        self.tokens = tokens
        self.refused = 0

    def required(self, scope: Scope) -> str | None:
        """``"read"``, ``"write"`` or None: what a request needs."""
        path = str(scope.get("path", ""))
        write = scope["type"] == "websocket" or scope.get("method", "GET") not in _READ_METHODS
        if write:
            return "write" if self.tokens.write is not None else None
        if self.tokens.read is None:
            return None
        if path == "/" or any(path.startswith(p) for p in self.tokens.open_paths):
            return None
        return "read"

    def allowed(self, need: str, given: str) -> bool:
        """Whether the bearer ``given`` grants ``need`` (the write token grants reads)."""
        if need == "read":
            return _same(given, self.tokens.read) or _same(given, self.tokens.write)
        return _same(given, self.tokens.write)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        need = self.required(scope)
        if need is None:
            await self.app(scope, receive, send)
            return
        given = ""
        for name, value in scope.get("headers", []):
            if name == b"authorization":
                text = value.decode("latin-1")
                scheme, _, token = text.partition(" ")
                if scheme.lower() == "bearer":
                    given = token.strip()
                break
        if not given and need == "read" and scope.get("path") in self.query_token_paths:
            given = _query_token(scope)
        if given and self.allowed(need, given):
            await self.app(scope, receive, send)
            return
        self.refused += 1
        status = 403 if given else 401
        detail = (
            f"this {'change' if need == 'write' else 'request'} needs the service's {need} "
            f"token: send 'Authorization: Bearer <{need} token>'"
            + (" (the token given is not it)" if given else "")
        )
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
            return
        body = json.dumps({"detail": detail}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"www-authenticate", b'Bearer realm="busenergy"'),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


__all__ = [
    "DEADLETTER_REASONS",
    "ApiTokens",
    "DeadLetter",
    "DeadLetterSink",
    "IngestGuard",
    "IngestLimits",
    "TokenBucket",
    "TokenGuard",
    "attach_guard",
]

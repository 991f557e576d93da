"""What a sender and the service agree on: the link protocol, broker names and the ack.

Imports nothing but the standard library and :mod:`busenergy.errors`, so the on-board
agent, ``busenergy publish`` and the service's broker transports can all use it.

Broker names (CONTRACT.md "Live service", with the project's additions marked +):

=================  ====================================  ===================================
kind               NATS subject                          MQTT topic
=================  ====================================  ===================================
telemetry          ``busenergy.telemetry.<vehicle_id>``  ``busenergy/telemetry/<vehicle_id>``
predictions        ``busenergy.predictions.<vehicle_id>`` ``busenergy/predictions/<vehicle_id>``
trips (+)          ``busenergy.trips.<vehicle_id>``      ``busenergy/trips/<vehicle_id>``
=================  ====================================  ===================================

``busenergy`` is the default prefix: ``--subject-prefix`` (``BUSENERGY_SUBJECT_PREFIX``) of
serve, publish and onboard replaces it, e.g. ``depot2.telemetry.<vehicle_id>``, so that
deployments or test runs sharing one broker cannot answer each other.

Payloads are protobuf (``proto/busenergy/v1``): a ``TelemetryBatch`` on telemetry, a
``PredictionBatch`` with only ``predictions`` set on predictions, and a ``PredictionBatch``
with only ``trips`` set on trips.

The ack (+): the service answers every telemetry message that asks for an answer (a NATS
reply subject; an MQTT 5 ``response_topic``, with the message's ``correlation_data``
echoed) with one small JSON object, UTF-8::

    {"vehicle_id": "bus7", "boot_id": "4f0c...", "seq": 1234, "outcome": "accepted"}

``outcome`` is the ingest's (``accepted``, ``buffered``, ``duplicate``, ``late``:
:class:`busenergy.service.Outcome`) or one of the transport's:

- ``rejected``: the message could not be decoded (``error`` says why); sending it again
  will not help. ``vehicle_id``/``boot_id``/``seq`` are then empty/-1.
- ``unavailable``: the service cannot take telemetry now (it is stopping, or failed
  internally: ``error`` says which); send it again later.

Errors::

    BusEnergyError (Exception)                    busenergy.errors
     └── UplinkError (ConnectionError)            the link is down, or a message was not
                                                  acknowledged (``transient`` says whether
                                                  sending again may succeed)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Final, Protocol

from busenergy.errors import BusEnergyError, InputError

#: Message kinds a sender sends: raw telemetry batches, predictions (a bus running the
#: engine on board) and trips that ended (idem).
KINDS: Final[tuple[str, ...]] = ("telemetry", "predictions", "trips", "alerts")

#: First token of every subject and topic by default (``--subject-prefix`` changes it).
PREFIX: Final = "busenergy"

#: The environment variable of ``--subject-prefix`` (serve, publish, onboard).
PREFIX_ENV: Final = "BUSENERGY_SUBJECT_PREFIX"

#: Characters a subject prefix may hold (one NATS token, one MQTT topic level).
_PREFIX_CHARS: Final = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_")

#: Ack outcomes that mean "the service has the batch" (it will not be lost by the service):
#: ``late`` is included: the service took it and set it aside (its place in the vehicle's
#: sequence was given up); sending it again changes nothing.
DELIVERED: Final[frozenset[str]] = frozenset({"accepted", "buffered", "duplicate", "late"})

#: Ack outcomes of the transports themselves (see the module docstring).
REJECTED: Final = "rejected"
UNAVAILABLE: Final = "unavailable"

#: Characters a vehicle id may not contain to be one subject token / one topic level.
_FORBIDDEN: Final = frozenset(" \t\r\n.*>/+#\x00")

#: Longest vehicle id, in characters [1]: a subject's whole control line is 4 KB on NATS, and a
#: message naming a 60 kB id (the HTTP body limit) echoed all of it.
MAX_VEHICLE_ID_CHARS: Final = 128


class UplinkError(BusEnergyError, ConnectionError):
    """The link is down, or a message was not acknowledged.

    Attributes
    ----------
    transient : bool
        True when sending the same message again may succeed (link down, timeout, service
        busy or stopping); False when it will not (the service rejected the message, the
        kind is not supported over this link).
    """

    def __init__(self, message: str, transient: bool = True) -> None:
        super().__init__(message)
        self.transient = transient


class Uplink(Protocol):
    """A link from a sender (a bus, ``busenergy publish``) to the service.

    ``send(kind, vehicle_id, payload)`` returns once the receiver accepted the message and
    raises :class:`UplinkError` when it did not; ``kind`` is one of :data:`KINDS`,
    ``payload`` the protobuf bytes. A message may arrive twice (a retry after a lost ack):
    the service deduplicates telemetry by (``boot_id``, ``seq``). ``close()`` releases the
    connection; a closed uplink refuses to send.
    """

    async def send(self, kind: str, vehicle_id: str, payload: bytes) -> None: ...

    async def close(self) -> None: ...


class AckingUplink(Uplink, Protocol):
    """An :class:`Uplink` that also tells what the service did with a telemetry batch.

    ``deliver(kind, vehicle_id, payload)`` is ``send`` returning the service's :class:`Ack`
    (for a kind without an end-to-end answer, an ``accepted`` ack once the broker took it).
    ``url`` names the link in messages. ``ordered`` is True when messages sent one after the
    other arrive in that order even while earlier ones are unacknowledged (one broker
    connection); False when concurrent sends may overtake each other (HTTP requests on
    several connections).
    """

    url: str
    ordered: bool

    async def deliver(self, kind: str, vehicle_id: str, payload: bytes) -> Ack: ...


@dataclass(frozen=True)
class Ack:
    """The service's answer to one telemetry message (the module docstring's JSON).

    Attributes
    ----------
    outcome : str
        ``accepted``, ``buffered``, ``duplicate``, ``late``, ``rejected`` or ``unavailable``.
    vehicle_id, boot_id : str
        The batch's (``""`` when it could not be decoded).
    seq : int
        The batch's sequence number (-1 when it could not be decoded or is not known).
    error : str
        Why, for ``rejected`` and ``unavailable`` (``""`` otherwise).
    """

    outcome: str
    vehicle_id: str = ""
    boot_id: str = ""
    seq: int = -1
    error: str = ""

    @property
    def delivered(self) -> bool:
        """Whether the service has the batch (:data:`DELIVERED`)."""
        return self.outcome in DELIVERED

    def to_dict(self) -> dict[str, Any]:
        """The JSON object (``error`` only when set)."""
        out: dict[str, Any] = {
            "vehicle_id": self.vehicle_id,
            "boot_id": self.boot_id,
            "seq": self.seq,
            "outcome": self.outcome,
        }
        if self.error:
            out["error"] = self.error
        return out

    def to_json(self) -> bytes:
        """The ack as sent: compact UTF-8 JSON."""
        return json.dumps(self.to_dict(), separators=(",", ":")).encode()

    @classmethod
    def from_json(cls, data: bytes) -> Ack:
        """Parse an ack; :class:`UplinkError` (not transient) for anything else."""
        try:
            obj = json.loads(data)
        except (ValueError, UnicodeDecodeError) as exc:
            raise UplinkError(
                f"the service's answer is not a JSON ack ({exc}): {bytes(data[:80])!r}",
                transient=False,
            ) from None
        if not isinstance(obj, dict) or not isinstance(obj.get("outcome"), str):
            raise UplinkError(
                f"the service's answer has no 'outcome': {bytes(data[:80])!r}", transient=False
            )
        seq = obj.get("seq", -1)
        return cls(
            outcome=obj["outcome"],
            vehicle_id=str(obj.get("vehicle_id") or ""),
            boot_id=str(obj.get("boot_id") or ""),
            seq=seq if isinstance(seq, int) and not isinstance(seq, bool) else -1,
            error=str(obj.get("error") or ""),
        )

    def raise_for_outcome(self, url: str) -> None:
        """Raise :class:`UplinkError` unless :attr:`delivered` (``rejected``: not transient)."""
        if self.delivered:
            return
        if self.outcome == REJECTED:
            raise UplinkError(f"{url} rejected the message: {self.error}", transient=False)
        what = f"{self.outcome}: {self.error}" if self.error else self.outcome
        raise UplinkError(f"{url} did not take the message ({what})", transient=True)


def check_kind(kind: str) -> None:
    """Raise ``ValueError`` for a kind not in :data:`KINDS` (a programming error)."""
    if kind not in KINDS:
        raise ValueError(f"unknown message kind {kind!r}; known kinds: {', '.join(KINDS)}")


def check_vehicle_id(vehicle_id: str) -> None:
    """Raise :class:`UplinkError` for a vehicle id that cannot name a subject or topic."""
    if len(vehicle_id) > MAX_VEHICLE_ID_CHARS:
        raise UplinkError(
            f"vehicle id {vehicle_id[:40]!r}... has {len(vehicle_id)} characters; at most "
            f"{MAX_VEHICLE_ID_CHARS} make a NATS subject token or MQTT topic level",
            transient=False,
        )
    bad = sorted(_FORBIDDEN.intersection(vehicle_id))
    if not vehicle_id or bad:
        raise UplinkError(
            f"vehicle id {vehicle_id!r} cannot be a NATS subject token or MQTT topic level"
            + (f" (it contains {', '.join(repr(c) for c in bad)})" if bad else " (empty)")
            + "; use letters, digits, '-' and '_'",
            transient=False,
        )


def check_prefix(prefix: str) -> str:
    """Return ``prefix`` when it can be the first subject token / topic level; else InputError.

    A prefix other than :data:`PREFIX` keeps several deployments (or test runs) on one
    broker apart: each service subscribes, and each sender sends, under its own prefix.
    """
    if not prefix or not _PREFIX_CHARS.issuperset(prefix):
        raise InputError(
            f"subject prefix {prefix!r} must be one non-empty word of letters, digits, '-' "
            f"and '_' (it is one NATS subject token and one MQTT topic level); default {PREFIX}"
        )
    return prefix


def nats_subject(kind: str, vehicle_id: str, prefix: str = PREFIX) -> str:
    """The NATS subject of a kind and vehicle, e.g. ``busenergy.telemetry.bus7``."""
    check_kind(kind)
    return f"{prefix}.{kind}.{vehicle_id}"


def mqtt_topic(kind: str, vehicle_id: str, prefix: str = PREFIX) -> str:
    """The MQTT topic of a kind and vehicle, e.g. ``busenergy/telemetry/bus7``."""
    check_kind(kind)
    return f"{prefix}/{kind}/{vehicle_id}"


__all__ = [
    "DELIVERED",
    "KINDS",
    "MAX_VEHICLE_ID_CHARS",
    "PREFIX",
    "PREFIX_ENV",
    "REJECTED",
    "UNAVAILABLE",
    "Ack",
    "AckingUplink",
    "Uplink",
    "UplinkError",
    "check_kind",
    "check_prefix",
    "check_vehicle_id",
    "mqtt_topic",
    "nats_subject",
]

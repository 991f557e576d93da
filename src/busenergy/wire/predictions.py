"""Predictions and trips <-> protobuf bytes (``proto/busenergy/v1/prediction.proto``).

:class:`~busenergy.records.Prediction` <-> ``busenergy.v1.Prediction`` and
:class:`~busenergy.records.TripSummary` <-> ``busenergy.v1.TripEvent``, field for field
with the same names; doubles carry NaN as is, so every record round-trips exactly.
``busenergy.v1.PredictionBatch`` carries many predictions and the trips that ended, in one
message (the service's ``busenergy.predictions.<vehicle_id>`` subject).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import fields
from typing import Any, Final, TypeVar

from google.protobuf.message import DecodeError, Message

from busenergy.records import PREDICTION_COLUMNS, Prediction, TripSummary
from busenergy.wire._pb import prediction_pb2
from busenergy.wire.errors import WireError

#: Wire-format version of ``PredictionBatch.version`` this module writes and reads.
PREDICTION_WIRE_VERSION: Final = 1

#: Default largest message the decoders accept [bytes].
MAX_PREDICTION_BYTES: Final = 4 * 1024 * 1024

_TRIP_FIELDS: Final = tuple(f.name for f in fields(TripSummary))

#: Prediction fields with presence on the wire (``optional``, issue 12 point 6): absent in
#: a message from a sender that predates them, they read as NaN, not protobuf's 0.
_OPTIONAL_PREDICTION_FIELDS: Final = frozenset({"projected_low_kwh", "projected_high_kwh"})

_M = TypeVar("_M", bound=Message)


def prediction_to_proto(prediction: Prediction) -> prediction_pb2.Prediction:
    """The protobuf message of a prediction (same field names).

    Parameters
    ----------
    prediction : Prediction
        The record; ``checks`` must be in 0..2**64-1.

    Returns
    -------
    busenergy.v1.Prediction
        The message.

    Raises
    ------
    WireError
        When a field does not fit its wire type (e.g. a negative ``checks``).
    """
    try:
        return prediction_pb2.Prediction(**prediction._asdict())
    except (TypeError, ValueError) as exc:
        raise WireError(f"prediction of {prediction.vehicle_id!r} cannot travel: {exc}") from exc


def prediction_from_proto(msg: prediction_pb2.Prediction) -> Prediction:
    """The prediction record of a protobuf message.

    Parameters
    ----------
    msg : busenergy.v1.Prediction
        The message.

    Returns
    -------
    Prediction
        The record (fields absent from the message are 0 or ``""``, protobuf's defaults,
        except the optional interval ends ``projected_low_kwh``/``projected_high_kwh``:
        NaN when absent, as from an older sender).
    """
    return Prediction._make(
        getattr(msg, name)
        if name not in _OPTIONAL_PREDICTION_FIELDS or msg.HasField(name)
        else math.nan
        for name in PREDICTION_COLUMNS
    )


def trip_to_proto(trip: TripSummary) -> prediction_pb2.TripEvent:
    """The protobuf message of a trip summary (same field names).

    Parameters
    ----------
    trip : TripSummary
        The record; ``n_samples`` must be >= 0.

    Returns
    -------
    busenergy.v1.TripEvent
        The message.

    Raises
    ------
    WireError
        When a field does not fit its wire type.
    """
    try:
        return prediction_pb2.TripEvent(**{name: getattr(trip, name) for name in _TRIP_FIELDS})
    except (TypeError, ValueError) as exc:
        raise WireError(f"trip {trip.trip!r} cannot travel: {exc}") from exc


def trip_from_proto(msg: prediction_pb2.TripEvent) -> TripSummary:
    """The trip summary of a protobuf message.

    Parameters
    ----------
    msg : busenergy.v1.TripEvent
        The message.

    Returns
    -------
    TripSummary
        The record.
    """
    return TripSummary(**{name: getattr(msg, name) for name in _TRIP_FIELDS})


def encode_prediction(prediction: Prediction) -> bytes:
    """Serialize one prediction (``busenergy.v1.Prediction``).

    Parameters
    ----------
    prediction : Prediction
        The record.

    Returns
    -------
    bytes
        The serialized message.
    """
    out: bytes = prediction_to_proto(prediction).SerializeToString()
    return out


def decode_prediction(data: bytes, max_bytes: int = MAX_PREDICTION_BYTES) -> Prediction:
    """Parse one ``busenergy.v1.Prediction``.

    Parameters
    ----------
    data : bytes
        The serialized message.
    max_bytes : int
        Largest message accepted [bytes].

    Returns
    -------
    Prediction
        The record.

    Raises
    ------
    WireError
        For bytes that are not such a message or larger than ``max_bytes``.
    """
    return prediction_from_proto(_parse(prediction_pb2.Prediction(), data, max_bytes))


def encode_trip(trip: TripSummary) -> bytes:
    """Serialize one trip summary (``busenergy.v1.TripEvent``).

    Parameters
    ----------
    trip : TripSummary
        The record.

    Returns
    -------
    bytes
        The serialized message.
    """
    out: bytes = trip_to_proto(trip).SerializeToString()
    return out


def decode_trip(data: bytes, max_bytes: int = MAX_PREDICTION_BYTES) -> TripSummary:
    """Parse one ``busenergy.v1.TripEvent``.

    Parameters
    ----------
    data : bytes
        The serialized message.
    max_bytes : int
        Largest message accepted [bytes].

    Returns
    -------
    TripSummary
        The record.

    Raises
    ------
    WireError
        For bytes that are not such a message or larger than ``max_bytes``.
    """
    return trip_from_proto(_parse(prediction_pb2.TripEvent(), data, max_bytes))


def encode_prediction_batch(
    predictions: Iterable[Prediction], trips: Iterable[TripSummary] = ()
) -> bytes:
    """Serialize predictions and ended trips as one ``busenergy.v1.PredictionBatch``.

    Parameters
    ----------
    predictions : iterable of Prediction
        The predictions, in time order.
    trips : iterable of TripSummary
        Trips that ended among them.

    Returns
    -------
    bytes
        The serialized message.
    """
    msg = prediction_pb2.PredictionBatch(version=PREDICTION_WIRE_VERSION)
    msg.predictions.extend(prediction_to_proto(p) for p in predictions)
    msg.trips.extend(trip_to_proto(t) for t in trips)
    out: bytes = msg.SerializeToString()
    return out


def decode_prediction_batch(
    data: bytes, max_bytes: int = MAX_PREDICTION_BYTES
) -> tuple[tuple[Prediction, ...], tuple[TripSummary, ...]]:
    """Parse a ``busenergy.v1.PredictionBatch``.

    Parameters
    ----------
    data : bytes
        The serialized message.
    max_bytes : int
        Largest message accepted [bytes].

    Returns
    -------
    (predictions, trips)
        The predictions and the trips, in message order.

    Raises
    ------
    WireError
        For bytes that are not such a message, larger than ``max_bytes``, or of a version
        other than :data:`PREDICTION_WIRE_VERSION`.
    """
    msg = _parse(prediction_pb2.PredictionBatch(), data, max_bytes)
    if msg.version != PREDICTION_WIRE_VERSION:
        raise WireError(
            f"prediction batch has wire version {msg.version}; this reader understands "
            f"version {PREDICTION_WIRE_VERSION} (0 = not a busenergy.v1.PredictionBatch; "
            "higher = a newer sender: upgrade busenergy)"
        )
    return (
        tuple(prediction_from_proto(p) for p in msg.predictions),
        tuple(trip_from_proto(t) for t in msg.trips),
    )


def _parse(msg: _M, data: Any, max_bytes: int) -> _M:
    """Parse ``data`` into ``msg``, turning every failure into a WireError."""
    name = msg.DESCRIPTOR.full_name
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"a {name} is bytes, got {type(data).__name__}")
    if len(data) > max_bytes:
        raise WireError(
            f"{name} message of {len(data)} bytes exceeds the limit of {max_bytes} bytes"
        )
    try:
        msg.ParseFromString(bytes(data))
    except DecodeError as exc:
        raise WireError(
            f"malformed {name} message ({exc}): wrong message type, cut short, or a string "
            "that is not UTF-8"
        ) from exc
    return msg


__all__ = [
    "MAX_PREDICTION_BYTES",
    "PREDICTION_WIRE_VERSION",
    "decode_prediction",
    "decode_prediction_batch",
    "decode_trip",
    "encode_prediction",
    "encode_prediction_batch",
    "encode_trip",
    "prediction_from_proto",
    "prediction_to_proto",
    "trip_from_proto",
    "trip_to_proto",
]

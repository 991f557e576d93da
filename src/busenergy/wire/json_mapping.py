"""Records <-> JSON-ready dicts, for the HTTP API (CONTRACT.md "Live service").

A telemetry batch in JSON, field names as in the telemetry CSV, times in seconds::

    {"vehicle_id": "bus-000", "boot_id": "b7e1c2a9", "seq": 17,
     "samples": [{"time": 1768194000.1, "route_id": "401-A", "lat": 51.4361, "lon": 5.4903,
                  "speed": 8.2, "soc": null, ...}, ...]}

- ``vehicle_id``, ``boot_id`` (strings) and ``seq`` (an integer >= 0) are required;
  ``route_id`` at the top is the default of the samples' ``route_id`` (default ``""``).
- Each sample needs a finite ``time``; a channel key that is missing or ``null`` (or NaN) is
  an empty value. A channel that no sample names is absent from the batch's ``columns``
  (not measured); one that is ``null`` everywhere is present but empty. Keys that are not
  contract columns are ignored, as in the CSV.
- A sample's ``vehicle_id``, if given, must be the batch's.

Predictions and trips map to dicts of their fields (the predictions CSV's and trips CSV's
columns first) with NaN as ``null``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from busenergy.records import Prediction, Sample, TelemetryBatch, TripSummary
from busenergy.wire.errors import WireError
from busenergy.wire.telemetry import CHANNELS, MAX_SAMPLES, TEXT_COLUMNS

_NAN = math.nan


def batch_to_json(batch: TelemetryBatch) -> dict[str, Any]:
    """The JSON form of a telemetry batch (see the module docstring).

    Parameters
    ----------
    batch : TelemetryBatch
        The batch.

    Returns
    -------
    dict
        ``vehicle_id``, ``boot_id``, ``seq`` and ``samples``: per sample its ``time``,
        ``route_id`` and every channel of ``batch.columns`` (``None`` for NaN).
    """
    present = [(name, Sample._fields.index(name)) for name in CHANNELS if name in batch.columns]
    samples = []
    for s in batch.samples:
        row: dict[str, Any] = {"time": s.time, "route_id": s.route_id}
        for name, idx in present:
            v = s[idx]
            row[name] = None if v != v else v
        samples.append(row)
    return {
        "vehicle_id": batch.vehicle_id,
        "boot_id": batch.boot_id,
        "seq": batch.seq,
        "samples": samples,
    }


def batch_from_json(obj: Any) -> TelemetryBatch:
    """The telemetry batch of a JSON object (see the module docstring).

    Parameters
    ----------
    obj : dict
        The parsed JSON body.

    Returns
    -------
    TelemetryBatch
        The batch; ``columns`` are the text columns plus the channels some sample names.

    Raises
    ------
    WireError
        Naming the field and what it should be, for anything that is not such a batch.
    """
    if not isinstance(obj, Mapping):
        raise WireError(
            f"a telemetry batch is a JSON object with vehicle_id, boot_id, seq and samples, "
            f"got {type(obj).__name__}"
        )
    vehicle_id = _string(obj, "vehicle_id", "the bus", required=True)
    if not vehicle_id:
        raise WireError("vehicle_id: expected a non-empty string naming the bus, got ''")
    boot_id = _string(obj, "boot_id", "new each time the sender starts", required=True)
    seq = obj.get("seq")
    if isinstance(seq, float) and seq.is_integer() and 0 <= seq < 2**63:
        seq = int(seq)  # JSON has one number type: 17.0 is the integer 17
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise WireError(
            f"seq: expected an integer >= 0 (the batch's number within the boot), got {seq!r}"
        )
    if seq >= 2**64:
        # the protobuf form's uint64: a JSON batch the protobuf one cannot carry was
        # accepted and held, and failed later where the batch is encoded again
        raise WireError(f"seq: expected an integer below 2**64 (protobuf uint64), got {seq}")
    route_id = _string(obj, "route_id", "the scheduled route", required=False)
    rows = obj.get("samples")
    if not isinstance(rows, list):
        raise WireError(f"samples: expected a list of sample objects, got {type(rows).__name__}")
    if len(rows) > MAX_SAMPLES:
        raise WireError(f"samples: at most {MAX_SAMPLES} samples per batch, got {len(rows)}")
    columns = set(TEXT_COLUMNS)
    samples = []
    for i, row in enumerate(rows):
        where = f"samples[{i}]"
        if not isinstance(row, Mapping):
            raise WireError(f"{where}: expected an object, got {type(row).__name__}")
        t = row.get("time")
        if isinstance(t, bool) or not isinstance(t, int | float):
            raise WireError(f"{where}.time: expected a number of seconds, got {t!r}")
        try:
            time_s = float(t)
        except OverflowError:
            time_s = math.inf
        if not math.isfinite(time_s):
            raise WireError(f"{where}.time: expected finite seconds, got {t!r}")
        vid = row.get("vehicle_id", vehicle_id)
        if vid != vehicle_id:
            raise WireError(
                f"{where}.vehicle_id: {vid!r} is not the batch's {vehicle_id!r}; a batch holds "
                "one vehicle's samples"
            )
        route = row.get("route_id", route_id)
        if not isinstance(route, str):
            raise WireError(f'{where}.route_id: expected a string ("" = unknown), got {route!r}')
        values = []
        for name in CHANNELS:
            if name in row:
                columns.add(name)
                v = row[name]
                values.append(_NAN if v is None else _number(v, f"{where}.{name}"))
            else:
                values.append(_NAN)
        samples.append(Sample(time_s, vehicle_id, route, *values))
    return TelemetryBatch(vehicle_id, boot_id, seq, tuple(samples), frozenset(columns))


def prediction_to_json(prediction: Prediction) -> dict[str, Any]:
    """A prediction as a JSON-ready dict: its fields in column order, NaN as ``None``.

    Parameters
    ----------
    prediction : Prediction
        The record.

    Returns
    -------
    dict
        Field name -> value (float, int, str or None).
    """
    return {k: _plain(v) for k, v in zip(prediction._fields, prediction, strict=True)}


def trip_to_json(trip: TripSummary) -> dict[str, Any]:
    """A trip summary as a JSON-ready dict: trips CSV columns first, NaN as ``None``.

    Parameters
    ----------
    trip : TripSummary
        The record.

    Returns
    -------
    dict
        Field name -> value (float, int, str or None).
    """
    return {k: _plain(v) for k, v in trip.to_dict().items()}


def _plain(v: Any) -> Any:
    """A JSON-ready scalar: NaN -> None, numpy scalars -> Python numbers."""
    if isinstance(v, str | bool) or v is None:
        return v
    if isinstance(v, int):
        return int(v)
    if isinstance(v, float):
        return None if math.isnan(v) else float(v)
    item = getattr(v, "item", None)  # numpy scalar
    return _plain(item()) if callable(item) else v


def _string(obj: Mapping[str, Any], key: str, what: str, required: bool) -> str:
    """obj[key] as a string, or WireError naming the key."""
    if key not in obj:
        if required:
            raise WireError(f"{key}: missing; expected a string ({what})")
        return ""
    v = obj[key]
    if not isinstance(v, str):
        raise WireError(f"{key}: expected a string ({what}), got {v!r}")
    return v


def _number(v: Any, where: str) -> float:
    """A JSON number as a float (NaN allowed), or WireError naming the field."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise WireError(f"{where}: expected a number or null, got {v!r}")
    try:
        f = float(v)
    except OverflowError:
        raise WireError(f"{where}: {v!r} is too large for a float") from None
    if math.isinf(f):
        raise WireError(f"{where}: expected a finite number or null, got {v!r}")
    return f


__all__ = ["batch_from_json", "batch_to_json", "prediction_to_json", "trip_to_json"]

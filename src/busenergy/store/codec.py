"""Encoding of a profile's arrays as a checksummed binary blob (pure functions).

A blob is ``np.save`` of one float64 array of shape (4, n_points): its rows are
``distance_m``, ``rci_m_s2``, ``time_s``, ``aux_power_w`` (:data:`ARRAY_FIELDS`), each
indexed by distance-grid point. ``np.save`` keeps every bit (NaN payloads, -0.0), so
arrays round-trip exactly. The checksum is the SHA-256 of the blob, in hex.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from typing import Any

import numpy as np

from busenergy.profiles.profile import FloatArray, RouteProfile

#: Rows of a profile blob, in order.
ARRAY_FIELDS: tuple[str, ...] = ("distance_m", "rci_m_s2", "time_s", "aux_power_w")


class BlobError(ValueError):
    """A blob that does not decode to the expected arrays (internal; the store words it)."""


def checksum(blob: bytes) -> str:
    """SHA-256 of ``blob`` as 64 hex digits."""
    return hashlib.sha256(blob).hexdigest()


def encode_arrays(profile: RouteProfile) -> bytes:
    """The profile's four arrays as one ``np.save`` blob of shape (4, n_points)."""
    stacked = np.stack([getattr(profile, name) for name in ARRAY_FIELDS]).astype("<f8", copy=False)
    buf = io.BytesIO()
    np.save(buf, stacked, allow_pickle=False)
    return buf.getvalue()


def decode_arrays(blob: bytes, n_points: int) -> dict[str, FloatArray]:
    """Inverse of :func:`encode_arrays`; raises :class:`BlobError` unless shape (4, n_points)."""
    try:
        arr = np.load(io.BytesIO(blob), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise BlobError(f"blob does not decode ({exc})") from exc
    if not isinstance(arr, np.ndarray):
        raise BlobError("blob does not hold one array")
    if arr.dtype != np.float64:
        raise BlobError(f"blob has dtype {arr.dtype}, expected float64")
    if arr.shape != (len(ARRAY_FIELDS), n_points):
        raise BlobError(f"blob has shape {arr.shape}, expected ({len(ARRAY_FIELDS)}, {n_points})")
    return {name: np.array(arr[i], dtype=np.float64) for i, name in enumerate(ARRAY_FIELDS)}


def encode_json(data: dict[str, Any]) -> str:
    """``data`` as JSON text (NaN and infinities allowed, keys kept in order)."""
    return json.dumps(data, allow_nan=True)


def decode_json(text: str) -> dict[str, Any]:
    """Inverse of :func:`encode_json`; raises :class:`BlobError` unless a JSON object."""
    try:
        data = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise BlobError(f"JSON does not decode ({exc})") from exc
    if not isinstance(data, dict):
        raise BlobError("JSON is not an object")
    return data


def float_from_db(value: float | None) -> float:
    """A float read back from the database: SQLite stores NaN as NULL, so NULL is NaN."""
    return math.nan if value is None else float(value)


def checked_number(value: Any, name: str, kind: type[int] | type[float] = float) -> Any:
    """A number column of a profile row, or :class:`BlobError` naming it: a SQLite column
    holds any type, and text written over a count or a mass was a ValueError traceback in
    every command that reads profiles (the checksum covers the arrays only)."""
    try:
        if kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError
            return value
        return float_from_db(value)
    except (TypeError, ValueError):
        what = "a whole number" if kind is int else "a number"
        raise BlobError(f"{name} holds {value!r}, not {what}") from None

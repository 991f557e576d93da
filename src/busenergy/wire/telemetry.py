"""Telemetry batches <-> protobuf bytes (``proto/busenergy/v1/telemetry.proto``).

A :class:`~busenergy.records.TelemetryBatch` travels as one ``busenergy.v1.TelemetryBatch``:
the ids, the batch's route, the first sample's time in milliseconds, per-sample time steps,
and one fixed-point, delta-encoded ``Channel`` per telemetry column of the feed. How a
value travels (telemetry.proto's ``Channel``):

- the encoder rounds ``value * 10**decimals`` to the nearest integer (half to even);
- the decoder divides that integer by ``10**decimals``. Both operands are exact floats
  (integers below 2**53, powers of ten up to 10**15), so IEEE division gives the correctly
  rounded float of the decimal ``integer * 10**-decimals``: a value written with at most
  ``decimals`` decimals (the simulator's CSV, :data:`EXACT_DECIMALS`) comes back bit for
  bit (but for ``-0.0``, which comes back as ``0.0``). Multiplying by ``0.1**decimals``
  would not: 0.1 is not a float.

Times are whole milliseconds (``t0_ms`` and ``time_deltas_ms``): the contract's times with
up to 3 decimals round-trip exactly, finer times are rounded to the millisecond.

What the wire does not carry: per-sample vehicle and route ids (one per batch: every sample
of a batch has the batch's ``vehicle_id`` and route), and whether the feed had the text
columns ``route_id`` (the wire always has a route, ``""`` = unknown). So a decoded batch's
``columns`` are :data:`TEXT_COLUMNS` plus the channels that were set; the batching helpers
(:mod:`busenergy.wire.batching`) build batches in that form, so they round-trip exactly.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from itertools import accumulate, repeat
from types import MappingProxyType
from typing import Final, cast

from google.protobuf.message import DecodeError

from busenergy.records import SAMPLE_FIELDS, Sample, TelemetryBatch
from busenergy.telemetry.columns import CSV_DECIMALS
from busenergy.wire._pb import telemetry_pb2
from busenergy.wire.errors import WireError

#: Wire-format version of ``TelemetryBatch.version`` this module writes and reads.
WIRE_VERSION: Final = 1

#: Most samples in one batch (100 per second of a 10 Hz feed is 10; room for 200 Hz).
MAX_SAMPLES: Final = 200

#: Default largest message :func:`decode_batch` accepts; 200 samples of every channel at
#: their worst take about 25 000 [bytes].
MAX_BATCH_BYTES: Final = 65_536

#: Largest fixed-point scale a channel may use: 10**15 is still an exact float.
MAX_DECIMALS: Final = 15

#: Largest magnitude of a fixed-point integer: 2**53, so that it is an exact float.
MAX_FIXED_POINT: Final = 2**53

#: Columns that are always part of a decoded batch's ``columns`` (they are not channels).
TEXT_COLUMNS: Final[frozenset[str]] = frozenset({"time", "vehicle_id", "route_id"})

#: The channels, in contract (and :class:`~busenergy.records.Sample` field) order.
CHANNELS: Final[tuple[str, ...]] = SAMPLE_FIELDS[3:]

#: Decimals of busenergy's telemetry CSV (:data:`busenergy.telemetry.columns.CSV_DECIMALS`,
#: without ``time``): with these every value of such a file round-trips bit-exactly.
EXACT_DECIMALS: Final[Mapping[str, int]] = MappingProxyType(
    {name: CSV_DECIMALS[name] for name in CHANNELS}
)

#: The encoder's default decimals per channel: what the sensors resolve, coarser than
#: :data:`EXACT_DECIMALS` where that buys bytes (benchmarks/bench_wire.py measures both on
#: the simulator's 10 Hz feed). Position 1e-6 deg (0.11 m, well inside GPS error), heading
#: 0.1 deg, speed 0.001 m/s (CAN resolves 1/256 km/h = 0.0011 m/s), odometer 0.1 m (J1939's
#: high-resolution odometer: 5 m), battery and inverter voltage and current 0.01 V and A
#: (J1939 resolves 0.05, so CAN values travel exactly), bellows 0.1 kPa, ambient 0.001 degC,
#: state of charge 0.0001 %. Pass ``decimals=EXACT_DECIMALS`` to :func:`encode_batch` for an
#: exact round trip of the simulator's CSV.
DEFAULT_DECIMALS: Final[Mapping[str, int]] = MappingProxyType(
    {
        "lat": 6,
        "lon": 6,
        "heading": 1,
        "speed": 3,
        "distance": 1,
        "battery_voltage": 2,
        "battery_current": 2,
        "drive_voltage": 2,
        "drive_current": 2,
        "bellow_front": 1,
        "bellow_rear": 1,
        "bellow_middle": 1,
        "ambient_temperature": 3,
        "soc": 4,
    }
)

_CHANNEL_INDEX: Final = {name: SAMPLE_FIELDS.index(name) for name in CHANNELS}
_MAX_TIME_MS: Final = 2**62
_MAX_STEP_MS: Final = 2**32 - 1


def resolve_decimals(decimals: Mapping[str, int] | None = None) -> dict[str, int]:
    """The decimals per channel: :data:`DEFAULT_DECIMALS` with ``decimals`` laid over them.

    Parameters
    ----------
    decimals : mapping of str to int, optional
        Channel name -> decimals (0..15) for the channels to change.

    Returns
    -------
    dict of str to int
        Decimals of every channel, in :data:`CHANNELS` order.

    Raises
    ------
    WireError
        For an unknown channel name or decimals outside 0..15.
    """
    out = dict(DEFAULT_DECIMALS)
    for name, k in (decimals or {}).items():
        if name not in _CHANNEL_INDEX:
            raise WireError(
                f"decimals for unknown channel {name!r}; channels: {', '.join(CHANNELS)}"
            )
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= MAX_DECIMALS:
            raise WireError(
                f"decimals of channel {name} must be an int in 0..{MAX_DECIMALS}, got {k!r}"
            )
        out[name] = k
    return out


def wire_columns(columns: Iterable[str]) -> frozenset[str]:
    """The ``columns`` a batch has after a trip over the wire.

    Parameters
    ----------
    columns : iterable of str
        A feed's columns (e.g. :attr:`busenergy.telemetry.TelemetryTable.present`).

    Returns
    -------
    frozenset of str
        :data:`TEXT_COLUMNS` plus those of ``columns`` that are channels.
    """
    return TEXT_COLUMNS | (frozenset(columns) & frozenset(CHANNELS))


def encode_batch(
    batch: TelemetryBatch,
    route_id: str | None = None,
    decimals: Mapping[str, int] | None = None,
) -> bytes:
    """Serialize a telemetry batch to ``busenergy.v1.TelemetryBatch`` bytes.

    Parameters
    ----------
    batch : TelemetryBatch
        At most :data:`MAX_SAMPLES` samples of ``batch.vehicle_id``, in time order, finite
        times. A channel is sent for every column of ``batch.columns`` that is a channel
        (values of other columns are not sent).
    route_id : str, optional
        The batch's route. Default: the samples' common ``route_id`` (``""`` for no
        samples); it is an error when the samples disagree.
    decimals : mapping of str to int, optional
        Decimals per channel over :data:`DEFAULT_DECIMALS`; ``EXACT_DECIMALS`` for an exact
        round trip of the simulator's CSV.

    Returns
    -------
    bytes
        The serialized message.

    Raises
    ------
    WireError
        When the batch cannot travel: too many samples, samples of another vehicle or of
        several routes, a time that is NaN, infinite or earlier than the previous one, an
        infinite value, or a value too large for its decimals.
    """
    samples = batch.samples
    n = len(samples)
    if n > MAX_SAMPLES:
        raise WireError(
            f"batch of {batch.vehicle_id} has {n} samples; at most {MAX_SAMPLES} travel in "
            "one message: split it with busenergy.wire.batches_from_samples"
        )
    for i, s in enumerate(samples):
        if s.vehicle_id != batch.vehicle_id:
            raise WireError(
                f"sample {i} is of vehicle {s.vehicle_id!r}, the batch of {batch.vehicle_id!r}; "
                "a batch holds one vehicle's samples"
            )
    if route_id is None:
        routes = {s.route_id for s in samples}
        if len(routes) > 1:
            raise WireError(
                f"samples of one batch are on several routes ({', '.join(sorted(routes))}); "
                "start a new batch at each route change (busenergy.wire.batches_from_samples)"
            )
        route_id = routes.pop() if routes else ""
    scales = resolve_decimals(decimals)
    try:
        msg = telemetry_pb2.TelemetryBatch(
            version=WIRE_VERSION,
            vehicle_id=batch.vehicle_id,
            boot_id=batch.boot_id,
            seq=batch.seq,
            route_id=route_id,
        )
    except (TypeError, ValueError) as exc:  # a non-str id, unencodable text, seq >= 2**64
        raise WireError(
            f"batch of {batch.vehicle_id!r} cannot travel ({exc}); ids are UTF-8 text and seq "
            "is below 2**64"
        ) from exc
    times_ms = [_time_ms(s.time, i) for i, s in enumerate(samples)]
    if times_ms:
        msg.t0_ms = times_ms[0]
        steps = [b - a for a, b in zip(times_ms, times_ms[1:], strict=False)]
        for i, step in enumerate(steps, start=1):
            if not 0 <= step <= _MAX_STEP_MS:
                raise WireError(
                    f"sample {i} of {batch.vehicle_id} is {step} ms after the previous one; "
                    f"samples must be in time order, at most {_MAX_STEP_MS} ms apart"
                )
        msg.time_deltas_ms.extend(steps)
    for name in CHANNELS:
        if name in batch.columns:
            _encode_channel(getattr(msg, name), name, samples, scales[name])
    out: bytes = msg.SerializeToString()
    return out


def decode_batch(data: bytes, max_bytes: int = MAX_BATCH_BYTES) -> TelemetryBatch:
    """Parse ``busenergy.v1.TelemetryBatch`` bytes into a telemetry batch.

    Parameters
    ----------
    data : bytes
        One serialized message (bytes, bytearray or memoryview).
    max_bytes : int
        Largest message accepted [bytes].

    Returns
    -------
    TelemetryBatch
        The samples (each with the batch's vehicle and route id, NaN where a channel has no
        value or is not set) and the columns (:data:`TEXT_COLUMNS` plus the set channels).

    Raises
    ------
    WireError
        For anything but a valid message: not bytes, larger than ``max_bytes``, not a
        protobuf message or with strings that are not UTF-8, a version other than
        :data:`WIRE_VERSION`, an empty ``vehicle_id``, more than :data:`MAX_SAMPLES`
        samples, a channel whose decimals, missing bitmap or number of values does not fit
        the samples.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"a telemetry batch is bytes, got {type(data).__name__}")
    if len(data) > max_bytes:
        raise WireError(
            f"telemetry message of {len(data)} bytes exceeds the limit of {max_bytes} bytes; "
            f"a batch holds at most {MAX_SAMPLES} samples"
        )
    msg = telemetry_pb2.TelemetryBatch()
    try:
        msg.ParseFromString(bytes(data))
    except DecodeError as exc:
        raise WireError(
            f"malformed telemetry message ({exc}): not a busenergy.v1.TelemetryBatch, cut "
            "short, or an id (vehicle_id, boot_id, route_id) that is not UTF-8"
        ) from exc
    if msg.version != WIRE_VERSION:
        raise WireError(
            f"telemetry message has wire version {msg.version}; this reader understands "
            f"version {WIRE_VERSION} (0 = not a busenergy.v1.TelemetryBatch; higher = a newer "
            "sender: upgrade busenergy)"
        )
    vehicle_id = msg.vehicle_id
    if not vehicle_id:
        raise WireError("telemetry message has an empty vehicle_id; every batch names its bus")
    has_samples = msg.HasField("t0_ms")
    n = 1 + len(msg.time_deltas_ms) if has_samples else 0
    if not has_samples and msg.time_deltas_ms:
        raise WireError(
            f"telemetry message of {vehicle_id} has time_deltas_ms but no t0_ms; the first "
            "sample's time is t0_ms"
        )
    if n > MAX_SAMPLES:
        raise WireError(
            f"telemetry message of {vehicle_id} has {n} samples; at most {MAX_SAMPLES} allowed"
        )
    times = [ms / 1000 for ms in accumulate(msg.time_deltas_ms, initial=msg.t0_ms)]
    if not has_samples:
        times = []
    # the times only grow from t0 (unsigned deltas): the ends are the largest in magnitude.
    # A time the encoder refuses is refused here too, by its test on the float seconds (2**62
    # ms rounds up to a float past the limit): a decoded batch can always be sent on.
    for end in (0, n - 1) if times else ():
        if abs(times[end]) * 1000 >= _MAX_TIME_MS:
            raise WireError(
                f"telemetry message of {vehicle_id}: sample {end} has time {times[end]!r} s; "
                "times must be below 4.6e15 s in magnitude"
            )
    columns = set(TEXT_COLUMNS)
    values: list[Iterable[float]] = []
    for name in CHANNELS:
        if msg.HasField(name):
            values.append(_decode_channel(getattr(msg, name), name, n, vehicle_id))
            columns.add(name)
        else:
            values.append(repeat(math.nan, n))
    samples = tuple(
        map(Sample._make, zip(times, repeat(vehicle_id), repeat(msg.route_id), *values))
    )
    return TelemetryBatch(vehicle_id, msg.boot_id, msg.seq, samples, frozenset(columns))


def _time_ms(time_s: float, i: int) -> int:
    """A sample time in whole milliseconds, or WireError for NaN, inf or out of range."""
    if not math.isfinite(time_s) or abs(time_s) * 1000 >= _MAX_TIME_MS:
        raise WireError(
            f"sample {i} has time {time_s!r}; times must be finite seconds (|time| < 4.6e15)"
        )
    return round(time_s * 1000)


def _encode_channel(
    ch: telemetry_pb2.Channel, name: str, samples: tuple[Sample, ...], decimals: int
) -> None:
    """Fill one Channel from the samples' values of column ``name``."""
    idx = _CHANNEL_INDEX[name]
    scale = float(10**decimals)
    ch.SetInParent()
    if decimals != DEFAULT_DECIMALS[name]:  # not set = the channel's default (the .proto)
        ch.decimals = decimals
    deltas: list[int] = []
    missing = 0
    prev = 0
    for i, s in enumerate(samples):
        v = cast(float, s[idx])
        if v != v:  # NaN: an empty value
            missing |= 1 << i
            continue
        try:
            q = round(v * scale)
        except OverflowError:
            raise WireError(
                f"sample {i}: {name} = {v!r}; the wire carries finite values or NaN (empty)"
            ) from None
        if abs(q) > MAX_FIXED_POINT:
            raise WireError(
                f"sample {i}: {name} = {v!r} does not fit {decimals} decimals "
                f"(|value| * 10**{decimals} must be <= 2**53); encode with fewer decimals"
            )
        deltas.append(q - prev)
        prev = q
    ch.deltas.extend(deltas)
    if missing:
        ch.missing = missing.to_bytes((len(samples) + 7) // 8, "little")


def _decode_channel(ch: telemetry_pb2.Channel, name: str, n: int, vehicle_id: str) -> list[float]:
    """One channel's values (NaN where missing), or WireError when it does not fit n samples."""
    where = f"telemetry message of {vehicle_id}, channel {name}"
    decimals = ch.decimals if ch.HasField("decimals") else DEFAULT_DECIMALS[name]
    if not 0 <= decimals <= MAX_DECIMALS:
        raise WireError(f"{where}: decimals must be 0..{MAX_DECIMALS}, got {decimals}")
    missing_bytes = ch.missing
    missing = 0
    if missing_bytes:
        if len(missing_bytes) != (n + 7) // 8:
            raise WireError(
                f"{where}: missing bitmap of {len(missing_bytes)} bytes for {n} samples; "
                f"expected {(n + 7) // 8} (or none)"
            )
        missing = int.from_bytes(missing_bytes, "little")
        if missing >> n:
            raise WireError(f"{where}: missing bitmap marks samples past the last of {n}")
    n_values = n - missing.bit_count()
    deltas = ch.deltas
    if len(deltas) != n_values:
        raise WireError(
            f"{where}: {len(deltas)} values for {n} samples of which {n - n_values} are "
            f"missing; expected {n_values} (inconsistent channel lengths)"
        )
    ints = list(accumulate(deltas))
    if ints and max(map(abs, ints)) > MAX_FIXED_POINT:
        raise WireError(f"{where}: a fixed-point value exceeds 2**53")
    scale = float(10**decimals)
    if not missing:
        return [q / scale for q in ints]
    out = [math.nan] * n
    it = iter(ints)
    for i in range(n):
        if not (missing >> i) & 1:
            out[i] = next(it) / scale
    return out


__all__ = [
    "CHANNELS",
    "DEFAULT_DECIMALS",
    "EXACT_DECIMALS",
    "MAX_BATCH_BYTES",
    "MAX_DECIMALS",
    "MAX_FIXED_POINT",
    "MAX_SAMPLES",
    "TEXT_COLUMNS",
    "WIRE_VERSION",
    "decode_batch",
    "encode_batch",
    "resolve_decimals",
    "wire_columns",
]

"""Fuzzing the wire decoders and the broker ingest: whatever arrives, nothing but WireError.

Beyond random bytes (test_telemetry_wire.py), hostile messages built field by field: a
valid ``TelemetryBatch`` whose fields Hypothesis sets to any value the protobuf schema
allows (huge or negative decimals, deltas that overflow, missing bitmaps and value counts
that do not fit, absurd times, strings that are not ids); JSON batches of any shape; the
prediction and GTFS-Realtime decoders on random and mutated bytes; and the transports'
``ingest_message`` on all of it, which must answer every message with an ack and never
raise.
"""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from busenergy.records import SAMPLE_FIELDS, Sample, TelemetryBatch
from busenergy.wire import (
    WireError,
    batch_from_json,
    batch_to_json,
    decode_batch,
    decode_prediction,
    decode_prediction_batch,
    decode_trip,
    encode_batch,
    vehicle_positions_from_feed,
)
from busenergy.wire._pb import telemetry_pb2

CHANNELS = [f.name for f in telemetry_pb2.TelemetryBatch.DESCRIPTOR.fields if f.number >= 8]
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

INT64 = st.integers(-(2**63), 2**63 - 1)
TEXT = st.text(max_size=12) | st.sampled_from(["", "bus7", "a.b", "x/y", "\x00", "é" * 3])


def sample_batch(n: int) -> TelemetryBatch:
    """A valid batch of ``n`` samples at 10 Hz with every channel set."""
    rows = []
    for i in range(n):
        values = {name: 1.0 + i for name in SAMPLE_FIELDS}
        values.update(vehicle_id="bus7", route_id="401-A", time=1.7e9 + 0.1 * i)
        values.update(lat=51.44, lon=5.47, soc=80.0 - 0.01 * i, heading=90.0)
        rows.append(Sample(**values))
    return TelemetryBatch("bus7", "boot-1", 3, tuple(rows))


def valid_message(n: int = 5) -> telemetry_pb2.TelemetryBatch:
    msg = telemetry_pb2.TelemetryBatch()
    msg.ParseFromString(encode_batch(sample_batch(n)))
    return msg


@st.composite
def hostile_channel(draw: st.DrawFn, channel: Any) -> None:
    if draw(st.booleans()):
        channel.decimals = draw(st.integers(-(2**31), 2**31 - 1) | st.integers(-3, 20))
    if draw(st.booleans()):
        del channel.deltas[:]
        channel.deltas.extend(draw(st.lists(INT64, max_size=12)))
    if draw(st.booleans()):
        channel.missing = draw(st.binary(max_size=6))
    if draw(st.booleans()):
        channel.Clear()


@st.composite
def hostile_batches(draw: st.DrawFn) -> bytes:
    msg = valid_message(draw(st.integers(0, 8)))
    if draw(st.booleans()):
        msg.version = draw(st.integers(0, 2**32 - 1) | st.just(1))
    if draw(st.booleans()):
        msg.vehicle_id = draw(TEXT)
    if draw(st.booleans()):
        msg.boot_id = draw(TEXT)
    if draw(st.booleans()):
        msg.seq = draw(st.integers(0, 2**64 - 1))
    if draw(st.booleans()):
        msg.route_id = draw(TEXT)
    if draw(st.booleans()):
        msg.t0_ms = draw(INT64)
    elif draw(st.booleans()):
        msg.ClearField("t0_ms")
    if draw(st.booleans()):
        del msg.time_deltas_ms[:]
        msg.time_deltas_ms.extend(draw(st.lists(st.integers(0, 2**32 - 1), max_size=12)))
    for name in draw(st.lists(st.sampled_from(CHANNELS), max_size=5, unique=True)):
        draw(hostile_channel(getattr(msg, name)))
    data = msg.SerializeToString()
    if draw(st.booleans()):  # and then a few bytes changed
        raw = bytearray(data)
        for _ in range(draw(st.integers(1, 3))):
            if raw:
                raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
        data = bytes(raw)
    return data


def decodes_or_wire_error(fn: Any, data: Any) -> Any:
    try:
        return fn(data)
    except WireError:
        return None


@FUZZ
@given(hostile_batches())
def test_hostile_batches_raise_nothing_but_wire_error(data: bytes) -> None:
    batch = decodes_or_wire_error(decode_batch, data)
    if batch is not None:  # what decodes is a valid batch that encodes again
        assert isinstance(batch, TelemetryBatch) and batch.vehicle_id
        assert batch.seq >= 0
        again = decodes_or_wire_error(decode_batch, encode_batch(batch))
        assert again is None or again.vehicle_id == batch.vehicle_id


@pytest.mark.parametrize("first", [True, False])
def test_a_time_the_encoder_refuses_is_refused_by_the_decoder(first: bool) -> None:
    """Regression (found by the fuzz test above): 2**62 - 1 ms decoded to a float of seconds
    that rounds up past the encoder's limit, so a decoded batch could not be sent on."""
    msg = valid_message(3)
    edge = 2**62 - 1 - (0 if first else 2 * 2**31)
    msg.t0_ms = edge
    del msg.time_deltas_ms[:]
    msg.time_deltas_ms.extend([0, 0] if first else [2**31, 2**31])
    with pytest.raises(WireError, match=r"has time 4611686018427388\.0 s; times must be below"):
        decode_batch(msg.SerializeToString())
    msg.t0_ms = edge - 2000  # two seconds inside: decodes, and encodes again
    batch = decode_batch(msg.SerializeToString())
    assert decode_batch(encode_batch(batch)).samples == batch.samples


JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | TEXT,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(TEXT, inner, max_size=4),
    max_leaves=20,
)


@st.composite
def hostile_json(draw: st.DrawFn) -> Any:
    obj = batch_to_json(sample_batch(draw(st.integers(0, 4))))
    if draw(st.booleans()):
        return draw(JSON)
    for key in draw(st.lists(st.sampled_from(sorted(obj)), max_size=4, unique=True)):
        if draw(st.booleans()):
            del obj[key]
        else:
            obj[key] = draw(JSON)
    if draw(st.booleans()) and isinstance(obj.get("samples"), list) and obj["samples"]:
        sample = obj["samples"][0]
        if isinstance(sample, dict) and sample:
            sample[draw(st.sampled_from(sorted(sample)))] = draw(JSON)
    return obj


@FUZZ
@given(hostile_json())
def test_hostile_json_batches_raise_nothing_but_wire_error(obj: Any) -> None:
    decodes_or_wire_error(batch_from_json, obj)


@FUZZ
@given(st.binary(max_size=400))
@pytest.mark.parametrize(
    "decoder",
    [decode_prediction, decode_trip, decode_prediction_batch, vehicle_positions_from_feed],
    ids=["prediction", "trip", "prediction_batch", "gtfs_rt"],
)
def test_other_decoders_on_random_bytes(decoder: Any, data: bytes) -> None:
    decodes_or_wire_error(decoder, data)


@FUZZ
@given(st.data())
def test_ingest_answers_every_message(data: st.DataObject) -> None:
    """The broker transports' ingest: an ack for everything, never an exception."""
    from busenergy.service.security import IngestGuard, IngestLimits
    from busenergy.service.transports._common import TransportStats, ingest_message

    payload = data.draw(hostile_batches() | st.binary(max_size=300), label="payload")
    subject_vid = data.draw(st.sampled_from(["bus7", "other", None]), label="subject")
    service = _Service()
    guard = IngestGuard(IngestLimits(rate_batches_s=data.draw(st.sampled_from([0.0, 1.0]))))
    ack = ingest_message(service, "nats", payload, TransportStats(), subject_vid, guard)  # type: ignore[arg-type]
    assert ack.outcome in {"accepted", "rejected", "unavailable"}
    if ack.outcome == "rejected":
        assert ack.error and service.rejected == 1 and guard.total == 1
    if ack.outcome == "accepted":
        assert service.submitted == 1


class _Service:
    """The part of FleetService the ingest calls (the engines are tested elsewhere)."""

    def __init__(self) -> None:
        self.rejected = 0
        self.submitted = 0

    def reject(self, transport: str, reason: str) -> None:
        self.rejected += 1

    def submit(self, batch: TelemetryBatch, transport: str) -> Any:
        from busenergy.service import Outcome

        self.submitted += 1
        return Outcome.ACCEPTED

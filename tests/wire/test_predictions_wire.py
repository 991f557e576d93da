"""Prediction, TripEvent and PredictionBatch <-> protobuf: exact round trips and rejections."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from wire_helpers import same_value

from busenergy.records import PREDICTION_COLUMNS, TRIPS_COLUMNS, Prediction, TripSummary
from busenergy.wire import (
    WireError,
    decode_prediction,
    decode_prediction_batch,
    decode_trip,
    encode_prediction,
    encode_prediction_batch,
    encode_trip,
)
from busenergy.wire._pb import prediction_pb2


def prediction(**over: object) -> Prediction:
    values: dict[str, object] = {name: float(i) + 0.25 for i, name in enumerate(PREDICTION_COLUMNS)}
    values.update(vehicle_id="bus-1", route_id="401-A", trip="401-A/bus-1/17", checks=5)
    values.update(error_pct=math.nan, reliability=-0.0)
    values.update(over)
    return Prediction(**values)  # type: ignore[arg-type]


TRIP = TripSummary(
    "bus-1",
    "401-A",
    "t-9",
    1.7e9,
    1.7e9 + 1800.5,
    10_512.25,
    25.5,
    24.0,
    25.1,
    "updated",
    "complete",
    drive_kwh=math.nan,
    aux_kwh=3.25,
    mass_kg=21_000.0,
    aux_gain=1.1,
    flags="gap_bridged;x",
    n_samples=18_000,
)


def same_prediction(a: Prediction, b: Prediction) -> bool:
    return all(same_value(x, y) for x, y in zip(a, b, strict=True))


def same_trip(a: TripSummary, b: TripSummary) -> bool:
    da, db = a.to_dict(), b.to_dict()
    return da.keys() == db.keys() and all(same_value(da[k], db[k]) for k in da)


def test_message_fields_are_the_records_fields() -> None:
    # same names, so a reader of the .proto sees the CSV columns
    assert [f.name for f in prediction_pb2.Prediction.DESCRIPTOR.fields] == list(PREDICTION_COLUMNS)
    names = [f.name for f in prediction_pb2.TripEvent.DESCRIPTOR.fields]
    assert names[: len(TRIPS_COLUMNS)] == list(TRIPS_COLUMNS)
    assert names == list(TripSummary.__dataclass_fields__)


def test_prediction_round_trips_with_nan() -> None:
    p = prediction()
    back = decode_prediction(encode_prediction(p))
    assert same_prediction(back, p)
    assert math.isnan(back.error_pct) and type(back.checks) is int


def test_trip_round_trips() -> None:
    assert same_trip(decode_trip(encode_trip(TRIP)), TRIP)


def test_prediction_batch_round_trips() -> None:
    ps = [prediction(time=1.7e9 + i, checks=i) for i in range(5)]
    got_p, got_t = decode_prediction_batch(encode_prediction_batch(ps, [TRIP]))
    assert len(got_p) == 5 and all(same_prediction(a, b) for a, b in zip(got_p, ps, strict=True))
    assert len(got_t) == 1 and same_trip(got_t[0], TRIP)
    assert decode_prediction_batch(encode_prediction_batch([])) == ((), ())


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=19, max_size=19))
def test_any_float_round_trips(values: list[float]) -> None:
    names = [n for n in PREDICTION_COLUMNS if n not in ("vehicle_id", "route_id", "trip", "checks")]
    p = prediction(**dict(zip(names, values, strict=False)))
    assert same_prediction(decode_prediction(encode_prediction(p)), p)


def test_prediction_batch_version_is_checked() -> None:
    data = prediction_pb2.PredictionBatch(version=3).SerializeToString()
    with pytest.raises(WireError, match="wire version 3; this reader understands version 1"):
        decode_prediction_batch(data)
    with pytest.raises(WireError, match="wire version 0"):
        decode_prediction_batch(b"")


@pytest.mark.parametrize("decode", [decode_prediction, decode_trip, decode_prediction_batch])
def test_malformed_and_oversized_are_rejected(decode: object) -> None:
    with pytest.raises(WireError, match="malformed busenergy.v1"):
        decode(b"\xff\xff\xff")  # type: ignore[operator]
    with pytest.raises(WireError, match="exceeds the limit of 2 bytes"):
        decode(b"\x08\x01\x08", max_bytes=2)  # type: ignore[operator]
    with pytest.raises(WireError, match="is bytes, got int"):
        decode(3)  # type: ignore[operator]


def test_records_that_cannot_travel_are_rejected() -> None:
    with pytest.raises(WireError, match="prediction of 'bus-1' cannot travel"):
        encode_prediction(prediction(checks=-1))
    with pytest.raises(WireError, match="trip 't-9' cannot travel"):
        encode_trip(TripSummary(**{**TRIP.to_dict(), "n_samples": -3}))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_raise_nothing_but_wire_error(data: bytes) -> None:
    for decode in (decode_prediction, decode_trip, decode_prediction_batch):
        try:
            decode(data)
        except WireError:
            pass


def test_interval_fields_absent_from_an_old_sender_read_as_nan() -> None:
    # (issue 12 point 6) a sender from before fields 22/23 never writes them: NaN, not 0
    p = prediction()
    new_fields = ("projected_low_kwh", "projected_high_kwh")
    old = {k: v for k, v in p._asdict().items() if k not in new_fields}
    data = prediction_pb2.Prediction(**old).SerializeToString()
    back = decode_prediction(data)
    assert math.isnan(back.projected_low_kwh) and math.isnan(back.projected_high_kwh)
    assert back.projected_kwh == p.projected_kwh
    batch = prediction_pb2.PredictionBatch(version=1)
    batch.predictions.add().CopyFrom(prediction_pb2.Prediction(**old))
    (got,), _ = decode_prediction_batch(batch.SerializeToString())
    assert math.isnan(got.projected_low_kwh)
    # a present 0 stays 0 (the fields have presence)
    zero = decode_prediction(encode_prediction(prediction(projected_low_kwh=0.0)))
    assert zero.projected_low_kwh == 0.0 and not math.copysign(1.0, zero.projected_low_kwh) < 0

"""TelemetryBatch <-> protobuf bytes: exact round trips, resolution, and every rejection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from wire_helpers import batch_diffs, same_value

from busenergy.errors import InputError
from busenergy.records import SAMPLE_FIELDS, Sample, TelemetryBatch
from busenergy.sim.fleet import CSV_DECIMALS
from busenergy.telemetry import TelemetryTable
from busenergy.wire import (
    DEFAULT_DECIMALS,
    EXACT_DECIMALS,
    MAX_SAMPLES,
    WireError,
    batches_from_table,
    decode_batch,
    encode_batch,
)
from busenergy.wire._pb import telemetry_pb2
from busenergy.wire.telemetry import CHANNELS, TEXT_COLUMNS, wire_columns


def all_batches(table: TelemetryTable) -> list[TelemetryBatch]:
    return [b for it in batches_from_table(table, "b00t").values() for b in it]


def batch(samples: list[Sample], columns: frozenset[str] | None = None) -> TelemetryBatch:
    cols = wire_columns(SAMPLE_FIELDS) if columns is None else columns
    return TelemetryBatch("bus-1", "boot-1", 3, tuple(samples), cols)


def sample(t: float, **values: float | str) -> Sample:
    return Sample(t, "bus-1", **values)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- round trips


def test_exact_decimals_are_the_simulators_csv_decimals() -> None:
    # the exact round trip below relies on this: EXACT_DECIMALS is a copy of the simulator's
    # the wire's exact mode is the CSV's rounding (busenergy.telemetry.columns.CSV_DECIMALS)
    assert dict(EXACT_DECIMALS) == {k: v for k, v in CSV_DECIMALS.items() if k != "time"}
    assert CSV_DECIMALS["time"] == 3  # the wire carries whole milliseconds
    assert set(DEFAULT_DECIMALS) == set(CHANNELS) == set(EXACT_DECIMALS)


@pytest.mark.parametrize("table_name", ["sim_table", "faulty_table"])
def test_simulated_csv_round_trips_exactly(table_name: str, request: pytest.FixtureRequest) -> None:
    table: TelemetryTable = request.getfixturevalue(table_name)
    batches = all_batches(table)
    assert sum(len(b.samples) for b in batches) == len(table)
    for b in batches:
        back = decode_batch(encode_batch(b, decimals=EXACT_DECIMALS))
        diffs = batch_diffs(back, b)
        assert not diffs, f"batch {b.vehicle_id}/{b.seq}: {diffs}"


def test_exact_round_trip_is_bit_exact_except_the_sign_of_zero(sim_table: TelemetryTable) -> None:
    # == would accept 0.0 for -0.0; compare the bits of every non-zero value
    for b in all_batches(sim_table)[::50]:
        back = decode_batch(encode_batch(b, decimals=EXACT_DECIMALS))
        for s, r in zip(b.samples, back.samples, strict=True):
            for x, y in zip(s, r, strict=True):
                if isinstance(x, float) and x == x and x != 0.0:
                    assert isinstance(y, float) and x.hex() == y.hex()


def test_default_decimals_are_within_half_a_unit(sim_table: TelemetryTable) -> None:
    batches = all_batches(sim_table)[::20]
    for b in batches:
        back = decode_batch(encode_batch(b))
        for name in CHANNELS:
            idx = SAMPLE_FIELDS.index(name)
            x = np.array([s[idx] for s in b.samples], dtype=float)
            y = np.array([s[idx] for s in back.samples], dtype=float)
            np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
            # half a unit of the last kept decimal, plus the float rounding of both values
            tol = 0.5 * 10.0 ** -DEFAULT_DECIMALS[name] + 4 * np.spacing(np.abs(x))
            assert (np.abs(x - y) <= tol)[~np.isnan(x)].all(), name
        times = [s.time for s in b.samples]
        assert [s.time for s in back.samples] == times  # CSV times have 3 decimals: exact


def test_missing_columns_and_nan_values_round_trip(faulty_table: TelemetryTable) -> None:
    batches = all_batches(faulty_table)
    assert not faulty_table.has_drivetrain
    with_nan = [b for b in batches if any(math.isnan(s.battery_current) for s in b.samples)]
    assert with_nan, "the faulty fixture should have NaN battery current"
    for b in with_nan:
        back = decode_batch(encode_batch(b))
        assert not back.has_drivetrain
        assert "drive_voltage" not in back.columns and "battery_current" in back.columns
        assert [math.isnan(s.battery_current) for s in back.samples] == [
            math.isnan(s.battery_current) for s in b.samples
        ]


def test_absent_channel_is_not_set_and_empty_channel_is_set() -> None:
    cols = TEXT_COLUMNS | {"lat", "soc"}
    b = batch([sample(10.0, lat=51.5), sample(10.1, lat=math.nan)], cols)
    msg = telemetry_pb2.TelemetryBatch.FromString(encode_batch(b))
    assert msg.HasField("lat") and msg.HasField("soc") and not msg.HasField("lon")
    assert list(msg.soc.deltas) == [] and msg.soc.missing == b"\x03"  # both samples empty
    assert msg.lat.missing == b"\x02"
    back = decode_batch(encode_batch(b))
    assert back.columns == cols
    assert math.isnan(back.samples[1].lat) and math.isnan(back.samples[0].lon)


def test_route_is_restored_on_every_sample_and_can_be_overridden() -> None:
    b = batch([sample(1.0, route_id="401-A"), sample(1.5, route_id="401-A")])
    back = decode_batch(encode_batch(b))
    assert [s.route_id for s in back.samples] == ["401-A", "401-A"]
    assert [s.vehicle_id for s in back.samples] == ["bus-1", "bus-1"]
    forced = decode_batch(encode_batch(b, route_id="401-B"))
    assert {s.route_id for s in forced.samples} == {"401-B"}


def test_empty_batch_round_trips() -> None:
    b = batch([])
    back = decode_batch(encode_batch(b))
    assert back == b  # no samples, so no NaN to trip tuple equality


def test_delta_encoding_on_the_wire() -> None:
    # reference values by hand: 1.25, 1.5, 1.0 at 2 decimals -> 125, 150, 100 -> 125, 25, -50
    b = batch([sample(t, speed=v) for t, v in [(0.0, 1.25), (0.1, 1.5), (0.25, 1.0)]])
    msg = telemetry_pb2.TelemetryBatch.FromString(encode_batch(b, decimals={"speed": 2}))
    assert msg.speed.decimals == 2
    assert list(msg.speed.deltas) == [125, 25, -50]
    assert msg.t0_ms == 0 and msg.HasField("t0_ms")
    assert list(msg.time_deltas_ms) == [100, 150]
    assert msg.version == 1


def test_decode_divides_by_the_power_of_ten() -> None:
    # 0.3 = 3 / 10 exactly rounded; 3 * 0.1 = 0.30000000000000004 would not round-trip
    b = batch([sample(0.0, soc=0.3), sample(0.1, soc=0.7), sample(0.2, soc=51.4442)])
    back = decode_batch(encode_batch(b, decimals={"soc": 4}))
    assert [s.soc for s in back.samples] == [0.3, 0.7, 51.4442]


# ------------------------------------------------------------------- property: exact values


@st.composite
def decimal_batches(draw: st.DrawFn) -> tuple[TelemetryBatch, dict[str, int]]:
    n = draw(st.integers(0, 40))
    decimals = {c: draw(st.integers(0, 9)) for c in CHANNELS}
    cols = [c for c in CHANNELS if draw(st.booleans())]
    t_ms = np.cumsum(draw(st.lists(st.integers(0, 5000), min_size=n, max_size=n)) or [0])
    t0 = draw(st.integers(-(10**12), 2 * 10**12))
    samples = []
    for i in range(n):
        values = {}
        for c in cols:
            if draw(st.integers(0, 9)) == 0:
                values[c] = math.nan
            else:
                m = draw(st.integers(-(10**12), 10**12))
                values[c] = m / 10 ** decimals[c]  # the float of a decimal with <= k digits
        samples.append(Sample((t0 + int(t_ms[i])) / 1000, "v", "r", **values))
    return TelemetryBatch("v", "b", 0, tuple(samples), wire_columns(cols)), decimals


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(decimal_batches())
def test_values_with_at_most_decimals_digits_round_trip_exactly(
    case: tuple[TelemetryBatch, dict[str, int]],
) -> None:
    b, decimals = case
    back = decode_batch(encode_batch(b, decimals=decimals))
    assert back.columns == b.columns
    for s, r in zip(b.samples, back.samples, strict=True):
        for x, y in zip(s, r, strict=True):
            assert same_value(x, y) or (x == 0.0 and y == 0.0)


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_raise_nothing_but_wire_error(data: bytes) -> None:
    try:
        decode_batch(data)
    except WireError:
        pass  # the only allowed failure; anything else fails the test


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 255), st.integers(0, 60))
def test_corrupted_messages_raise_nothing_but_wire_error(pos: int, byte: int, cut: int) -> None:
    good = bytearray(
        encode_batch(batch([sample(1.0 + i / 10, lat=51.4, soc=80.0 - i) for i in range(10)]))
    )
    good[pos % len(good)] = byte
    try:
        decode_batch(bytes(good[: len(good) - cut]))
    except WireError:
        pass


# ---------------------------------------------------------------------------- rejections


def _raw(**fields: object) -> bytes:
    msg = telemetry_pb2.TelemetryBatch(version=1, vehicle_id="bus-1", t0_ms=1000)
    for k, v in fields.items():
        if isinstance(v, dict):
            getattr(msg, k).CopyFrom(telemetry_pb2.Channel(**v))
        elif isinstance(v, list):
            getattr(msg, k).extend(v)
        else:
            setattr(msg, k, v)
    out: bytes = msg.SerializeToString()
    return out


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"\xff\xff\xff", "malformed telemetry message"),
        (_raw()[:-1], "malformed telemetry message"),  # cut short
        (b"\x12\x02\xff\xfe" + _raw()[2:], "not UTF-8"),  # vehicle_id bytes ff fe
        (_raw(version=2), "wire version 2; this reader understands version 1"),
        (_raw(version=0), "wire version 0"),
        (_raw(vehicle_id=""), "empty vehicle_id"),
        (_raw(time_deltas_ms=[100] * MAX_SAMPLES), "201 samples; at most 200"),
        (_raw(lat={"decimals": 7, "deltas": [1, 2, 3]}), "inconsistent channel lengths"),
        (_raw(lat={"decimals": 16, "deltas": [1]}), "decimals must be 0..15"),
        (_raw(lat={"decimals": -1, "deltas": [1]}), "decimals must be 0..15"),
        (_raw(lat={"deltas": [], "missing": b"\x01\x00"}), "expected 1 \\(or none\\)"),
        (_raw(lat={"deltas": [], "missing": b"\x03"}), "past the last of 1"),
        (_raw(lat={"deltas": [2**60]}), "exceeds 2\\*\\*53"),
    ],
)
def test_malformed_messages_are_rejected(data: bytes, match: str) -> None:
    with pytest.raises(WireError, match=match):
        decode_batch(data)


def test_time_deltas_without_t0_are_rejected() -> None:
    msg = telemetry_pb2.TelemetryBatch(version=1, vehicle_id="v", time_deltas_ms=[100])
    with pytest.raises(WireError, match="no t0_ms"):
        decode_batch(msg.SerializeToString())


def test_oversized_message_is_rejected_before_parsing() -> None:
    data = encode_batch(batch([sample(float(i), lat=51.0 + i) for i in range(100)]))
    assert decode_batch(data, max_bytes=len(data)).samples[-1].lat == 150.0
    with pytest.raises(WireError, match=f"{len(data)} bytes exceeds the limit of 100 bytes"):
        decode_batch(data, max_bytes=100)


def test_not_bytes_is_rejected() -> None:
    with pytest.raises(WireError, match="is bytes, got str"):
        decode_batch("hello")  # type: ignore[arg-type]


def test_wire_error_is_an_input_error() -> None:
    assert issubclass(WireError, InputError) and issubclass(WireError, ValueError)


@pytest.mark.parametrize(
    ("samples", "kwargs", "match"),
    [
        ([sample(float(i)) for i in range(MAX_SAMPLES + 1)], {}, "201 samples"),
        ([sample(math.nan)], {}, "sample 0 has time nan"),
        ([sample(math.inf)], {}, "sample 0 has time inf"),
        ([sample(1.0), sample(0.5)], {}, "sample 1 of bus-1 is -500 ms after"),
        ([sample(1.0, speed=math.inf)], {}, "speed = inf; the wire carries finite values"),
        ([sample(1.0, speed=1e300)], {}, "does not fit 3 decimals"),
        ([sample(1.0, route_id="A"), sample(2.0, route_id="B")], {}, "several routes"),
        ([Sample(1.0, "bus-2")], {}, "sample 0 is of vehicle 'bus-2'"),
        ([sample(1.0)], {"decimals": {"sped": 2}}, "unknown channel 'sped'"),
        ([sample(1.0)], {"decimals": {"speed": 16}}, "must be an int in 0..15"),
    ],
)
def test_batches_that_cannot_travel_are_rejected(
    samples: list[Sample], kwargs: dict[str, object], match: str
) -> None:
    with pytest.raises(WireError, match=match):
        encode_batch(batch(samples), **kwargs)  # type: ignore[arg-type]


def test_sub_millisecond_times_round_to_the_millisecond() -> None:
    back = decode_batch(encode_batch(batch([sample(1.0004), sample(1.0006)])))
    assert [s.time for s in back.samples] == [1.0, 1.001]


def test_ids_that_cannot_travel_are_rejected() -> None:
    b = TelemetryBatch("bus-1", "boot\udc80", 0, ())  # a lone surrogate is not UTF-8
    with pytest.raises(WireError, match="cannot travel .*ids are UTF-8 text"):
        encode_batch(b)
    with pytest.raises(WireError, match="seq is below 2\\*\\*64"):
        encode_batch(TelemetryBatch("bus-1", "b", 2**64, ()))

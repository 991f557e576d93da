"""The HTTP API's JSON shapes: round trips through JSON text, and errors that name the field."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from wire_helpers import batch_diffs

from busenergy.records import PREDICTION_COLUMNS, TRIPS_COLUMNS, Prediction, TripSummary
from busenergy.telemetry import TelemetryTable
from busenergy.wire import (
    WireError,
    batch_from_json,
    batch_to_json,
    batches_from_table,
    prediction_to_json,
    trip_to_json,
)
from busenergy.wire.telemetry import TEXT_COLUMNS


def through_text(obj: dict[str, Any]) -> Any:
    # what an HTTP body does to it; allow_nan=False proves there is no NaN left
    return json.loads(json.dumps(obj, allow_nan=False))


@pytest.mark.parametrize("table_name", ["sim_table", "faulty_table"])
def test_batches_round_trip_through_json_text(
    table_name: str, request: pytest.FixtureRequest
) -> None:
    table: TelemetryTable = request.getfixturevalue(table_name)
    batches = [b for it in batches_from_table(table, "b").values() for b in it][::7]
    for b in batches:
        back = batch_from_json(through_text(batch_to_json(b)))
        assert not batch_diffs(back, b), batch_diffs(back, b)


def test_json_shape_is_the_documented_one() -> None:
    obj = {
        "vehicle_id": "bus-1",
        "boot_id": "b",
        "seq": 2,
        "route_id": "401-A",
        "samples": [
            {"time": 10, "lat": 51.5, "soc": None, "unknown_column": "ignored"},
            {"time": 10.1, "lat": None, "route_id": "401-B", "vehicle_id": "bus-1"},
        ],
    }
    b = batch_from_json(obj)
    assert b.columns == TEXT_COLUMNS | {"lat", "soc"}  # soc named (null), lon never named
    s0, s1 = b.samples
    assert (s0.time, s0.lat, s0.route_id, s0.vehicle_id) == (10.0, 51.5, "401-A", "bus-1")
    assert type(s0.time) is float and math.isnan(s0.soc) and math.isnan(s0.lon)
    assert math.isnan(s1.lat) and s1.route_id == "401-B"
    out = batch_to_json(b)
    assert out["samples"][0] == {"time": 10.0, "route_id": "401-A", "lat": 51.5, "soc": None}
    assert set(out) == {"vehicle_id", "boot_id", "seq", "samples"}


GOOD: dict[str, Any] = {"vehicle_id": "v", "boot_id": "b", "seq": 0, "samples": [{"time": 1.0}]}


def with_(**over: Any) -> dict[str, Any]:
    return {**GOOD, **over}


def sample_(**over: Any) -> dict[str, Any]:
    return with_(samples=[{"time": 1.0, **over}])


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        ([], "a telemetry batch is a JSON object"),
        ({k: v for k, v in GOOD.items() if k != "vehicle_id"}, "vehicle_id: missing"),
        (with_(vehicle_id=""), "vehicle_id: expected a non-empty string"),
        (with_(vehicle_id=7), "vehicle_id: expected a string"),
        ({k: v for k, v in GOOD.items() if k != "boot_id"}, "boot_id: missing"),
        (with_(seq=-1), "seq: expected an integer >= 0"),
        (with_(seq=1.5), "seq: expected an integer >= 0"),
        (with_(seq=True), "seq: expected an integer >= 0"),
        # regression: a seq the protobuf uint64 cannot carry was accepted (and held)
        (with_(seq=2**64), r"seq: expected an integer below 2\*\*64 \(protobuf uint64\)"),
        (with_(route_id=4), "route_id: expected a string"),
        (with_(samples={}), "samples: expected a list"),
        (with_(samples=[{"time": 1.0}] * 201), "samples: at most 200"),
        (with_(samples=[3]), r"samples\[0\]: expected an object"),
        (with_(samples=[{}]), r"samples\[0\].time: expected a number of seconds, got None"),
        (sample_(time="1"), r"samples\[0\].time: expected a number of seconds"),
        (sample_(time=math.nan), r"samples\[0\].time: expected finite seconds"),
        (sample_(time=math.inf), r"samples\[0\].time: expected finite seconds"),
        (sample_(time=10**400), r"samples\[0\].time: expected finite seconds"),
        (sample_(lat="51.4"), r"samples\[0\].lat: expected a number or null"),
        (sample_(lat=True), r"samples\[0\].lat: expected a number or null"),
        (sample_(soc=math.inf), r"samples\[0\].soc: expected a finite number or null"),
        (sample_(speed=10**400), r"samples\[0\].speed: .* too large for a float"),
        (sample_(vehicle_id="w"), r"samples\[0\].vehicle_id: 'w' is not the batch's 'v'"),
        (sample_(route_id=None), r"samples\[0\].route_id: expected a string"),
    ],
)
def test_bad_json_is_rejected_naming_the_field(obj: Any, match: str) -> None:
    with pytest.raises(WireError, match=match):
        batch_from_json(obj)


def test_nan_value_in_json_is_an_empty_value() -> None:
    b = batch_from_json(sample_(lat=math.nan))
    assert math.isnan(b.samples[0].lat) and "lat" in b.columns


def test_prediction_to_json() -> None:
    values: dict[str, Any] = {n: float(i) for i, n in enumerate(PREDICTION_COLUMNS)}
    values.update(vehicle_id="v", route_id="r", trip="t", checks=3, error_pct=math.nan)
    out = through_text(prediction_to_json(Prediction(**values)))
    assert list(out) == list(PREDICTION_COLUMNS)
    assert out["error_pct"] is None and out["checks"] == 3 and out["time"] == 0.0


def test_prediction_to_json_makes_numpy_scalars_plain() -> None:
    import numpy as np

    values: dict[str, Any] = {n: np.float64(1.5) for n in PREDICTION_COLUMNS}
    values.update(vehicle_id="v", route_id="r", trip="t", checks=np.int64(2), mass_kg=np.nan)
    out = prediction_to_json(Prediction(**values))
    assert type(out["time"]) is float and type(out["checks"]) is int and out["mass_kg"] is None


def test_trip_to_json() -> None:
    trip = TripSummary("v", "r", "t", 1.0, 2.0, 3.0, 4.0, math.nan, 5.0, "base", "abandoned")
    out = through_text(trip_to_json(trip))
    assert list(out)[: len(TRIPS_COLUMNS)] == list(TRIPS_COLUMNS)
    assert out["normative_kwh"] is None and out["drive_kwh"] is None and out["n_samples"] == 0

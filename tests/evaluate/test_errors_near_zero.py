"""Errors that mean something near zero (issue 8, point 4): every error in kWh and the
tracking error relative to the trip's total energy, beside eq. 6.4; the per-direction
table. Values against arithmetic done by hand in each test."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose
from rich.console import Console

from busenergy.evaluate import (
    absolute_error_kwh,
    direction_summary,
    direction_tables,
    forecast_errors_kwh,
    metrics_frame,
    share_of_total_pct,
    summarise,
    tracking_deviation_kwh,
    trip_metrics,
    write_report,
)


def test_absolute_error_and_share_of_total() -> None:
    assert_allclose(absolute_error_kwh(12.5, 10.0), 2.5, rtol=1e-12)
    assert_allclose(absolute_error_kwh(7.5, 10.0), 2.5, rtol=1e-12)
    assert math.isnan(absolute_error_kwh(math.nan, 10.0))
    # 0.3 kWh of a 4 kWh trip: 7.5 %; a negative total counts by its size
    assert_allclose(share_of_total_pct(0.3, 4.0), 7.5, rtol=1e-12)
    assert_allclose(share_of_total_pct(0.3, -4.0), 7.5, rtol=1e-12)
    assert math.isnan(share_of_total_pct(0.3, 0.0))


def test_tracking_deviation_is_mean_and_max_of_the_absolute_gap() -> None:
    # |0.1-0| , |0.2-0.4|, |-0.1-0.05|, nan skipped -> 0.1, 0.2, 0.15: mean 0.15, max 0.2
    est = [0.1, 0.2, -0.1, np.nan]
    meas = [0.0, 0.4, 0.05, 1.0]
    mean, worst = tracking_deviation_kwh(est, meas)
    assert_allclose(mean, 0.15, rtol=1e-12)
    assert_allclose(worst, 0.2, rtol=1e-12)
    assert all(math.isnan(v) for v in tracking_deviation_kwh([], []))
    with pytest.raises(ValueError, match="same trip"):
        tracking_deviation_kwh([1.0], [1.0, 2.0])


def test_forecast_errors_in_kwh_use_the_same_sample_as_in_percent() -> None:
    progress = [0.0, 0.1, 0.3, 0.6, 1.0]
    projected = [9.0, 11.0, np.nan, 10.4, 10.1]
    # 10 %: sample 1 (11 - 10 = 1); 25 %: sample 2 has no projection -> sample 3 (0.4);
    # 50 %: sample 3; 90 %: sample 4 (0.1); never past 1.5 -> NaN
    out = forecast_errors_kwh(progress, projected, 10.0, at=(0.1, 0.25, 0.5, 0.9, 1.5))
    assert_allclose([out[f] for f in (0.1, 0.25, 0.5, 0.9)], [1.0, 0.4, 0.4, 0.1], rtol=1e-9)
    assert math.isnan(out[1.5])


def _downhill_rows(trip: str = "d1") -> pd.DataFrame:
    # a regenerating trip: energy so far 0.5 -> 0.02 -> 1.0 -> 4 kWh; the model is
    # 0.1 kWh high throughout. Eq. 6.4 and the relative error divide by energy so far.
    measured = np.array([0.5, 0.02, 1.0, 2.0, 4.0])
    return pd.DataFrame(
        {
            "time": np.arange(5) * 60.0,
            "vehicle_id": "bus1",
            "route_id": "BT-B",
            "trip": trip,
            "progress": [0.05, 0.25, 0.5, 0.75, 1.0],
            "normative_kwh": 5.0,
            "projected_kwh": [5.0, 4.6, 4.3, 4.1, 4.0],
            "measured_kwh": measured,
            "estimated_kwh": measured + 0.1,
            "reliability": 90.0,
        }
    )


def _trip_row(trip: str = "d1", final: float = 4.0, route: str = "BT-B") -> dict[str, Any]:
    return {
        "vehicle_id": "bus1",
        "route_id": route,
        "trip": trip,
        "start_time": 0.0,
        "end_time": 240.0,
        "distance_m": 7000.0,
        "measured_kwh": final,
        "normative_kwh": 5.0,
        "final_projected_kwh": 4.0,
        "profile": "base",
        "status": "complete",
    }


def test_trip_metrics_report_every_error_in_kwh_and_share_of_the_trip() -> None:
    m = trip_metrics(_downhill_rows(), _trip_row(), scenario="3", form="remainder")
    # eq. 6.4: |sum est - sum meas| / sum meas = 0.5 / 7.52 = 6.65 %
    assert_allclose(m.tracking_error_pct, 0.5 / 7.52 * 100.0, rtol=1e-9)
    # the deviation is 0.1 kWh everywhere: 2.5 % of the 4 kWh trip
    assert_allclose(m.tracking_error_kwh, 0.1, rtol=1e-9)
    assert_allclose(m.tracking_error_max_kwh, 0.1, rtol=1e-9)
    assert_allclose(m.tracking_error_total_pct, 2.5, rtol=1e-9)
    assert_allclose(m.tracking_error_max_total_pct, 2.5, rtol=1e-9)
    # offline |5 - 4| = 1 kWh (25 %); forecasts 10 % -> sample 1 (4.6), 25 % -> sample 1,
    # 50 % -> 4.3, 75 % -> 4.1, 90 % -> 4.0; final 4.0
    assert_allclose(m.offline_error_kwh, 1.0, rtol=1e-12)
    assert_allclose(
        list(m.forecast_error_kwh.values()), [0.6, 0.6, 0.3, 0.1, 0.0], rtol=1e-9, atol=1e-12
    )
    assert_allclose(list(m.forecast_error_pct.values()), [15.0, 15.0, 7.5, 2.5, 0.0], atol=1e-9)
    assert_allclose(m.final_forecast_error_kwh, 0.0, atol=1e-12)
    # with a deviation that grows, mean and max differ
    rows = _downhill_rows()
    rows["estimated_kwh"] = rows["measured_kwh"] + [0.0, 0.1, 0.2, 0.3, 0.4]
    m2 = trip_metrics(rows, _trip_row())
    assert_allclose(m2.tracking_error_kwh, 0.2, rtol=1e-9)
    assert_allclose(m2.tracking_error_max_kwh, 0.4, rtol=1e-9)
    assert_allclose(m2.tracking_error_total_pct, 5.0, rtol=1e-9)
    assert_allclose(m2.tracking_error_max_total_pct, 10.0, rtol=1e-9)


def test_per_trip_columns_are_additions_after_the_earlier_ones() -> None:
    m = trip_metrics(_downhill_rows(), _trip_row())
    columns = list(metrics_frame([m]).columns)
    earlier = [
        "scenario", "form", "vehicle_id", "route_id", "trip", "status", "profile",
        "included", "excluded_reason", "start_time", "distance_m", "measured_kwh",
        "normative_kwh", "final_projected_kwh", "n_samples", "offline_error_pct",
        "offline_signed_error_pct", "tracking_error_pct", "final_forecast_error_pct",
        "mean_reliability_pct", "reliable_fraction", "true_kwh", "measurement_error_pct",
        "forecast_error_10_pct", "forecast_error_25_pct", "forecast_error_50_pct",
        "forecast_error_75_pct", "forecast_error_90_pct",
    ]  # fmt: skip
    added = [
        "offline_error_kwh", "tracking_error_kwh", "tracking_error_max_kwh",
        "tracking_error_total_pct", "tracking_error_max_total_pct",
        "final_forecast_error_kwh", "forecast_error_10_kwh", "forecast_error_25_kwh",
        "forecast_error_50_kwh", "forecast_error_75_kwh", "forecast_error_90_kwh",
    ]  # fmt: skip
    assert columns == earlier + added


def test_summary_has_the_kwh_and_share_columns() -> None:
    a = trip_metrics(_downhill_rows("a"), _trip_row("a"), scenario="3", form="remainder")
    rows = _downhill_rows("b")
    rows["estimated_kwh"] = rows["measured_kwh"] + 0.3
    b = trip_metrics(rows, _trip_row("b"), scenario="3", form="remainder")
    s = summarise([a, b]).iloc[0]
    assert_allclose(s["tracking_error_kwh_mean"], 0.2, rtol=1e-9)
    assert_allclose(s["tracking_error_kwh_max"], 0.3, rtol=1e-9)
    assert_allclose(s["tracking_error_total_pct_mean"], 5.0, rtol=1e-9)
    assert_allclose(s["offline_error_kwh_mean"], 1.0, rtol=1e-9)
    assert_allclose(s["forecast_error_50_kwh_max"], 0.3, rtol=1e-9)


def _two_directions() -> list[Any]:
    out = []
    # BT-A: two trips of 10 kWh, offline 12 and 9 (2 and 1 kWh off), forecasts a constant
    # 10.5 and 10.2; BT-B: one downhill trip; an abandoned BT-A trip not counted
    for trip, proj, normative in (("a1", 10.5, 12.0), ("a2", 10.2, 9.0), ("a3", 30.0, 30.0)):
        rows = _downhill_rows(trip).assign(route_id="BT-A", projected_kwh=proj)
        row = _trip_row(trip, 10.0, "BT-A") | {"normative_kwh": normative}
        if trip == "a3":
            row["status"] = "abandoned"
        out.append(trip_metrics(rows, row, scenario="3", form="remainder"))
    out.append(trip_metrics(_downhill_rows("b1"), _trip_row("b1"), scenario="3", form="remainder"))
    return out


def test_direction_summary_mean_and_worst_per_route() -> None:
    table = direction_summary(_two_directions())
    assert list(table["route_id"]) == ["BT-A", "BT-A", "BT-B", "BT-B"]
    assert list(table["stat"]) == ["mean", "max", "mean", "max"]
    assert list(table["n"]) == [2, 2, 1, 1]
    a_mean, a_max = table.iloc[0], table.iloc[1]
    # offline: 20 % and 10 % -> mean 15, max 20; 2 and 1 kWh -> 1.5, 2
    assert_allclose([a_mean["offline_error_pct"], a_max["offline_error_pct"]], [15.0, 20.0])
    assert_allclose([a_mean["offline_error_kwh"], a_max["offline_error_kwh"]], [1.5, 2.0])
    # forecasts 0.5 and 0.2 kWh of 10 -> 5 and 2 %: mean 3.5 %, 0.35 kWh; max 5 %, 0.5 kWh
    assert_allclose([a_mean["forecast_error_10_pct"], a_max["forecast_error_10_pct"]], [3.5, 5.0])
    assert_allclose([a_mean["forecast_error_90_kwh"], a_max["forecast_error_90_kwh"]], [0.35, 0.5])
    b = table.iloc[2]
    assert_allclose(b["forecast_error_50_pct"], 7.5)
    assert_allclose(b["forecast_error_50_kwh"], 0.3)


def test_direction_tables_print_percent_and_kwh_rows() -> None:
    class Result:
        metrics = tuple(_two_directions())

    tables = direction_tables(Result())  # type: ignore[arg-type]
    assert len(tables) == 1
    console = Console(file=io.StringIO(), width=120)
    console.print(tables[0])
    text = console.file.getvalue()  # type: ignore[attr-defined]
    for needle in ("pre-trip", "90 %", "BT-A", "BT-B", "mean %", "max kWh", "15.00", "0.35"):
        assert needle in text, needle
    assert direction_tables(type("Empty", (), {"metrics": ()})()) == []  # type: ignore[arg-type]


def test_report_writes_the_per_direction_csv(tmp_path: Path, evaluation: Any) -> None:
    write_report(evaluation, tmp_path)
    table = pd.read_csv(tmp_path / "per_direction.csv", dtype={"scenario": str})
    assert set(table["stat"]) == {"mean", "max"}
    assert {"offline_error_kwh", "forecast_error_50_kwh", "forecast_error_10_pct"} <= set(
        table.columns
    )
    # the fake's remainder projection is 10.2 kWh of 10: 0.2 kWh, 2 % at every point
    rem = table[(table["scenario"] == "3") & (table["form"] == "remainder")]
    assert_allclose(rem["forecast_error_50_kwh"], 0.2, rtol=1e-9)
    assert_allclose(rem["forecast_error_50_pct"], 2.0, rtol=1e-9)
    assert 'id="per-direction"' in (tmp_path / "report.html").read_text(encoding="utf-8")

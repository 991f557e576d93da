"""A real vehicle log end to end: LeafSpy export -> ``profile build`` -> ``replay`` (issue 7).

The log (``tests/data/leafspy/``, SOURCES.md there: ericthobbs/TripViewer, MIT) is a
Nissan Leaf's, one row every ~5.2 s, one ~142 km drive; ``routes.toml`` there fits its
start and end. Before issue 7 ``profile build`` found no complete trip (the first trip of a
route without a profile was abandoned at 60 km) and ``replay`` counted 963 gaps in 964 rows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from busenergy.cli import app
from busenergy.telemetry import read_telemetry
from busenergy.telemetry.leafspy import (
    MPH_TO_M_S,
    convert_leafspy,
    course_over_ground,
    degrees_minutes,
    is_leafspy,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "leafspy"
LOG = DATA / "Log.csv"
ROUTES = DATA / "routes.toml"


def run(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_degrees_minutes_by_hand():
    # "34 11.28809" = 34 + 11.28809 / 60; the sign is the degrees' (west is negative)
    out = degrees_minutes(["34 11.28809", "-117 25.75793", "-0 30.0", "junk", "", "10 61"])
    np.testing.assert_allclose(out[:3], [34.1881348, -117.4292988, -0.5], atol=1e-7)
    assert np.isnan(out[3:]).all()


def test_course_over_ground_is_clockwise_from_north_and_unknown_at_standstill():
    lat = np.array([50.0, 50.001, 50.001, 50.001, 50.001])
    lon = np.array([5.0, 5.0, 5.0, 5.0, 5.0015])
    hdg = course_over_ground(lat, lon)
    assert hdg[0] == pytest.approx(0.0, abs=1e-6)  # due north
    assert np.isnan(hdg[2])  # standing: the fixes around it are the same
    assert hdg[4] == pytest.approx(90.0, abs=0.1)  # due east


def test_log_converts_to_contract_telemetry(tmp_path: Path):
    header = LOG.read_text().splitlines()[0].split(",")
    assert is_leafspy(header)
    table = read_telemetry([LOG])
    f = table.frame
    assert len(f) == 964 and not table.has_drivetrain
    assert f["vehicle_id"].unique().tolist() == ["1N4AZ1CP3LC123456"]
    # speed in mph: the GPS displacement per interval agrees with Speed x 0.44704 (3 %)
    raw = pd.read_csv(LOG)
    d = np.hypot(
        np.diff(f["lat"]) * 111_195.0,
        np.diff(f["lon"]) * 111_195.0 * np.cos(np.deg2rad(f["lat"].iloc[1:])),
    )
    v_gps = d / np.diff(f["time"])
    v_mid = 0.5 * (f["speed"].to_numpy()[1:] + f["speed"].to_numpy()[:-1])
    moving = v_mid > 5.0
    assert np.median(v_gps[moving] / v_mid[moving]) == pytest.approx(0.97, abs=0.03)
    assert f["speed"].iloc[0] == pytest.approx(raw["Speed"].iloc[0] * MPH_TO_M_S)
    # Pack Amps > 0 discharges: 20 kWh out over the drive, as the Gids counter says
    p = (f["battery_voltage"] * f["battery_current"]).to_numpy()
    e_kwh = float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(f["time"]))) / 3.6e6
    assert e_kwh == pytest.approx(20.06, abs=0.05)
    assert (raw["Gids"].iloc[0] - raw["Gids"].iloc[-1]) * 0.08 == pytest.approx(e_kwh, rel=0.03)
    assert f["soc"].iloc[0] == pytest.approx(86.972)
    out = tmp_path / "contract.csv"
    assert convert_leafspy(LOG, out) == 964
    again = read_telemetry([out]).frame
    np.testing.assert_allclose(again["lat"], f["lat"])


def test_real_log_runs_end_to_end(tmp_path: Path):
    store = tmp_path / "leaf.sqlite"
    built = run("profile", "build", "--routes", ROUTES, "--route", "LEAF-1", "--store", store, LOG)
    assert built.exit_code == 0, built.output
    assert "from 1 trips" in built.output
    out, trips_csv = tmp_path / "pred.csv", tmp_path / "trips.csv"
    result = run(
        "replay", "--routes", ROUTES, "--store", store, "--out", out, "--trips", trips_csv, LOG
    )
    assert result.exit_code == 0, result.output
    trips = pd.read_csv(trips_csv)
    assert len(trips) == 1
    trip = trips.iloc[0]
    assert trip["status"] == "complete" and trip["profile"] == "base"
    assert "gaps=" not in result.output and trip["bridged_kwh"] == 0.0
    assert trip["distance_m"] == pytest.approx(142_300.0, rel=0.01)  # 140 km on the odometer
    assert trip["measured_kwh"] == pytest.approx(19.92, abs=0.05)
    pred = pd.read_csv(out)
    assert len(pred) > 900
    assert pred["reliability"].iloc[-1] == 100.0

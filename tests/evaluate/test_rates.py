"""The engine at 0.2, 1, 10 and 20 Hz on the same simulated days (issue 7's tolerances).

Line 401, one bus, two days (seed 7): base profiles from day 1 at each rate, both days
replayed at that rate with learning, day 2's trips compared with the same trips at 10 Hz.
``benchmarks/rates.py`` prints the same figures for three buses and four days.
"""

from __future__ import annotations

import pytest

from busenergy.evaluate.rates import change_rate, rate_study
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries

RATES = (
    ("10 Hz", 10.0, False, "instant"),
    ("20 Hz", 20.0, False, "instant"),
    ("1 Hz means", 1.0, False, "interval_mean"),
    ("1 Hz irregular means", 1.0, True, "interval_mean"),
    ("0.2 Hz means", 0.2, False, "interval_mean"),
    ("1 Hz snapshots", 1.0, False, "instant"),
    ("0.2 Hz snapshots", 0.2, False, "instant"),
)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    pair = ROUTE_PAIRS["401"]
    geoms = pair.geometries()
    cfg = FleetConfig(
        routes=tuple(geoms.values()),
        n_buses=1,
        n_days=2,
        seed=7,
        weather=pair.weather(7),
        utc_offset_h=pair.utc_offset_h,
        vehicle_prefix="bus-",
    )
    sim = simulate_fleet(cfg)
    tel = sim.telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    day2 = sim.truth["date"].max()
    train_until = float(sim.truth.loc[sim.truth["date"] == day2, "start_time"].min()) - 600.0
    tmp = tmp_path_factory.mktemp("rates")
    routes_for_geometries(list(geoms.values()), tmp / "routes.toml", 19000.0, "18m")
    results = rate_study(tel, str(tmp / "routes.toml"), list(geoms), train_until, RATES, str(tmp))
    return {r.label: r for r in results}, sim.truth[sim.truth["date"] == day2]


@pytest.mark.slow
def test_same_trips_at_every_rate(study):
    results, truth = study
    for label, r in results.items():
        t = r.trips
        assert (t["status"] == "complete").all(), label
        assert len(t) == len(truth), label
        assert t["measured_10hz_kwh"].notna().all(), label  # each matched to its 10 Hz twin
        assert (t["bridged_kwh"] == 0.0).all(), label  # no interval "bridged" at any rate


@pytest.mark.slow
@pytest.mark.parametrize(
    ("label", "tolerance_pct"),
    [
        ("20 Hz", 0.05),
        ("1 Hz means", 0.2),  # issue 7: within 0.2 % of the 10 Hz figure at 1 Hz
        ("1 Hz irregular means", 0.2),
        ("0.2 Hz means", 1.0),  # ... and within 1 % at 0.2 Hz
    ],
)
def test_measured_trip_energy_close_to_10_hz(study, label, tolerance_pct):
    t = study[0][label].trips
    assert t["measured_vs_10hz_pct"].abs().max() < tolerance_pct


@pytest.mark.slow
def test_snapshots_integrate_measurements_not_the_model(study):
    # instantaneous samples of a bus's power at 1 Hz and 0.2 Hz: the trapezoid's sampling
    # error (README "Sample rates"), unbiased, and never replaced by the model
    for label, mean_limit in (("1 Hz snapshots", 1.0), ("0.2 Hz snapshots", 6.0)):
        t = study[0][label].trips
        assert t["measured_vs_10hz_pct"].abs().mean() < mean_limit, label
        assert abs(t["measured_vs_10hz_pct"].mean()) < mean_limit / 2, label


@pytest.mark.slow
def test_forecast_degrades_gracefully(study):
    results = study[0]
    ref = results["10 Hz"].summary()
    for label, slack in (("20 Hz", 0.2), ("1 Hz means", 0.5), ("0.2 Hz means", 1.5)):
        s = results[label].summary()
        assert s["forecast_50_pct"] < ref["forecast_50_pct"] + 2 * slack, label
        assert s["forecast_90_pct"] < ref["forecast_90_pct"] + slack, label


def test_change_rate_keeps_energy_of_interval_means():
    import numpy as np
    import pandas as pd

    t = np.arange(0.0, 100.0, 0.1)
    frame = pd.DataFrame(
        {
            "time": t,
            "vehicle_id": "b",
            "battery_voltage": 600.0 + t,
            "battery_current": 100.0 + 50.0 * np.sin(t),
        }
    )
    p = frame["battery_voltage"] * frame["battery_current"]
    e10 = float(np.sum(0.5 * (p[1:].to_numpy() + p[:-1].to_numpy()) * 0.1))
    thin = change_rate(frame, 0.2, power_sampling="interval_mean")
    assert np.diff(thin["time"]) == pytest.approx(5.0)
    q = thin["battery_voltage"] * thin["battery_current"]
    # rectangle rule over the thinned rows = trapezoid over the 10 Hz rows they cover
    covered = float(np.sum(q[1:] * 5.0))
    p_last = p[: int(thin["time"].iloc[-1] * 10) + 1].to_numpy()
    assert covered == pytest.approx(float(np.sum(0.5 * (p_last[1:] + p_last[:-1]) * 0.1)))
    assert covered < e10
    dense = change_rate(frame, 20.0)
    assert len(dense) == 2 * len(frame) - 1
    pd_ = dense["battery_voltage"] * dense["battery_current"]
    assert pd_.iloc[1] == pytest.approx(0.5 * (p.iloc[0] + p.iloc[1]))

"""The README's plots come from benchmark scripts (``--plot``): their helpers and drawing.

Each script is loaded from ``benchmarks/`` by path. The drawing tests are smoke tests on
small inputs in the real formats (a ``profile map`` GeoJSON, a ``--trips-out`` CSV, the
route-recognition work folder): the PNG is written and non-empty. The helpers that decide
what a plot shows (bands, trip matching) are checked against numbers worked out by hand.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pandas as pd
import pytest
import tomli_w

from busenergy.engine.checks import ON_PATH_OK
from busenergy.profiles.energy_map import energy_map, energy_map_geojson
from tests.planning.helpers import flat_profile

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
PNG = b"\x89PNG\r\n\x1a\n"


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG


def test_energy_map_draws_a_profile_map_geojson(tmp_path):
    em = _load("energy_map")
    emap = energy_map(flat_profile(length_m=2000.0), 19_000.0, 500.0, profile_version=1)
    doc = energy_map_geojson(emap, [51.0, 51.0, 51.009], [5.0, 5.0143, 5.0143], "test")
    seg = em.segments(doc)
    assert len(seg) == 4
    assert seg["total_kwh"].sum() == pytest.approx(emap.total_kwh)
    assert seg["coords"].iloc[0][0] == [5.0, 51.0]  # GeoJSON order: lon, lat
    out = tmp_path / "map.png"
    em.plot_map(doc, out)
    assert _is_png(out)


def test_context_bands_are_left_closed_and_count_trips():
    bc = _load("bench_context")
    values = pd.Series([1.0, 2.0, 10.0, 13.0, 30.0])
    errors = pd.Series([1.0, 3.0, 5.0, 7.0, 9.0])
    b = bc.band_means(values, errors, (0.0, 10.0, 20.0, 40.0))
    assert b["trips"].tolist() == [2, 2, 1]  # 10 belongs to [10, 20)
    assert b["mean"].tolist() == pytest.approx([2.0, 6.0, 9.0])


def test_context_replot_from_a_trips_csv(tmp_path):
    bc = _load("bench_context")
    rng = np.random.default_rng(0)
    rows = []
    for setting in ("prior", "both"):
        for k in range(12):
            rows.append(
                {
                    "setting": setting,
                    "ambient_c": -3.0 + 3.0 * k,
                    "local_hour": 6.0 + 0.3 * k,
                    "forecast_0_pct": float(rng.uniform(1.0, 8.0)),
                }  # fmt: skip
            )
    csv = tmp_path / "trips.csv"
    pd.DataFrame(rows).to_csv(csv)
    out = tmp_path / "context.png"
    bc.main(["--settings", "prior,both", "--replot", str(csv), "--plot", str(out)])
    assert _is_png(out)


def test_mass_trips_match_the_truth_within_120_s():
    me = _load("mass_estimate")
    truth = pd.DataFrame(
        {
            "vehicle_id": ["b1", "b1", "b2"],
            "route_id": ["R-A", "R-A", "R-A"],
            "start_time": [1000.0, 5000.0, 1000.0],
            "mean_mass_kg": [19_500.0, 20_000.0, 21_000.0],
        }
    )
    trips = pd.DataFrame(
        {
            "vehicle_id": ["b1", "b1", "b1", "b3"],
            "route_id": ["R-A", "R-A", "R-A", "R-A"],
            "start_time": [1100.0, 4800.0, 5090.0, 1000.0],  # 2nd: 200 s off; 4th: no truth
            "mass_kg": [19_000.0, 30_000.0, 21_000.0, 18_000.0],
        }
    )
    est, true = me.matched_masses(trips, truth)
    assert est.tolist() == [19_000.0, 21_000.0]
    assert true.tolist() == [19_500.0, 20_000.0]
    m = me.mass_errors(trips, truth)
    assert m["trips"] == 2
    assert m["bias_kg"] == pytest.approx(250.0)
    assert m["mae_kg"] == pytest.approx(750.0)


def test_route_recognition_draws_a_detour_trip(tmp_path):
    rr = _load("route_recognition")
    w = tmp_path
    (w / "detour").mkdir()
    t = np.arange(0.0, 600.0, 1.0)
    lon = 5.0 + t * 1e-5
    lat = np.full_like(t, 51.0)
    lat[200:300] += 0.002  # off the path for 100 s
    pd.DataFrame({"time": t, "vehicle_id": "b1", "lat": lat, "lon": lon}).to_csv(
        w / "detour" / "telemetry.csv", index=False
    )
    line = [[51.0, 5.0], [51.0, 5.006]]
    (w / "detour" / "routes.toml").write_text(
        tomli_w.dumps({"routes": [{"id": "R-A", "polyline": line}]})
    )
    truth = pd.DataFrame(
        {"vehicle_id": ["b1"], "route_id": ["R-A"], "start_time": [0.0], "detour_m": [150.0]}
    )
    progress = np.minimum(t / 600.0, 1.0)
    checks = np.full(t.size, ON_PATH_OK)
    for name, held in (("detour_on", True), ("detour_off", False)):
        p = progress.copy()
        c = checks.copy()
        if held:
            p[200:300] = p[199]
            c[200:300] = 0
        pd.DataFrame({"vehicle_id": ["b1"], "trip": ["x1"], "start_time": [0.0]}).to_csv(
            w / f"{name}_trips.csv", index=False
        )
        pd.DataFrame(
            {"time": t, "trip": "x1", "route_id": "R-A", "progress": p, "checks": c}
        ).to_csv(w / f"{name}.csv", index=False)
    out = tmp_path / "detour.png"
    rr.plot_detour(w, truth, out)
    assert _is_png(out)


def _ols_loo_residuals(x, y):
    """Leave-one-out residuals of ordinary least squares with an intercept, from the hat
    matrix: e_i / (1 - h_ii) (the PRESS residuals; any regression text, e.g. Montgomery,
    Peck & Vining, *Introduction to Linear Regression Analysis*, 4.3)."""
    a = np.column_stack([np.ones(len(y)), x])
    hat = a @ np.linalg.pinv(a)
    e = y - hat @ y
    return e / (1.0 - np.diag(hat))


def test_floor_fit_loo_is_ordinary_least_squares_without_a_penalty():
    ff = _load("forecast_floor")
    rng = np.random.default_rng(12)
    x = rng.normal(size=(30, 3)) * [1.0, 50.0, 0.01] + [0.0, 1000.0, 3.0]
    y = x @ [2.0, -0.01, 300.0] + rng.normal(0.0, 0.5, size=30)
    loo = ff.fit_loo(x, y, lam=1e-10)
    np.testing.assert_allclose(y - loo, _ols_loo_residuals(x, y), rtol=1e-6, atol=1e-9)
    # each row left out: its prediction is not its own fit (in-sample residuals are smaller)
    ins = ff.fit_loo(x, y, lam=1e-10, loo=False)
    assert np.mean(np.abs(y - ins)) < np.mean(np.abs(y - loo))


def test_floor_fit_loo_falls_back_to_the_mean_of_the_other_rows():
    ff = _load("forecast_floor")
    y = np.array([1.0, 2.0, 4.0, 8.0])
    x = np.array([[1.0, 5.0], [2.0, 5.0], [3.0, 5.0], [4.0, 5.0]])  # 2nd column constant
    pred = ff.fit_loo(x, y, lam=1e12)
    np.testing.assert_allclose(pred, [(15 - 1) / 3, (15 - 2) / 3, (15 - 4) / 3, (15 - 8) / 3])
    assert np.isnan(ff.fit_loo(x[:2], y[:2], lam=1.0)).all()  # too few rows to fit
    # leave one group out: rows 0, 1 are day a, rows 2, 3 day b; each day from the other's mean
    pred = ff.fit_loo(x, y, lam=1e12, groups=np.array(["a", "a", "b", "b"]))
    np.testing.assert_allclose(pred, [6.0, 6.0, 1.5, 1.5])


def test_floor_oracle_finds_a_hidden_factor_that_telemetry_does_not_see(tmp_path):
    ff = _load("forecast_floor")
    rng = np.random.default_rng(7)
    n = 40
    recs = pd.DataFrame({c: rng.normal(size=n) for c in ff.ORACLE_FEATURES})
    recs["aggressiveness"] = rng.uniform(0.0, 1.0, size=n)
    recs["r_ours"] = 5.0 + rng.normal(0.0, 0.1, size=n)
    # the remainder ours misses: 1 kWh per unit of the hidden aggressiveness, plus noise
    recs["r_kwh"] = recs["r_ours"] + 1.0 * recs["aggressiveness"] + rng.normal(0, 0.05, size=n)
    recs = recs.assign(
        route_id="R-A", point=0.5, trip=[f"t{i}" for i in range(n)], final_kwh=10.0,
        date=[f"d{i % 4}" for i in range(n)],
    )  # fmt: skip
    tab = ff.floor_table(recs, lam_tel=1.0, lam_orc=1.0)
    r = tab.iloc[0]
    assert r["trips"] == n
    # ours: mean |R - R_ours| / final, in %
    assert r["ours"] == pytest.approx(np.mean(np.abs(recs["r_kwh"] - recs["r_ours"])) * 10.0)
    # from telemetry only the mean offset can be learned: about the spread of U(0, 1) / 4
    assert 2.0 < r["telemetry"] < 3.2
    # told the factor, the error falls to the noise (mean |N(0, 0.05)| = 0.04 kWh)
    assert r["oracle"] < 0.8
    assert r["in_sample"] <= r["oracle"]
    # the other trips' mean residual alone: about as good as the fit from telemetry
    assert r["bias"] == pytest.approx(r["telemetry"], abs=0.5)
    means = ff.case_means(tab)
    assert means["trips"].tolist() == [n]
    out = tmp_path / "floor.png"
    ff.plot_floor(means, out)
    assert _is_png(out)


def test_floor_previous_trip_is_the_same_bus_same_day_same_point():
    ff = _load("forecast_floor")
    recs = pd.DataFrame(
        {
            "vehicle_id": ["b1", "b1", "b1", "b2", "b1", "b1"],
            "date": ["d1", "d1", "d1", "d1", "d2", "d1"],
            "point": [0.5, 0.5, 0.5, 0.5, 0.5, 0.9],
            "start_time": [100.0, 300.0, 200.0, 150.0, 50.0, 100.0],
            "r_kwh": [6.0, 5.5, 4.0, 3.0, 2.0, 1.0],
            "r_ours": [5.0, 5.0, 5.0, 5.0, 5.0, 5.0],
            "final_kwh": [10.0] * 6,
        }
    )
    out = ff.add_previous_trip(recs)
    # row 2 (t=200) follows row 0 (t=100): +0.1; row 1 (t=300) follows row 2: -0.1; the
    # other bus, the other day and the other point start afresh
    np.testing.assert_allclose(out["prev_resid"], [0.0, -0.1, 0.1, 0.0, 0.0, 0.0])


def test_floor_quadratic_features_are_the_columns_then_their_products():
    ff = _load("forecast_floor")
    q = ff.quadratic(np.array([[2.0, 3.0], [1.0, -1.0]]))
    # x1, x2, x1 x1, x1 x2, x2 x2
    np.testing.assert_array_equal(q, [[2, 3, 4, 6, 9], [1, -1, 1, -1, 1]])


def test_floor_trips_match_the_truth_within_120_s():
    ff = _load("forecast_floor")
    truth = pd.DataFrame({"vehicle_id": ["b1", "b1", "b2"], "start_time": [1000.0, 5000.0, 1000.0]})
    trips = pd.DataFrame(
        {"vehicle_id": ["b1", "b1", "b1", "b3"], "start_time": [1100.0, 4800.0, 5090.0, 1000.0]}
    )
    assert ff.match_truth(trips, truth).tolist() == [0, -1, 1, -1]

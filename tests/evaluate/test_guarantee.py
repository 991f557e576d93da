"""The live forecast is never worse than the pre-trip estimate (issue 8, point 3).

Per direction, on the validation day: the mean end-of-trip forecast error at 10, 25, 50,
75 and 90 % of the distance is no worse than the mean pre-trip (offline) error, and the
worst trip's no worse than the worst pre-trip error. Cases: the issue's reproduction
(BT, hilly, both directions, battery power only, at 10 Hz and thinned to 1 Hz) and the
simulator's usual days (line 401 with drive-train data, three seeds), where the 10 % and
25 % points needed the remainder's corrections bounded by their confidence
(``EngineSettings.mass_half_share``, ``aux_half_share``; the evidence ramps
``mass_ramp_from_share`` ... alone left seed 11 failing).
``benchmarks/battery_only.py`` prints the same tables.
"""

from __future__ import annotations

import pandas as pd
import pytest

from busenergy.engine import EngineSettings
from busenergy.errors import InputError
from busenergy.evaluate.guarantee import direction_table, guarantee_study, violations
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, parse_faults, routes_for_geometries


def _simulate(route: str, faults: str, buses: int, days: int, seed: int, tmp):
    pair = ROUTE_PAIRS[route]
    geoms = pair.geometries()
    cfg = FleetConfig(
        routes=tuple(geoms.values()),
        n_buses=buses,
        n_days=days,
        seed=seed,
        weather=pair.weather(seed),
        utc_offset_h=pair.utc_offset_h,
        faults=parse_faults(faults),
        vehicle_prefix="bus-",
    )
    sim = simulate_fleet(cfg)
    tel = sim.telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    last = sim.truth["date"].max()
    train_until = float(sim.truth.loc[sim.truth["date"] == last, "start_time"].min()) - 600.0
    routes = tmp / "routes.toml"
    routes_for_geometries(list(geoms.values()), routes, 19000.0, "18m")
    return tel, str(routes), list(geoms), train_until


def _study(case, tmp, rate_hz: float, settings: EngineSettings | None = None) -> pd.DataFrame:
    tel, routes, ids, train_until = case
    errors, trips = guarantee_study(
        tel, routes, ids, train_until, str(tmp / f"s{rate_hz:g}.sqlite"), rate_hz, settings
    )
    assert (trips["status"] == "complete").all()
    assert set(errors["route_id"]) == set(ids)  # both directions scored
    assert errors[[c for c in errors if c.startswith("forecast_")]].notna().all().all()
    return errors


@pytest.fixture(scope="module")
def bt_battery_only(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bt")
    return _simulate("BT", "no_drivetrain", 2, 3, 8, tmp), tmp


@pytest.mark.parametrize("rate_hz", [10.0, 1.0])
def test_battery_only_hilly_forecast_never_worse_than_pretrip(bt_battery_only, rate_hz):
    case, tmp = bt_battery_only
    errors = _study(case, tmp, rate_hz)
    assert violations(errors) == [], direction_table(errors).to_string()


def test_without_the_bound_the_battery_only_forecast_is_worse(bt_battery_only, tmp_path):
    # the defect of issue 8 (before the fix): the mass filter absorbed every mismatch and
    # the remainder followed it fully; with the bound switched off the guarantee fails
    case, _tmp = bt_battery_only
    unbounded = EngineSettings(battery_only_half_share=0.0)
    errors = _study(case, tmp_path, 10.0, unbounded)
    assert violations(errors), direction_table(errors).to_string()


@pytest.mark.slow
@pytest.mark.parametrize(("faults", "rate_hz"), [("no_drivetrain", 10.0), ("no_drivetrain", 1.0)])
def test_battery_only_guarantee_on_bigger_days(tmp_path, faults, rate_hz):
    # benchmarks/battery_only.py --buses 3 --days 4 --seed 7
    case = _simulate("BT", faults, 3, 4, 7, tmp_path)
    errors = _study(case, tmp_path, rate_hz)
    assert violations(errors) == [], direction_table(errors).to_string()


@pytest.fixture(scope="module")
def line_401_drivetrain(tmp_path_factory):
    # make demo's days: benchmarks/battery_only.py --route 401 --faults none --buses 3
    # --days 4 --seed 7 --rates 10
    tmp = tmp_path_factory.mktemp("l401")
    return _simulate("401", "none", 3, 4, 7, tmp), tmp


@pytest.mark.slow
def test_usual_days_with_drivetrain(line_401_drivetrain):
    # was a strict xfail (401-B at 10 %: mean 7.59 vs 5.70 % pre-trip, worst 23.3 vs
    # 17.1 %): the aux gain read from the first 10 % of a trip extrapolated its compressor
    # and HVAC cycles over the rest. The corrections now wait for a minimum of evidence
    # (EngineSettings.*_ramp_*_share).
    case, tmp = line_401_drivetrain
    errors = _study(case, tmp, 10.0)
    assert violations(errors) == [], direction_table(errors).to_string()


@pytest.mark.slow
def test_with_drivetrain_and_no_bound_the_early_forecast_is_worse(line_401_drivetrain, tmp_path):
    # the defect as it was: both corrections trusted fully from the first sample (no
    # confidence blend, no ramps)
    case, _tmp = line_401_drivetrain
    no_ramps = EngineSettings(
        mass_half_share=0.0,
        aux_half_share=0.0,
        mass_ramp_from_share=0.0,
        mass_ramp_to_share=0.0,
        aux_ramp_from_share=0.0,
        aux_ramp_to_share=0.0,
    )
    errors = _study(case, tmp_path, 10.0, no_ramps)
    bad = violations(errors)
    assert any("forecast_10_pct" in b for b in bad), direction_table(errors).to_string()


@pytest.mark.slow
def test_drivetrain_guarantee_on_other_days(tmp_path):
    # another seed of line 401 (benchmarks/battery_only.py --route 401 --faults none
    # --buses 3 --days 4 --seed 3 --rates 10): the ramps were tuned on seeds 3, 7, 11 of
    # 401 (7 also at 1 Hz), BT (seed 8) and CNS-130-A with drive-train data, not on one
    case = _simulate("401", "none", 3, 4, 3, tmp_path)
    errors = _study(case, tmp_path, 10.0)
    assert violations(errors) == [], direction_table(errors).to_string()


@pytest.mark.parametrize("name", ["mass_half_share", "battery_only_half_share", "aux_half_share"])
@pytest.mark.parametrize("value", [-0.1, float("nan")])
def test_half_shares_are_validated(name, value):
    with pytest.raises(InputError, match=name):
        EngineSettings(**{name: value})


@pytest.mark.parametrize(
    ("lo", "hi"), [(-0.1, 0.2), (0.3, 0.2), (0.1, 1.5), (float("nan"), 0.2), (0.1, 0.0)]
)
@pytest.mark.parametrize("name", ["mass", "aux"])
def test_evidence_ramps_are_validated(name, lo, hi):
    with pytest.raises(InputError, match=f"{name}_ramp_from_share"):
        EngineSettings(**{f"{name}_ramp_from_share": lo, f"{name}_ramp_to_share": hi})


def test_evidence_ramps_accept_a_step_and_none():
    EngineSettings(aux_ramp_from_share=0.2, aux_ramp_to_share=0.2)
    EngineSettings(mass_ramp_from_share=0.0, mass_ramp_to_share=0.0)


@pytest.mark.slow
def test_charging_inside_trips_is_left_out_of_the_scoring(tmp_path):
    # CNS-130 (benchmarks/battery_only.py --route CNS-130 --faults none --buses 2
    # --days 2 --seed 8 --rates 1): after an A trip the bus passes through B's start zone
    # at speed (a departure by the contract's rule), loops and stands at the layover
    # charger inside the zone, so every B trip holds a charge (measured -7 to 3 kWh
    # against 16 kWh). Those trips are flagged ``charging``, not learned from, and left
    # out of the guarantee with a count; A (no charger inside its trips) is scored.
    tel, routes, ids, train_until = _simulate("CNS-130", "none", 2, 2, 8, tmp_path)
    errors, trips = guarantee_study(
        tel, routes, ids, train_until, str(tmp_path / "c.sqlite"), 1.0, None
    )
    flags = trips["flags"].fillna("").astype(str)
    charging = flags.str.split(";").map(lambda f: "charging" in f)
    assert charging.sum() == errors.attrs["charging_excluded"] > 0
    assert set(trips.loc[charging, "route_id"]) == {"CNS-130-B"}
    assert set(errors["route_id"]) == {"CNS-130-A"}
    assert violations(errors) == [], direction_table(errors).to_string()


@pytest.mark.slow
def test_drivetrain_guarantee_on_seed_11(tmp_path):
    # benchmarks/battery_only.py --route 401 --faults none --buses 3 --days 4 --seed 11
    # --rates 10. Was a strict xfail: with the ramps alone (no confidence blend: half
    # shares 0) 401-A 10 % mean 4.42 vs 3.94 % pre-trip, worst 9.50 vs 8.40 %; 401-B 10 %
    # 3.98 vs 3.04 %, 25 % 4.32 vs 3.04 %. At 10-25 % of the trip the filters read mass
    # 15.7-21.1 t and aux gain 0.46-1.19 (final: 19.1-19.3 t +- 0.6 t, 0.89-0.91): the
    # early ratio is several times noisier than the trip-to-trip spread, so the remainder
    # now blends it with the trip's prior by their variances (mass_half_share,
    # aux_half_share: w = x^2 / (x^2 + h^2)).
    case = _simulate("401", "none", 3, 4, 11, tmp_path)
    errors = _study(case, tmp_path, 10.0)
    assert violations(errors) == [], direction_table(errors).to_string()
    ramps_only = EngineSettings(mass_half_share=0.0, aux_half_share=0.0)
    (tmp_path / "ramps_only").mkdir()
    errors = _study(case, tmp_path / "ramps_only", 10.0, ramps_only)
    assert violations(errors), direction_table(errors).to_string()

"""Block SoC forecast: the arithmetic by hand, deadhead and layover, the band, alerts."""

from __future__ import annotations

import math

import pytest
from numpy.testing import assert_allclose

from busenergy.errors import InputError
from busenergy.planning import (
    Block,
    PlannedLeg,
    PlanSettings,
    RouteBasis,
    RunningTrip,
    Spread,
    alert_change,
    forecast_block,
    trip_spread,
)
from busenergy.records import Prediction, TripSummary
from tests.planning.helpers import flat_profile

# flat_profile defaults: 2,000 m, RCI 0.1 m/s^2, 10 m/s (200 s), 10 kW aux.
# At 18,000 kg: drive 18,000 * 0.1 * 2000 / 3.6e6 = 1.0 kWh; aux over 200 s = 0.5556 kWh.
MASS = 18_000.0
DRIVE_KWH = MASS * 0.1 * 2000.0 / 3.6e6
AUX_W = 10_000.0


def _bases(spread: Spread | None = None) -> dict[str, RouteBasis]:
    s = spread or Spread(0.0, 0.0, 0)
    return {
        "R-A": RouteBasis(flat_profile("R-A"), MASS, s),
        "R-B": RouteBasis(flat_profile("R-B"), MASS, s),
    }


def _block(**kw: float) -> Block:
    legs = (
        PlannedLeg("t1", "R-A", 1000.0, 1200.0),
        PlannedLeg("t2", "R-B", 1500.0, 1800.0, layover_s=kw.get("layover_s", 0.0)),
        PlannedLeg(
            "t3",
            "R-A",
            2500.0,
            2700.0,
            deadhead_km=kw.get("deadhead_km", 0.0),
            deadhead_s=120.0,
            layover_s=0.0,
        ),
    )
    return Block("B1", "bus1", legs)


def test_soc_is_soc_now_less_cumulative_energy_over_capacity():
    settings = PlanSettings(capacity_kwh=10.0, reserve_pct=0.0)
    fc = forecast_block(_block(), 90.0, 0.0, _bases(), settings)
    # planned durations 200, 300, 200 s: aux 10 kW over them (past the 200 s reference
    # duration aux grows with the mean reference power, 10 kW)
    trip = [DRIVE_KWH + AUX_W * d / 3.6e6 for d in (200.0, 300.0, 200.0)]
    assert_allclose([x.trip_kwh for x in fc.legs], trip, rtol=1e-6)
    want = [90.0 - 100.0 * sum(trip[: k + 1]) / 10.0 for k in range(3)]
    assert_allclose([x.soc_end_pct for x in fc.legs], want, rtol=1e-6)
    assert [x.status for x in fc.legs] == ["planned"] * 3
    assert fc.first_below is None


def test_deadhead_and_layover_are_included():
    settings = PlanSettings(capacity_kwh=10.0, deadhead_kwh_per_km=1.5, layover_aux_w=6000.0)
    base = forecast_block(_block(), 90.0, 0.0, _bases(), settings)
    more = forecast_block(_block(layover_s=600.0, deadhead_km=4.0), 90.0, 0.0, _bases(), settings)
    lay = 6000.0 * 600.0 / 3.6e6  # 1.0 kWh
    dead = 4.0 * 1.5  # 6.0 kWh
    assert more.legs[1].layover_kwh == pytest.approx(lay)
    assert more.legs[2].deadhead_kwh == pytest.approx(dead)
    assert_allclose(
        base.legs[-1].soc_end_pct - more.legs[-1].soc_end_pct, 100.0 * (lay + dead) / 10.0
    )


def test_deadhead_and_layover_default_to_the_route_profile():
    settings = PlanSettings(capacity_kwh=10.0)
    fc = forecast_block(_block(layover_s=360.0, deadhead_km=2.0), 90.0, 0.0, _bases(), settings)
    per_km = flat_profile().normative_kwh(MASS) / 2.0  # the route's mean kWh/km
    assert fc.legs[2].deadhead_kwh == pytest.approx(2.0 * per_km)
    assert fc.legs[1].layover_kwh == pytest.approx(AUX_W * 360.0 / 3.6e6, rel=1e-6)


def test_reserve_raises_and_does_not_raise():
    bases = _bases()
    low = forecast_block(_block(), 30.0, 0.0, bases, PlanSettings(capacity_kwh=10.0))
    # 30 % - 15.6 % - 18.3 % ... : t2 ends below 20 %? t1 ends at 30 - 15.6 = 14.4 %
    assert low.first_below is not None and low.first_below.trip_id == "t1"
    ok = forecast_block(_block(), 30.0, 0.0, bases, PlanSettings(capacity_kwh=1000.0))
    assert ok.first_below is None and not any(x.below_reserve for x in ok.legs)
    edge = forecast_block(_block(), 90.0, 0.0, bases, PlanSettings(capacity_kwh=10.0))
    # the same block, more energy than the reserve allows only at the last leg
    idx = [x.below_reserve for x in edge.legs]
    assert idx == [x.soc_end_pct < 20.0 for x in edge.legs]


def test_running_trip_uses_the_engines_remaining_energy():
    settings = PlanSettings(capacity_kwh=10.0, reserve_pct=0.0)
    pred = _prediction(projected_kwh=2.0, measured_kwh=0.5, route_id="R-B")
    run = RunningTrip.from_prediction(pred, start_time_s=1490.0)
    assert run.remaining_kwh == pytest.approx(1.5)
    fc = forecast_block(_block(), 70.0, 1600.0, _bases(), settings, running=run)
    assert [x.trip_id for x in fc.legs] == ["t2", "t3"]  # located by route and departure
    assert fc.legs[0].status == "running"
    assert fc.legs[0].soc_end_pct == pytest.approx(70.0 - 100.0 * 1.5 / 10.0)
    planned = DRIVE_KWH + AUX_W * 200.0 / 3.6e6
    assert fc.legs[1].soc_end_pct == pytest.approx(70.0 - 100.0 * (1.5 + planned) / 10.0)


def test_idle_bus_in_its_layover_counts_only_what_is_left():
    settings = PlanSettings(capacity_kwh=10.0, reserve_pct=0.0, layover_aux_w=3600.0)
    fc = forecast_block(_block(layover_s=300.0), 80.0, 1400.0, _bases(), settings)
    assert fc.legs[0].trip_id == "t2"
    assert fc.legs[0].layover_kwh == pytest.approx(3600.0 * 100.0 / 3.6e6)  # 100 s left


def test_band_is_the_spread_added_up_over_the_legs():
    settings = PlanSettings(capacity_kwh=10.0, reserve_pct=0.0)
    fc = forecast_block(_block(), 90.0, 0.0, _bases(Spread(-0.05, 0.10, 20)), settings)
    energies = [x.energy_kwh for x in fc.legs]
    for k, leg in enumerate(fc.legs):
        e = sum(energies[: k + 1])
        assert leg.soc_end_low_pct == pytest.approx(90.0 - 100.0 * 1.10 * e / 10.0)
        assert leg.soc_end_high_pct == pytest.approx(90.0 - 100.0 * 0.95 * e / 10.0)
        assert leg.soc_end_low_pct < leg.soc_end_pct < leg.soc_end_high_pct


def test_spread_from_past_trips():
    settings = PlanSettings(capacity_kwh=10.0, min_trips=5)
    trips = [_trip("R-A", 10.0 * (1 + r)) for r in (-0.1, -0.05, 0.0, 0.05, 0.2)]
    s = trip_spread(trips + [_trip("R-B", 50.0)], "R-A", settings)
    assert s.n_trips == 5
    assert s.low == pytest.approx(-0.09) and s.high == pytest.approx(0.17)  # 5 % and 95 %
    few = trip_spread(trips[:3], "R-A", settings)
    assert (few.low, few.high, few.n_trips) == (-0.1, 0.1, 0)


def test_route_without_profile_is_flagged_not_raised():
    settings = PlanSettings(capacity_kwh=10.0)
    bases = {"R-A": _bases()["R-A"]}
    fc = forecast_block(_block(), 90.0, 0.0, bases, settings)
    assert fc.legs[1].flags == "no_profile"
    assert math.isnan(fc.legs[1].soc_end_pct) and math.isnan(fc.legs[2].soc_end_pct)
    assert not fc.legs[2].below_reserve


def test_bad_inputs():
    with pytest.raises(InputError, match="capacity"):
        PlanSettings(capacity_kwh=0.0)
    with pytest.raises(InputError, match="reserve"):
        PlanSettings(capacity_kwh=10.0, reserve_pct=120.0)
    with pytest.raises(InputError, match="--soc-pct"):
        forecast_block(_block(), 130.0, 0.0, _bases(), PlanSettings(capacity_kwh=10.0))


def test_alert_raised_once_changed_and_cleared():
    bases = _bases()
    low = PlanSettings(capacity_kwh=10.0)
    fc = forecast_block(_block(), 30.0, 0.0, bases, low)
    a = alert_change(fc, None)
    assert a is not None and a.state == "raised" and a.trip_id == "t1"
    assert "below the 20 % reserve" in a.message
    assert alert_change(fc, a) is None  # same leg: not published again
    later = forecast_block(_block(), 45.0, 0.0, bases, low)  # now t2 is the first below
    b = alert_change(later, a)
    assert b is not None and b.state == "raised" and b.trip_id == "t2"
    fine = forecast_block(_block(), 95.0, 0.0, bases, PlanSettings(capacity_kwh=1000.0))
    c = alert_change(fine, b)
    assert c is not None and c.state == "cleared"
    assert alert_change(fine, c) is None and alert_change(fine, None) is None
    d = a.to_dict()
    assert d["kind"] == "soc_below_reserve" and d["vehicle_id"] == "bus1"


def _prediction(projected_kwh: float, measured_kwh: float, route_id: str) -> Prediction:
    nan = math.nan
    return Prediction(
        time=1600.0,
        vehicle_id="bus1",
        route_id=route_id,
        trip="x-1",
        distance=500.0,
        progress=0.25,
        normative_kwh=2.0,
        projected_kwh=projected_kwh,
        measured_kwh=measured_kwh,
        estimated_kwh=measured_kwh,
        reliability=90.0,
        mass_kg=MASS,
        aux_gain=1.0,
        error_pct=nan,
        deviation_pct=nan,
        remainder_kwh=nan,
        source_kwh=nan,
        drive_measured_kwh=nan,
        aux_measured_kwh=nan,
        checks=0,
    )


def _trip(route_id: str, measured_kwh: float) -> TripSummary:
    return TripSummary(
        vehicle_id="v",
        route_id=route_id,
        trip=f"{route_id}-{measured_kwh}",
        start_time=0.0,
        end_time=100.0,
        distance_m=2000.0,
        measured_kwh=measured_kwh,
        normative_kwh=10.0,
        final_projected_kwh=measured_kwh,
        profile="base",
        status="complete",
    )


def test_soc_capacity_from_trips():
    from busenergy.planning import soc_capacity_kwh

    # 3 trips of 10, 12, 8 kWh that took 4, 4.8, 3.2 % of SoC: 250 kWh per 100 %
    assert soc_capacity_kwh([10.0, 12.0, 8.0], [4.0, 4.8, 3.2]) == pytest.approx(250.0)
    assert soc_capacity_kwh([10.0], [1.0]) is None  # less than 2 % of drop: not yet
    # the NaN and the negative drop (a charge) are left out: only 10 kWh over 4 % counts
    assert soc_capacity_kwh([10.0, math.nan, 5.0], [4.0, 3.0, -1.0]) == pytest.approx(250.0)


def test_day_factor_shrinks_towards_one():
    from busenergy.planning import day_factor

    assert day_factor([], []) == 1.0
    assert day_factor([12.0], [10.0]) == pytest.approx(1.1)  # one trip: half of +20 %
    assert day_factor([12.0] * 3, [10.0] * 3) == pytest.approx(1.15)  # 3/4 of +20 %
    assert day_factor([8.0, math.nan], [10.0, 10.0]) == pytest.approx(0.9)


def test_energy_factor_scales_the_planned_legs_not_the_running_one():
    settings = PlanSettings(capacity_kwh=10.0, reserve_pct=0.0, layover_aux_w=3600.0)
    run = RunningTrip("R-A", 1000.0, 1.0)
    one = forecast_block(_block(layover_s=600.0), 90.0, 1100.0, _bases(), settings, running=run)
    more = forecast_block(
        _block(layover_s=600.0), 90.0, 1100.0, _bases(), settings, running=run,
        energy_factor=1.2,
    )  # fmt: skip
    assert more.legs[0].energy_kwh == one.legs[0].energy_kwh == 1.0
    for a, b in zip(one.legs[1:], more.legs[1:], strict=True):
        assert b.energy_kwh == pytest.approx(1.2 * a.energy_kwh)
        assert b.layover_kwh == pytest.approx(1.2 * a.layover_kwh)
    with pytest.raises(InputError, match="energy_factor"):
        forecast_block(_block(), 90.0, 0.0, _bases(), settings, energy_factor=0.0)

"""The departure prior: trips start from the vehicle's recent state (issue 12, point 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.engine.prior import (
    UNKNOWN,
    PriorParams,
    RecentState,
    departure_prior,
    recent_after_trip,
)
from busenergy.errors import InputError
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame as table
from tests.synth import make_day, route_set

P = PriorParams(share=0.8, mass_tau_s=1800.0, aux_tau_s=3600.0)


def test_nothing_known_or_share_zero_is_the_source_start():
    # the source's theta0 (unladen mass) and gain 1, and the estimator's P0, unchanged
    for recent, params in ((UNKNOWN, P), (RecentState(0.0, 1.2, 1.5), PriorParams(0.0))):
        p = departure_prior(19000.0, 1.0, 1.0, recent, 100.0, params)
        assert (p.mass_kg, p.mass_p, p.aux_gain, p.aux_gain_p) == (19000.0, 1.0, 1.0, 1.0)
        assert p.mass_weight == p.aux_weight == 0.0


def test_deviation_decays_with_the_time_between_trips():
    recent = RecentState(end_time_s=1000.0, mass_ratio=1.2, aux_gain=1.5)
    p = departure_prior(19000.0, 1.0, 2.0, recent, 1000.0 + 1800.0, P)
    # w = share * exp(-gap / tau): mass tau 1800 s, aux tau 3600 s (hand-computed)
    wm, wa = 0.8 * math.exp(-1.0), 0.8 * math.exp(-0.5)
    assert p.mass_weight == pytest.approx(wm, rel=1e-12)
    assert p.mass_kg == pytest.approx(19000.0 * (1.0 + wm * 0.2), rel=1e-12)
    assert p.aux_gain == pytest.approx(1.0 + wa * 0.5, rel=1e-12)
    assert p.aux_gain_p == 2.0
    later = departure_prior(19000.0, 1.0, 2.0, recent, 1000.0 + 8 * 3600.0, P)
    assert 1.0 < later.aux_gain < p.aux_gain and 19000.0 < later.mass_kg < p.mass_kg
    assert later.aux_gain == pytest.approx(1.0, abs=1e-3)  # a night: back to the reference


@pytest.mark.parametrize("departure", [500.0, math.nan, math.inf])
def test_departure_before_the_last_trip_or_unknown_time_gives_the_reference(departure):
    p = departure_prior(19000.0, 1.0, 1.0, RecentState(1000.0, 1.3, 1.6), departure, P)
    assert (p.mass_kg, p.aux_gain) == (19000.0, 1.0)


def test_recent_state_after_a_trip():
    s = recent_after_trip(UNKNOWN, 50.0, "complete", True, True, 22800.0, 19000.0, 1.4)
    assert s == RecentState(50.0, pytest.approx(1.2), 1.4)
    # an abandoned trip, or one without a profile (its estimates are the priors), says
    # nothing: the state stays
    for status, has_profile in (("abandoned", True), ("complete", False)):
        assert recent_after_trip(s, 90.0, status, has_profile, True, 1.0, 1.0, 9.0) is s
    # battery power only: nothing is carried (the gain is fixed, the mass absorbs aux)
    assert recent_after_trip(s, 90.0, "complete", True, False, 19000.0, 19000.0, 1.0) is s
    # a run-away estimate is not carried
    r = recent_after_trip(s, 90.0, "complete", True, True, 60000.0, 19000.0, 1.1)
    assert math.isnan(r.mass_ratio) and r.aux_gain == 1.1
    assert recent_after_trip(s, 90.0, "complete", True, True, math.nan, 19000.0, 50.0) is s
    # a trip a charger fed (issue 8, flag ``charging``) is not carried, as it is not learned
    args = (s, 90.0, "complete", True, True, 20000.0, 19000.0, 1.1)
    assert recent_after_trip(*args, charged=True) is s
    assert recent_after_trip(*args) == RecentState(90.0, pytest.approx(20 / 19), 1.1)
    assert RecentState.from_list(s.to_list()) == s


def test_settings_are_checked():
    with pytest.raises(InputError, match="prior_recent_share must be within 0..1"):
        EngineSettings(prior_recent_share=1.5)
    with pytest.raises(InputError, match="prior_aux_tau_s must be finite and > 0"):
        EngineSettings(prior_aux_tau_s=0.0)


def _departure_errors(settings: EngineSettings) -> tuple[np.ndarray, object]:
    """A base profile from a mild day, replayed on a cold day (auxiliaries at 1.6 times):
    per trip the error of its first projection (at departure) [%]."""
    routes = route_set()
    store = MemoryStore()
    mild = make_day(n_trips=6, seed=5, aux_w=8000.0)
    build_profile(table(mild), routes, "T-A", store)
    build_profile(table(mild), routes, "T-B", store)
    cold = make_day(n_trips=6, seed=6, aux_w=12800.0, t0=1_700_100_000.0)
    result = replay(table(cold), routes, store, settings)
    trips = result.trips[result.trips.status == "complete"].set_index("trip")
    first = result.predictions.groupby("trip", sort=False)["projected_kwh"].first()
    measured = trips.loc[first.index, "measured_kwh"]
    # the source's normative estimate is not the prior's: it stays at the unladen mass
    norm = result.predictions.groupby("trip", sort=False)["normative_kwh"].first()
    np.testing.assert_allclose(norm, trips.loc[first.index, "normative_kwh"], rtol=0)
    return ((first - measured) / measured * 100.0).to_numpy(), result


def test_second_trip_of_a_cold_morning_starts_from_the_first():
    """The forecast at departure of every trip but the first moves towards the cold day.

    Without the prior each trip's first forecast is the mild profile's (too low by the
    missing heating); with it the trips after the first start from the last trip's aux
    gain (about 1.6, 2 minutes before): their departure error must shrink to less than
    60 %, the first trip's stay the same.
    """
    off = EngineSettings(learning=False, prior_recent_share=0.0)
    on = EngineSettings(learning=False, prior_recent_share=0.9)
    err_off, _ = _departure_errors(off)
    err_on, res = _departure_errors(on)
    assert len(err_on) == len(err_off) == 6
    assert err_off[1:].mean() < -5.0  # the case has a gap to close
    assert err_on[0] == pytest.approx(err_off[0], rel=1e-12)
    assert np.abs(err_on[1:]).mean() < 0.6 * np.abs(err_off[1:]).mean()
    gains0 = res.predictions.groupby("trip", sort=False)["aux_gain"].first().to_numpy()
    assert gains0[0] == pytest.approx(1.0, abs=0.05) and np.all(gains0[1:] > 1.3)

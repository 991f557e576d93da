"""Trips start from their context: temperature, time of day (issue 12 points 4 and 5)."""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.profiles.context import V_KNEE_C, ContextModel
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame as table
from tests.synth import make_day, route_set

#: Training days' ambient temperatures [degC]; the heating draws 400 W per K below the knee
TRAIN_C = (-4.0, 0.0, 4.0, 8.0, 12.0, 2.0)
BASE_W = 6000.0
HEAT_W_K = 400.0
DAY_S = 86400.0
T0 = 1_700_000_000.0


def _aux_w(ambient_c: float) -> float:
    return BASE_W + HEAT_W_K * max(V_KNEE_C - ambient_c, 0.0)


def _day(k: int, ambient_c: float, seed: int, ambient: bool = True) -> pd.DataFrame:
    day = make_day(n_trips=4, seed=seed, aux_w=_aux_w(ambient_c), t0=T0 + k * DAY_S, dt=0.2)
    return day.assign(ambient_temperature=ambient_c if ambient else np.nan)


@functools.cache
def _store_frame(ambient: bool) -> tuple[MemoryStore, pd.DataFrame]:
    frames = [_day(k, c, 10 + k, ambient) for k, c in enumerate(TRAIN_C)]
    train = pd.concat(frames, ignore_index=True)
    store = MemoryStore()
    for rid in ("T-A", "T-B"):
        build_profile(table(train), route_set(), rid, store)
    return store, train


def _first_errors(settings: EngineSettings, cold: pd.DataFrame, ambient: bool = True):
    import copy

    store = copy.deepcopy(_store_frame(ambient)[0])
    res = replay(table(cold), route_set(), store, settings)
    trips = res.trips[res.trips.status == "complete"].set_index("trip")
    first = res.predictions.groupby("trip", sort=False)["projected_kwh"].first()
    measured = trips.loc[first.index, "measured_kwh"]
    return ((first - measured) / measured * 100.0).to_numpy(), res


def test_profile_build_fits_the_heating_from_the_streamed_trips():
    store, _ = _store_frame(True)
    prof = store.load_profile("T-A", "base")
    assert prof is not None
    ctx = ContextModel.from_dict(prof.provenance["context"])
    assert ctx.trips == 12  # two trips of T-A per training day
    assert ctx.aux is not None and ctx.aux.kind == "v"
    # the heating slope from 12 trips whose aux power varies +-20 % trip to trip
    assert ctx.aux.coef[1] == pytest.approx(HEAT_W_K, rel=0.35)
    assert ctx.drive is None  # a 16 K span of training temperatures, no drive effect
    assert ctx.base_aux_power_w == pytest.approx(prof.lookup().aux_power_mean_w, rel=1e-12)


def test_a_cold_day_starts_from_its_temperature():
    """Trained on -4..12 degC, held out at -10 degC (heating 1.4x the training mean).

    Without context (and without the departure prior, to see the context alone) every
    trip's first forecast is the training average, too low; with it the error at
    departure must fall to less than half. Breaking the factor (aux_factor = 1) fails.
    """
    cold = _day(0, -10.0, 99).assign(time=lambda f: f["time"] + 30 * DAY_S)
    off = EngineSettings(learning=False, prior_recent_share=0.0, context_profiles=False)
    on = EngineSettings(learning=False, prior_recent_share=0.0, context_profiles=True)
    err_off, _ = _first_errors(off, cold)
    err_on, res = _first_errors(on, cold)
    assert len(err_on) == len(err_off) == 4
    assert err_off.mean() < -8.0  # the case has a gap to close
    assert np.abs(err_on).mean() < 0.5 * np.abs(err_off).mean()
    gains0 = res.predictions.groupby("trip", sort=False)["aux_gain"].first().to_numpy()
    assert np.all(gains0 > 1.25)
    # the source's normative estimate does not move
    norm_off = _first_errors(off, cold)[1].trips["normative_kwh"].to_numpy()
    np.testing.assert_array_equal(res.trips["normative_kwh"].to_numpy(), norm_off)


def test_with_the_prior_a_cold_day_is_not_counted_twice():
    cold = _day(0, -10.0, 99).assign(time=lambda f: f["time"] + 30 * DAY_S)
    both = EngineSettings(learning=False, context_profiles=True)
    err, res = _first_errors(both, cold)
    gains0 = res.predictions.groupby("trip", sort=False)["aux_gain"].first().to_numpy()
    # every trip starts near the context's gain (P(-10 degC) / training mean = 16400 /
    # 10933 = 1.50), the later ones moved by the last trip's own deviation (its aux power
    # varies +-20 % trip to trip); counted twice they would start near 1.5 + 0.8 * 0.5 = 1.9
    assert gains0[0] == pytest.approx(16400.0 / 10933.3, rel=0.01)
    assert np.all(gains0 < 1.75) and np.all(gains0 > 1.25)
    # and the context still helps on top of the prior (the first trip knows nothing else)
    err_prior, _ = _first_errors(EngineSettings(learning=False, context_profiles=False), cold)
    assert np.abs(err).mean() < 0.8 * np.abs(err_prior).mean()


def test_without_ambient_temperature_nothing_changes():
    # the training telemetry had no ambient column: no temperature fit
    store, _ = _store_frame(False)
    ctx = ContextModel.from_dict(store.load_profile("T-A", "base").provenance["context"])
    assert ctx.aux is None and ctx.drive is None


def test_trips_without_ambient_temperature_start_as_before():
    """Held-out telemetry without ambient_temperature: the same predictions to the last
    bit, even where the model has a temperature fit and running-time cells (the cells
    alone made line 401's departure error worse: benchmarks/bench_context.py
    --no-ambient)."""
    import copy
    from dataclasses import replace

    from busenergy.profiles.context import CellFactors

    store = copy.deepcopy(_store_frame(True)[0])
    for rid in ("T-A", "T-B"):
        prof = store.load_profile(rid, "base")
        ctx = ContextModel.from_dict(prof.provenance["context"])
        cells = {f"{d}/{b}": 1.2 for d in ("weekday", "saturday", "sunday") for b in range(5)}
        ctx = replace(ctx, pace=CellFactors(cells, 1.0, 0.1, 0.2))
        assert ctx.aux is not None
        store.save_profile(replace(prof, provenance=dict(prof.provenance, context=ctx.to_dict())))
    cold = _day(0, -10.0, 99, ambient=False).assign(time=lambda f: f["time"] + 30 * DAY_S)
    results = []
    for on in (False, True):
        s = EngineSettings(learning=False, context_profiles=on)
        results.append(replay(table(cold), route_set(), copy.deepcopy(store), s))
    pd.testing.assert_frame_equal(results[1].predictions, results[0].predictions)
    pd.testing.assert_frame_equal(results[1].trips, results[0].trips)


def test_battery_only_trips_start_as_before():
    # no drive-train columns: no context, as no departure prior (issue 8's guarantee on
    # BT failed at 10 % with it: tests/evaluate/test_guarantee.py)
    import copy

    cold = (
        _day(0, -10.0, 99)
        .assign(time=lambda f: f["time"] + 30 * DAY_S)
        .drop(columns=["drive_voltage", "drive_current"])
    )
    assert not table(cold).has_drivetrain
    store = _store_frame(True)[0]
    results = []
    for on in (False, True):
        s = EngineSettings(learning=False, context_profiles=on)
        results.append(replay(table(cold), route_set(), copy.deepcopy(store), s))
    assert len(results[0].trips) == 4
    pd.testing.assert_frame_equal(results[1].predictions, results[0].predictions)

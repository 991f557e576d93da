"""The route's context model: temperature fits, cells, shrinkage (issue 12 point 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from busenergy.engine.context import NEUTRAL, start_prior
from busenergy.engine.prior import UNKNOWN, PriorParams, RecentState, departure_prior
from busenergy.profiles.context import (
    MIN_DRIVE_SPAN_K,
    V_KNEE_C,
    CellFactors,
    ContextModel,
    TemperatureFit,
    cell_of,
    fit_cells,
    fit_context,
    fit_temperature,
)
from busenergy.profiles.profile import ProfileLookup

# 2026-01-19 00:00 UTC, a Monday (calendar)
MONDAY = 1_768_780_800.0


def test_cells_of_departure_times():
    assert cell_of(MONDAY + 8 * 3600.0) == "weekday/1"  # 08:00, band [7, 9)
    assert cell_of(MONDAY + 5 * 86400.0 + 12 * 3600.0) == "saturday/2"
    assert cell_of(MONDAY + 6 * 86400.0 + 20 * 3600.0) == "sunday/4"
    # 23:00 UTC on Sunday is Monday 09:00 at UTC+10
    assert cell_of(MONDAY + 6 * 86400.0 + 23 * 3600.0, utc_offset_h=10.0) == "weekday/2"
    assert cell_of(math.nan) == ""


def test_aux_v_recovers_heating_and_cooling_slopes():
    rng = np.random.default_rng(3)
    t = rng.uniform(-5.0, 30.0, 60)
    p = 6000.0 + 400.0 * np.maximum(V_KNEE_C - t, 0) + 250.0 * np.maximum(t - V_KNEE_C, 0)
    fit = fit_temperature(t, p + rng.normal(0, 200.0, t.size), "v")
    assert fit is not None and fit.kind == "v"
    np.testing.assert_allclose(fit.coef, (6000.0, 400.0, 250.0), rtol=0.08)
    assert fit.loo_rms < 0.2 * fit.const_loo_rms
    # the factor is the fitted value over the training mean; NaN gives 1
    assert fit.factor(-5.0) == pytest.approx(fit.value(-5.0) / np.mean(p), rel=0.02)
    assert fit.factor(math.nan) == 1.0
    assert TemperatureFit.from_dict(fit.to_dict()) == fit


def test_heating_only_data_leaves_the_warm_side_flat():
    # January only: no trip above the knee, the cooling column is left out (flat there)
    rng = np.random.default_rng(4)
    t = rng.uniform(-8.0, 6.0, 30)
    p = 6000.0 + 400.0 * (V_KNEE_C - t) + rng.normal(0, 150.0, t.size)
    fit = fit_temperature(t, p, "v")
    assert fit is not None and fit.coef[2] == 0.0
    assert fit.value(25.0) == pytest.approx(fit.value(V_KNEE_C), rel=1e-12)
    # clipped to the training range widened by 10 K: -30 degC reads as -18 degC
    assert fit.value(-30.0) == pytest.approx(fit.value(float(t.min()) - 10.0), rel=1e-12)


def test_no_temperature_effect_keeps_the_constant():
    rng = np.random.default_rng(5)
    t = rng.uniform(-5.0, 30.0, 40)
    assert fit_temperature(t, 8000.0 + rng.normal(0, 300.0, t.size), "v") is None
    assert fit_temperature(t[:5], 8000.0 + 100 * t[:5], "v") is None  # too few trips


def test_drive_line_needs_a_span_of_12_k():
    rng = np.random.default_rng(6)
    for span, expect in ((8.0, False), (20.0, True)):
        t = rng.uniform(0.0, span, 40)
        e = 1e-4 * (1.0 - 0.004 * t) * (1 + rng.normal(0, 0.002, t.size))
        fit = fit_temperature(t, e, "line", MIN_DRIVE_SPAN_K)
        assert (fit is not None) == expect, span
    assert fit is not None and fit.coef[1] == pytest.approx(-4e-7, rel=0.1)


def test_cells_are_shrunk_and_kept_only_when_they_predict():
    rng = np.random.default_rng(7)
    cells = ["weekday/1"] * 30 + ["weekday/2"] * 30 + ["weekday/3"] * 2
    true = {"weekday/1": 1.10, "weekday/2": 0.95, "weekday/3": 1.0}
    v = np.array([1800.0 * true[c] for c in cells]) * (1 + rng.normal(0, 0.02, len(cells)))
    got = fit_cells(cells, v)
    assert math.isfinite(got.shrink)
    ratio = got.factor("weekday/1") / got.factor("weekday/2")
    assert ratio == pytest.approx(1.10 / 0.95, rel=0.02)
    # the two-trip cell is pulled towards the general value more than a 30-trip cell
    assert abs(math.log(got.factor("weekday/3"))) < abs(math.log(got.factor("weekday/1")))
    assert got.factor("sunday/0") == 1.0
    assert CellFactors.from_dict(got.to_dict()) == got
    # pure noise: leave-one-out prefers no cells at all
    noise = 1800.0 * (1 + rng.normal(0, 0.05, len(cells)))
    none = fit_cells(cells, noise)
    assert math.isinf(none.shrink) and none.factors == {}


def test_context_model_round_trip_and_empty():
    rng = np.random.default_rng(8)
    n = 24
    t0 = MONDAY + np.arange(n) * 3 * 3600.0
    temp = rng.uniform(-5, 10, n)
    aux = 7000.0 + 500.0 * (V_KNEE_C - temp)
    m = fit_context("R", t0, temp, aux, np.full(n, 1e-4), np.full(n, 1800.0))
    assert m.aux is not None and m.drive is None and not m.empty
    assert ContextModel.from_dict(m.to_dict()) == m
    # without temperatures (the column missing) nothing is fitted on them
    m2 = fit_context("R", t0, np.full(n, math.nan), aux, np.full(n, 1e-4), np.full(n, 1800.0))
    assert m2.aux is None and m2.drive is None and m2.empty


def _lookup(aux_w: float = 8000.0, duration_s: float = 1800.0) -> ProfileLookup:
    return ProfileLookup(10.0, [0.0, 1e-4], [0.0, duration_s], 60.0, [0.0, 1.0], aux_w, [0, 1])


def test_start_prior_factors_and_updated_profiles():
    aux = TemperatureFit("v", (6000.0, 400.0, 0.0), 8000.0, -5.0, 10.0, 100.0, 900.0)
    pace = CellFactors({"weekday/1": 1.1}, 4.0, 0.01, 0.02)
    load = CellFactors({"weekday/1": 1.05}, 4.0, 0.01, 0.02)
    m = ContextModel("R", 30, 0.0, aux, None, pace, load, 1800.0, 8000.0, 1e-4)
    at8 = MONDAY + 8 * 3600.0
    s = start_prior(m, _lookup(), "base", 1.0, at8)
    # P(1 degC) = 6000 + 400 * 15 = 12000 W over the mean 8000 W (hand-computed)
    assert s.aux_factor == pytest.approx(1.5, rel=1e-12)
    assert (s.pace_factor, s.mass_factor, s.cell) == (1.1, 1.05, "weekday/1")
    # an updated profile that already learned 1.25 times the aux power and a 10 % longer
    # running time: only the rest is the context's; its drive per kg says nothing
    u = start_prior(m, _lookup(10000.0, 1980.0), "updated", 1.0, at8)
    assert u.aux_factor == pytest.approx(1.5 * 0.8, rel=1e-12)
    assert u.pace_factor == pytest.approx(1.1 / 1.1, rel=1e-12)
    assert u.mass_factor == 1.0
    assert start_prior(None, _lookup(), "base", 1.0, at8) is NEUTRAL
    # no temperature known (no ambient column): no context at all, as before
    assert start_prior(m, _lookup(), "base", math.nan, at8) is NEUTRAL


def test_prior_carries_deviations_from_the_context_reference():
    p = PriorParams(share=0.8, mass_tau_s=3600.0, aux_tau_s=3600.0)
    # the last trip showed the cold day (gain 1.5) that the context also expects: the
    # start is 1.5, not 1.5 + 0.8 * 0.5 (counted twice)
    recent = RecentState(0.0, 1.0, 1.5)
    d = departure_prior(19000.0, 1.0, 1.0, recent, 0.0, p, mass_ref=1.0, gain_ref=1.5)
    assert d.aux_gain == pytest.approx(1.5, rel=1e-12)
    d = departure_prior(19000.0, 1.0, 1.0, RecentState(0.0, 1.2, 1.2), 0.0, p, 1.1, 1.5)
    assert d.aux_gain == pytest.approx(1.5 + 0.8 * (1.2 - 1.5), rel=1e-12)
    assert d.mass_kg == pytest.approx(19000.0 * (1.1 + 0.8 * 0.1), rel=1e-12)
    # nothing known: the context's reference itself
    d = departure_prior(19000.0, 1.0, 1.0, UNKNOWN, 0.0, p, 1.1, 1.5)
    assert (d.mass_kg, d.aux_gain) == (pytest.approx(20900.0), 1.5)

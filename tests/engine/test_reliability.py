"""The reliability's error stays meaningful where energy so far is near zero (issue 8).

busenergy.engine.vehicle.reliability_error_pct: |est - meas| / max(|meas|, floor) with the
floor ``reliability_floor_share`` * |normative|; the engine's inlined copy must give the
same numbers as the function on every sample.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.engine.vehicle import reliability_error_pct, reliability_pct
from busenergy.errors import InputError
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set


def test_reliability_error_by_definition() -> None:
    # energy so far above the floor: the source's |est - meas| / meas (0.2 / 8 = 2.5 %)
    assert reliability_error_pct(8.2, 8.0, 4.0) == pytest.approx(2.5, rel=1e-12)
    assert reliability_error_pct(7.8, 8.0, 4.0) == pytest.approx(2.5, rel=1e-12)
    # near zero (a regenerating downhill): 0.05 kWh off after 0.05 kWh reads 100 % by
    # the source's error; against a 4 kWh floor it is 1.25 %
    assert reliability_error_pct(0.1, 0.05, 0.0) == pytest.approx(100.0, rel=1e-12)
    assert reliability_error_pct(0.1, 0.05, 4.0) == pytest.approx(1.25, rel=1e-12)
    # negative energy so far (more regenerated than used) divides by its size or the floor
    assert reliability_error_pct(-0.5, -1.0, 0.0) == pytest.approx(50.0, rel=1e-12)
    assert reliability_error_pct(-0.5, -1.0, 2.0) == pytest.approx(25.0, rel=1e-12)
    # energy bridged over gaps counts as error: (0.2 + 0.2) / 8 = 5 %
    assert reliability_error_pct(8.2, 8.0, 4.0, 0.2) == pytest.approx(5.0, rel=1e-12)
    # nothing to divide by: 0
    assert reliability_error_pct(0.0, 0.0, 0.0) == 0.0
    assert reliability_pct(reliability_error_pct(0.1, 0.05, 4.0)) == pytest.approx(93.75)
    assert reliability_pct(reliability_error_pct(0.1, 0.05, 0.0)) == 0.0


@pytest.mark.parametrize("value", [-0.5, float("nan")])
def test_reliability_floor_share_is_validated(value: float) -> None:
    with pytest.raises(InputError, match="reliability_floor_share"):
        EngineSettings(reliability_floor_share=value)


@pytest.fixture(scope="module")
def days() -> tuple[pd.DataFrame, pd.DataFrame]:
    # profiles from one day, replayed on a heavier bus with more auxiliary load: the
    # estimate of energy so far is off early on, so reliability takes values below 100
    return make_day(n_trips=2, seed=5), make_day(
        n_trips=2, seed=6, aux_w=14000.0, mass_kg=(27000.0,)
    )


@pytest.mark.parametrize("share", [1.0, 0.3, 0.0])
def test_engine_reliability_follows_the_function(
    days: tuple[pd.DataFrame, pd.DataFrame], share: float
) -> None:
    routes = route_set()
    store = MemoryStore()
    base = table_from_frame(days[0])
    build_profile(base, routes, "T-A", store)
    build_profile(base, routes, "T-B", store)
    settings = EngineSettings(learning=False, reliability_floor_share=share)
    pred = replay(table_from_frame(days[1]), routes, store, settings).predictions
    assert len(pred) > 1000
    rel = pred["reliability"].to_numpy()
    assert ((rel > 0.0) & (rel < 100.0)).mean() > 0.2  # the formula is exercised
    expected = np.array(
        [
            reliability_pct(reliability_error_pct(e, m, share * abs(n), b))
            for e, m, n, b in zip(
                pred["estimated_kwh"],
                pred["measured_kwh"],
                pred["normative_kwh"],
                pred["bridged_kwh"],
                strict=True,
            )
        ]
    )
    np.testing.assert_allclose(pred["reliability"].to_numpy(), expected, rtol=1e-9, atol=1e-9)
    # the start of a trip, where energy so far is small, is where the floor matters
    early = pred["measured_kwh"].to_numpy() < share * pred["normative_kwh"].to_numpy()
    if share > 0.0:
        assert early.sum() > 100

"""Issue 7 point 7: ``build_profile`` (trips spilled to disk, running sums) gives the profile
and RMSE curve of cutting every trip into memory and averaging them at once."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_array_equal

from busenergy.engine import build_profile, cut_trips
from busenergy.engine.replay import _drop_length_outliers
from busenergy.profiles import TripFacts, build_base_profile
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set


def test_build_profile_equals_the_in_memory_build() -> None:
    day = make_day(n_trips=6, seed=23)
    routes = route_set()
    for route in ("T-A", "T-B"):
        got = build_profile(table_from_frame(day), routes, route)
        records, _ = cut_trips(table_from_frame(day), routes, route)
        kept, _ = _drop_length_outliers([TripFacts.of(r) for r in records])
        keys = {f.key for f in kept}
        want = build_base_profile(
            [r for r in records if (r.vehicle_id, r.trip_id) in keys],
            route,
            routes.get(route).unladen_mass_kg,
        )
        assert got.profile.trip_count == want.profile.trip_count >= 2
        assert_array_equal(got.profile.distance_m, want.profile.distance_m)
        for name in ("rci_m_s2", "time_s", "aux_power_w"):
            assert_array_equal(getattr(got.profile, name), getattr(want.profile, name))
        assert_array_equal(got.rmse.rmse_m_s2, want.rmse.rmse_m_s2)
        assert got.profile.provenance["trip_ids"] == want.profile.provenance["trip_ids"]
        assert got.trip_profiles == () and len(want.trip_profiles) == got.profile.trip_count
        assert np.isfinite(got.profile.normative_kwh(19000.0))

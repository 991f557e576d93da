"""Issue 7 point 7: the base profile built in two passes holding one trip at a time.

``build_base_profile_streaming`` (facts first, then the trips one at a time) must give
what averaging all trip profiles at once gives: :func:`average_profiles` of the trip
profiles on the mean length and the wanted step, and :func:`rmse_curve` of them. The
reference here is those two functions called on the list of all trip profiles (the
build before issue 7 point 7 was exactly that), on trips of different lengths, masses,
sample rates and shapes, so a change to the running sums (a weight, the grid, the
baseline of the RMSE curve) fails the comparison.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from busenergy.errors import ProfileError
from busenergy.profiles import (
    TripFacts,
    TripRecord,
    TripSpill,
    average_profiles,
    build_base_profile,
    build_base_profile_streaming,
    default_grid_step_m,
    rmse_curve,
    trip_profile,
)

M0 = 19000.0


def noisy_record(seed: int, trip_id: str, route_id: str = "401-A") -> TripRecord:
    """A trip of random length, mass, sample rate, speed profile and RCI (seeded)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(800, 1600))
    dt = float(rng.choice([0.1, 0.5, 1.0]))
    speed = np.clip(8.0 + 3.0 * np.sin(np.arange(n) / 40.0) + rng.normal(0, 1, n), 0, None)
    speed[rng.integers(0, n, 30)] = 0.0  # standstills
    d = np.concatenate(([0.0], np.cumsum(speed[:-1] * dt)))
    t = np.arange(n) * dt
    rci = 0.3 + 0.2 * np.sin(d / 150.0) + rng.normal(0, 0.05, n)
    mass = M0 + float(rng.uniform(0, 4000))
    drive = np.concatenate(([0.0], np.cumsum(rci[1:] * np.diff(d)))) * mass
    aux = np.cumsum(np.full(n, 4000.0 + 1000.0 * rng.random()) * dt) - 4000.0 * dt
    aux -= aux[0]
    return TripRecord(
        time_s=t, distance_m=d, drive_energy_j=drive, aux_energy_j=aux,
        battery_energy_j=drive + aux, route_id=route_id, vehicle_id=f"bus-{seed % 3}",
        trip_id=trip_id, mass_kg=mass,
    )  # fmt: skip


def reference(records: list[TripRecord], grid_step_m: float | None = None):  # type: ignore[no-untyped-def]
    """All trip profiles in memory, averaged at once (the build before the change)."""
    wanted = default_grid_step_m(records) if grid_step_m is None else grid_step_m
    length = float(np.mean([r.length_m for r in records]))
    trips = [trip_profile(r, wanted) for r in records]
    profile = average_profiles(trips, "401-A", "base", M0, length_m=length, grid_step_m=wanted)
    return profile, rmse_curve(trips)


@pytest.mark.parametrize("seeds", [range(3), range(10, 22), range(40, 47)])
@pytest.mark.parametrize("grid_step_m", [None, 7.3])
def test_streaming_build_equals_averaging_all_trips(
    seeds: range, grid_step_m: float | None
) -> None:
    records = [noisy_record(s, f"t{s}") for s in seeds]
    want, want_rmse = reference(records, grid_step_m)
    got = build_base_profile_streaming(
        [TripFacts.of(r) for r in records], iter(records), "401-A", M0, grid_step_m=grid_step_m
    )
    p = got.profile
    assert_array_equal(p.distance_m, want.distance_m)
    assert_allclose(p.rci_m_s2, want.rci_m_s2, rtol=1e-12, atol=1e-15)
    assert_allclose(p.time_s, want.time_s, rtol=1e-12, atol=1e-12)
    assert_allclose(p.aux_power_w, want.aux_power_w, rtol=1e-12, atol=1e-9)
    assert p.trip_count == want.trip_count == len(records)
    assert_allclose(p.measured_kwh, want.measured_kwh, rtol=1e-12)
    for key in ("trip_ids", "vehicle_ids", "averaged"):
        assert p.provenance[key] == want.provenance[key]
    assert_array_equal(got.rmse.trip_count, want_rmse.trip_count)
    assert_allclose(got.rmse.rmse_m_s2, want_rmse.rmse_m_s2, rtol=1e-10, atol=1e-15)
    assert got.rmse.rmse_m_s2[0] == 0.0 and got.trip_profiles == ()
    # the in-memory build is the same function, keeping the trip profiles
    whole = build_base_profile(records, "401-A", M0, grid_step_m=grid_step_m)
    assert_array_equal(whole.profile.rci_m_s2, p.rci_m_s2)
    assert len(whole.trip_profiles) == len(records)


def test_streaming_build_skips_what_the_facts_reject_and_passes_over_dropped_trips() -> None:
    good = [noisy_record(s, f"g{s}") for s in range(4)]
    other = noisy_record(9, "o9", route_id="401-B")
    dropped = noisy_record(8, "d8")  # e.g. a length outlier dropped between the passes
    facts = [TripFacts.of(r) for r in (good[0], other, good[1], good[2], good[3])]
    records = [good[0], other, good[1], dropped, good[2], good[3]]
    got = build_base_profile_streaming(facts, iter(records), "401-A", M0)
    want, _ = reference(good)
    assert_allclose(got.profile.rci_m_s2, want.rci_m_s2, rtol=1e-12, atol=1e-15)
    assert [s["trip_id"] for s in got.skipped] == ["o9"]
    assert got.profile.provenance["trip_ids"] == ["g0", "g1", "g2", "g3"]


def test_streaming_build_says_when_the_second_pass_differs() -> None:
    recs = [noisy_record(s, f"t{s}") for s in range(3)]
    facts = [TripFacts.of(r) for r in recs]
    with pytest.raises(ProfileError, match="gave trip 't2'.*first pass had trip 't1'.*again"):
        build_base_profile_streaming(facts, iter([recs[0], recs[2], recs[1]]), "401-A", M0)
    with pytest.raises(ProfileError, match="ended after 2 of the first pass's 3 healthy"):
        build_base_profile_streaming(facts, iter(recs[:2]), "401-A", M0)


def test_spill_gives_the_records_back_exactly(tmp_path) -> None:  # type: ignore[no-untyped-def]
    recs = [noisy_record(s, f"t{s}") for s in range(5)]
    with TripSpill(tmp_path) as spill:
        facts = [spill.add(r) for r in recs]
        assert spill.facts == facts == [TripFacts.of(r) for r in recs]
        assert spill.bytes_written == sum(5 * 8 * r.n_samples for r in recs)
        back = list(spill.records())
        some = [r.trip_id for r in spill.records({("bus-1", "t1"), ("bus-0", "t3")})]
    assert some == ["t1", "t3"]
    for a, b in zip(recs, back, strict=True):
        for name in ("time_s", "distance_m", "drive_energy_j", "aux_energy_j",
                     "battery_energy_j"):  # fmt: skip
            assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.trip_id, a.vehicle_id, a.route_id, a.mass_kg, a.has_drivetrain) == (
            b.trip_id, b.vehicle_id, b.route_id, b.mass_kg, b.has_drivetrain)  # fmt: skip
    with pytest.raises(ProfileError, match="spill is closed"):
        list(spill.records())

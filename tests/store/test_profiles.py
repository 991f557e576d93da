"""Reference profiles in the store: round-trip, newest-of-kind, corruption, active profile."""

from __future__ import annotations

import io
import re
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from busenergy.errors import ProfileError
from busenergy.profiles.profile import RouteProfile
from busenergy.store import ActiveProfile, Store, schema
from busenergy.store.codec import checksum


def _set_blob(store: Store, profile_id: int, blob: bytes, *, fix_checksum: bool) -> None:
    """Overwrite a stored blob with raw SQL, as disk corruption or a bad tool would."""
    values: dict[str, Any] = {"arrays": blob}
    if fix_checksum:
        values["checksum"] = checksum(blob)
    t = schema.profiles
    with store.engine.begin() as conn:
        conn.execute(sa.update(t).where(t.c.id == profile_id).values(**values))


def _blob(store: Store, profile_id: int) -> bytes:
    t = schema.profiles
    with store.engine.connect() as conn:
        return bytes(conn.execute(sa.select(t.c.arrays).where(t.c.id == profile_id)).scalar_one())


def test_profile_round_trips_exactly(
    store: Store, make_profile: Any, assert_identical: Any
) -> None:
    profile = make_profile(provenance={"files": ["a.csv", "b.csv"], "nested": {"x": [1, 2.5]}})
    store.save_profile(profile)
    assert_identical(store.load_profile("401-A", "base"), profile)


def test_unhealthy_profile_with_nan_and_special_values_round_trips(
    store: Store, make_profile: Any, assert_identical: Any
) -> None:
    # NaN with a payload and -0.0 must survive bit for bit; the blob keeps them, SQL floats
    # would not (SQLite turns NaN into NULL).
    odd_nan = np.frombuffer(np.uint64(0x7FF8_0000_0000_1234).tobytes(), dtype=np.float64)[0]
    base = make_profile(n_points=6)
    rci = base.rci_m_s2.copy()
    rci[1:4] = [odd_nan, -0.0, np.inf]
    profile = make_profile(n_points=6, rci_m_s2=rci, mass_kg=float("nan"), measured_kwh=0.0)
    assert not profile.healthy
    store.save_profile(profile)
    assert_identical(store.load_profile("401-A", "base"), profile)


def test_load_profile_returns_newest_of_kind_and_none_when_missing(
    store: Store, make_profile: Any
) -> None:
    assert store.load_profile("401-A", "base") is None
    store.save_profile(make_profile(seed=1))
    store.save_profile(make_profile(seed=2))
    store.save_profile(make_profile(kind="prior", seed=3))
    store.save_profile(make_profile(route_id="401-B", seed=4))
    loaded = store.load_profile("401-A", "base")
    assert loaded is not None and loaded.provenance["seed"] == 2
    prior = store.load_profile("401-A", "prior")
    assert prior is not None and prior.provenance["seed"] == 3
    assert store.load_profile("401-A", "updated") is None


def test_trip_kind_is_not_a_reference_kind(store: Store, make_profile: Any) -> None:
    with pytest.raises(ProfileError, match=r"'trip' is not a reference kind; use one of base"):
        store.save_profile(make_profile(kind="trip"))
    with pytest.raises(ProfileError, match="not a reference kind"):
        store.load_profile("401-A", "trip")
    assert store.list_profiles() == []


def test_list_profiles_gives_metadata(store: Store, make_profile: Any) -> None:
    store.save_profile(make_profile(route_id="401-B", n_points=11))
    store.save_profile(make_profile(n_points=21, kind="prior"))
    infos = store.list_profiles()
    assert [(i.route_id, i.kind, i.n_points) for i in infos] == [
        ("401-A", "prior", 21),
        ("401-B", "base", 11),
    ]
    only_a = store.list_profiles("401-A")
    assert len(only_a) == 1
    info = only_a[0]
    assert info.grid_step_m == 10.0 and info.length_m == 200.0
    assert info.trip_count == 5 and info.mass_kg == 14500.0 and info.measured_kwh == 12.5
    assert info.created_at.tzinfo is not None and len(info.checksum) == 64
    assert infos[0].id > infos[1].id  # saved second, so newer


# ---------------------------------------------------------------------- property test
_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def _profiles(draw: st.DrawFn) -> RouteProfile:
    n = draw(st.integers(min_value=0, max_value=300))
    arrays = [draw(hnp.arrays(np.float64, (n,), elements=_floats)) for _ in range(4)]
    provenance = draw(
        st.dictionaries(
            st.text(max_size=8),
            st.one_of(
                st.text(max_size=20),
                st.integers(-(2**53), 2**53),
                _floats,
                st.lists(st.text(max_size=5), max_size=3),
            ),
            max_size=4,
        )
    )
    return RouteProfile(
        route_id=draw(st.text(min_size=1, max_size=30).filter(lambda s: "\x00" not in s)),
        kind=draw(st.sampled_from(["base", "updated", "prior"])),
        distance_m=arrays[0],
        rci_m_s2=arrays[1],
        time_s=arrays[2],
        aux_power_w=arrays[3],
        trip_count=draw(st.integers(0, 2**31 - 1)),
        mass_kg=draw(_floats),
        measured_kwh=draw(_floats),
        provenance=provenance,
    )


def _same_json(a: Any, b: Any) -> bool:
    """Equality that counts NaN as equal to NaN (JSON round-trips NaN)."""
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_json(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_json(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b) and type(a) is type(b)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(profile=_profiles())
def test_any_profile_round_trips(store: Store, profile: RouteProfile) -> None:
    # one store for all examples: the newest row of the kind is the one just saved
    store.save_profile(profile)
    loaded = store.load_profile(profile.route_id, profile.kind)
    assert loaded is not None
    for name in ("distance_m", "rci_m_s2", "time_s", "aux_power_w"):
        assert getattr(loaded, name).tobytes() == getattr(profile, name).tobytes(), name
    assert (loaded.route_id, loaded.kind, loaded.trip_count) == (
        profile.route_id,
        profile.kind,
        profile.trip_count,
    )
    for name in ("mass_kg", "measured_kwh"):
        assert _same_json(getattr(loaded, name), getattr(profile, name)), name
    assert _same_json(loaded.provenance, profile.provenance)


# ---------------------------------------------------------------------- corruption
def test_flipped_byte_in_blob_is_reported_as_corrupt(store: Store, make_profile: Any) -> None:
    store.save_profile(make_profile())
    (info,) = store.list_profiles()
    blob = bytearray(_blob(store, info.id))
    blob[-3] ^= 0x01
    _set_blob(store, info.id, bytes(blob), fix_checksum=False)
    expected = (
        rf"base profile {info.id} of route 401-A is corrupt \(checksum mismatch\); "
        r"rebuild it with 'busenergy profile build'"
    )
    with pytest.raises(ProfileError, match=expected):
        store.load_profile("401-A", "base")


@pytest.mark.parametrize(
    ("blob_array", "why"),
    [
        (np.zeros((4, 7)), r"blob has shape \(4, 7\), expected \(4, 51\)"),
        (np.zeros((4, 51), dtype=np.float32), "blob has dtype float32, expected float64"),
        (None, "blob does not decode"),
    ],
)
def test_blob_with_good_checksum_but_wrong_content_is_corrupt(
    store: Store, make_profile: Any, blob_array: Any, why: str
) -> None:
    store.save_profile(make_profile(n_points=51))
    (info,) = store.list_profiles()
    if blob_array is None:
        blob = b"not a numpy file"
    else:
        buf = io.BytesIO()
        np.save(buf, blob_array)
        blob = buf.getvalue()
    _set_blob(store, info.id, blob, fix_checksum=True)
    with pytest.raises(ProfileError, match=rf"is corrupt \({why}"):
        store.load_profile("401-A", "base")


def test_corrupt_provenance_json_is_corrupt(store: Store, make_profile: Any) -> None:
    store.save_profile(make_profile())
    t = schema.profiles
    with store.engine.begin() as conn:
        conn.execute(sa.update(t).values(provenance="{not json"))
    with pytest.raises(ProfileError, match=r"is corrupt \(JSON does not decode"):
        store.load_profile("401-A", "base")


@pytest.mark.parametrize(
    ("column", "value", "why"),
    [
        ("mass_kg", "{bad", "mass_kg holds '{bad', not a number"),
        ("measured_kwh", "x", "measured_kwh holds 'x', not a number"),
        ("trip_count", "many", "trip_count holds 'many', not a whole number"),
        ("n_points", 1.5, "n_points holds 1.5, not a whole number"),
    ],
)
def test_a_number_column_holding_text_is_corrupt_not_a_traceback(
    tmp_path: Any, make_profile: Any, column: str, value: object, why: str
) -> None:
    """Regression: a SQLite profile row whose mass, energy or count held text (a SQLite
    column takes any type; the checksum covers the arrays only) ended replay, profile show
    and profile map in a ValueError traceback. Expected: the profile is corrupt, named, in
    loading (so the engine passes it over with a warning) and in listing."""
    from busenergy.store import open_store

    with open_store(str(tmp_path / "s.db")) as store:
        store.save_profile(make_profile())
        with store.engine.begin() as conn:
            conn.exec_driver_sql(f"UPDATE profiles SET {column} = ?", (value,))
        message = rf"base profile 1 of route 401-A is corrupt \({why}\); rebuild it with"
        with pytest.raises(ProfileError, match=message):
            store.load_profile("401-A", "base")
        with pytest.raises(ProfileError, match=message):
            store.list_profiles()
        corrupt: list[str] = []  # or left out of the listing and named (profile show)
        assert store.list_profiles(corrupt=corrupt) == []
        assert len(corrupt) == 1 and re.match(message, corrupt[0]), corrupt
        with pytest.raises(ProfileError, match=r"no usable profile for route 401-A: base") as e:
            store.active_profile("401-A")
        assert str(e.value).count("rebuild") == 1, "the advice once, not twice"


def test_profile_in_other_units_is_refused(store: Store, make_profile: Any) -> None:
    store.save_profile(make_profile())
    t = schema.profiles
    with store.engine.begin() as conn:
        conn.execute(sa.update(t).values(units='{"distance_m": "km"}'))
    with pytest.raises(ProfileError, match=r"stored in other units \(distance_m\)"):
        store.load_profile("401-A", "base")


# ---------------------------------------------------------------------- active profile
def test_active_profile_prefers_healthy_updated(store: Store, make_profile: Any) -> None:
    assert store.active_profile("401-A") is None
    store.save_profile(make_profile(kind="prior", seed=1))
    active = store.active_profile("401-A")
    assert isinstance(active, ActiveProfile) and active.kind == "prior"
    store.save_profile(make_profile(seed=2))
    active = store.active_profile("401-A")
    assert active is not None and active.kind == "base" and active.skipped == ()
    store.save_profile(make_profile(kind="updated", seed=3))
    active = store.active_profile("401-A")
    assert active is not None and active.kind == "updated"
    assert active.profile.provenance["seed"] == 3 and active.skipped == ()


def test_active_profile_skips_corrupt_updated_and_uses_base(
    store: Store, make_profile: Any
) -> None:
    store.save_profile(make_profile(seed=1))
    store.save_profile(make_profile(kind="updated", seed=2))
    updated_id = max(i.id for i in store.list_profiles())
    blob = bytearray(_blob(store, updated_id))
    blob[100] ^= 0xFF
    _set_blob(store, updated_id, bytes(blob), fix_checksum=False)
    active = store.active_profile("401-A")
    assert active is not None and active.kind == "base"
    assert active.profile.provenance["seed"] == 1
    assert len(active.skipped) == 1
    assert (
        f"updated profile {updated_id} of route 401-A is corrupt (checksum mismatch)"
        in (active.skipped[0])
    )


def test_active_profile_skips_unhealthy_updated(store: Store, make_profile: Any) -> None:
    store.save_profile(make_profile(seed=1))
    rci = make_profile().rci_m_s2.copy()
    rci[5] = np.nan
    store.save_profile(make_profile(kind="updated", rci_m_s2=rci))
    active = store.active_profile("401-A")
    assert active is not None and active.kind == "base"
    assert active.skipped == (
        "updated profile of route 401-A is unhealthy: rci_m_s2 has NaN or infinite values",
    )


def test_active_profile_raises_when_no_profile_is_usable(store: Store, make_profile: Any) -> None:
    store.save_profile(make_profile(measured_kwh=0.0))
    with pytest.raises(
        ProfileError,
        match=r"no usable profile for route 401-A: base profile of route 401-A is "
        r"unhealthy: measured trip energy is zero",
    ):
        store.active_profile("401-A")


def test_profile_health_is_worked_out_once_and_handed_out_as_a_fresh_list(
    make_profile: Any,
) -> None:
    # (issue 7) health() is cached per profile (its fields are frozen, its arrays
    # read-only): each profile still answers for itself, and a caller may edit its list
    import dataclasses

    good = make_profile()
    assert good.health() == [] and good.healthy
    found = good.health()
    found.append("edited by the caller")
    assert good.health() == []
    bad = dataclasses.replace(good, mass_kg=-1.0)
    assert bad.health() == ["mass_kg is not positive"] and not bad.healthy
    assert good.healthy  # the cache is the profile's own
    with pytest.raises(ValueError):
        good.rci_m_s2[3] = np.nan  # read-only arrays: the cached answer cannot go stale


def test_a_datetime_column_holding_text_is_a_store_error(tmp_path: Any, make_profile: Any) -> None:
    """Regression: text in a profile row's created_at (a SQLite DATETIME column takes any
    type) failed as SQLAlchemy fetched the row: a ValueError traceback in replay and
    profile show. Expected: a StoreError saying the store is damaged and what to do."""
    from busenergy.errors import StoreError
    from busenergy.store import open_store

    with open_store(str(tmp_path / "s.db")) as store:
        store.save_profile(make_profile())
        with store.engine.begin() as conn:
            conn.exec_driver_sql("UPDATE profiles SET created_at = 'x'")
        damaged = r"a stored value does not decode \(Invalid isoformat string: 'x'\); the store"
        with pytest.raises(StoreError, match=r"cannot load a profile from store .*" + damaged):
            store.load_profile("401-A", "base")
        with pytest.raises(StoreError, match=r"cannot list profiles from store .*" + damaged):
            store.list_profiles()

"""Engine snapshots: a restored engine goes on to the very numbers of one never stopped.

Run A feeds a vehicle's day straight through one engine; run B cuts it at random points
(mid-trip, at departure and arrival, around a gap, between trips), snapshots the engine,
restores it into a new engine with a fresh profile cache and learner over the same store,
and goes on. Every prediction, trip summary, stored trip and profile must be equal bit
for bit, and so must the final snapshots.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import struct
import zlib
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from busenergy.engine import EngineSettings, build_profile
from busenergy.engine import checks as ck
from busenergy.engine.fleet import iter_samples
from busenergy.engine.learning import Learner, RouteProfiles
from busenergy.engine.snapshot import (
    FORMAT_VERSION,
    profile_digest,
    restore_engine,
    snapshot_engine,
    snapshot_info,
)
from busenergy.engine.vehicle import VehicleEngine
from busenergy.errors import SnapshotError
from busenergy.records import PREDICTION_COLUMNS
from busenergy.routes import RouteSet
from busenergy.routes.detector import TripDetector
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.cleaning import SampleCleaner
from busenergy.telemetry.readers import table_from_frame
from tests.synth import add_detour, make_day, path_route_set, route_set

VEHICLE = "snap-bus"


# ---------------------------------------------------------------------- bitwise equality
def bits(x: Any) -> Any:
    """A value with every float replaced by its 8 bytes (any NaN as one token)."""
    if isinstance(x, float):
        return "nan" if x != x else struct.pack("<d", x)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return tuple(bits(v) for v in dataclasses.astuple(x))
    if isinstance(x, tuple | list):
        return tuple(bits(v) for v in x)
    if isinstance(x, dict):
        return {k: bits(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return x.dtype.str, x.tobytes()
    return x


def store_bits(store: MemoryStore) -> Any:
    profiles = {k: bits(p.to_dict()) for k, p in sorted(store.profiles.items())}
    pending = {k: [(t, bits(p.to_dict())) for t, p in v] for k, v in sorted(store.pending.items())}
    # (issue 12 point 6) and the routes' learned intervals
    return bits(store.trips), profiles, pending, store._counter, dict(store.interval_states)


# ---------------------------------------------------------------------- cases
@dataclasses.dataclass
class Case:
    samples: list[tuple[Any, ...]]
    routes: RouteSet
    base: MemoryStore
    settings: EngineSettings
    has_drivetrain: bool
    events: dict[str, list[int]]
    # run A, never interrupted
    predictions: list[Any]
    store: Any
    summaries: Any
    final: bytes


def engine_on(store: MemoryStore, case: Case) -> tuple[RouteProfiles, Learner]:
    s = case.settings
    profiles = RouteProfiles(store, use_updated=s.learning)
    learner = Learner(store, profiles, learning=s.learning, history_trips=s.update_history_trips)
    return profiles, learner


def feed(engine: VehicleEngine, samples: list[tuple[Any, ...]]) -> list[Any]:
    out = []
    for _vid, rid, t, lat, lon, hdg, v, odo, vb, ib, vd, idr in samples:
        out.append(engine.step(t, lat, lon, hdg, v, odo, vb, ib, vd, idr, rid))
    return out


@functools.cache
def case(
    rate_hz: int,
    drivetrain: bool,
    faults: bool,
    learning: bool,
    profiles: str,
    estimator: str = "kalman",
    prior_share: float = 0.0,
    split: bool = False,
    paths: bool = False,
    interval_min_trips: int = 10,
) -> Case:
    """One vehicle's day (5 trips A/B/A/B/A) and run A over it.

    With ``paths`` (issue 12 point 8): path matching on, no route ids, a decoy route
    sharing T-A's first 1000 m listed first, and a detour on the second T-A trip (1500 to
    2200 m, after the decoy has turned off: a detour where it turns off would be taken for
    it).
    """
    day = make_day(VEHICLE, n_trips=5, seed=7, dt=1.0 / rate_hz, layover_s=60.0)
    routes = route_set()
    if paths:
        routes = path_route_set(branch_at_m=1000.0)
        day = add_detour(day, 2, 1500.0, 2200.0).assign(route_id="")
    base = MemoryStore()
    s = EngineSettings(
        learning=learning,
        estimator=estimator,
        prior_recent_share=prior_share,
        battery_only_split=split,
        path_matching=paths,
        interval_min_trips=interval_min_trips,
        interval_window_trips=max(interval_min_trips, 10),
    )
    if profiles == "base":
        for rid in ("T-A", "T-B"):
            # (with the split: profiles from a drive-train feed, the bus on battery alone)
            # (paths: built without the decoy, whose shared start zone would take T-A's
            # trips in the geofence-only profile build)
            build = path_route_set() if paths else routes
            build_profile(table_from_frame(day), build, rid, base)
    frame = day
    if faults:
        rng = np.random.default_rng(11)
        frame = day.copy()
        n = len(frame)
        frame.loc[rng.choice(n, n // 40, replace=False), ["lat", "lon"]] = np.nan
        frame.loc[rng.choice(n, n // 60, replace=False), "battery_current"] = np.nan
        first = day.attrs["truth"][0]["start_time"]
        gap = (frame["time"] > first + 100.0) & (frame["time"] < first + 160.0)
        frame = frame[~gap]
        frame = pd.concat([frame, frame.iloc[500:520]]).sort_values("time", kind="stable")
    if not drivetrain:
        frame = frame.assign(drive_voltage=np.nan, drive_current=np.nan)
    samples = list(iter_samples(table_from_frame(frame)))
    c = Case(samples, routes, base, s, drivetrain, {}, [], None, None, b"")
    store = copy.deepcopy(base)
    prof, learner = engine_on(store, c)
    eng = VehicleEngine(VEHICLE, routes, prof, learner, s, drivetrain)
    events: dict[str, list[int]] = {"departure": [], "arrival": [], "gap": [], "path": []}
    running = False
    path_state = (False, False)
    for i, sample in enumerate(samples):
        c.predictions.extend(feed(eng, [sample]))
        if (eng.trip is not None) != running:
            running = not running
            events["departure" if running else "arrival"].append(i)
        if eng.cleaner.gap_s > 0.0:
            events["gap"].append(i)
        # (issue 12 point 8) diverted / rejoined, candidate routes told apart
        trip = eng.trip
        now = (False, False) if trip is None else (trip.diverted, bool(trip.candidates))
        if now != path_state and trip is not None:
            events["path"].append(i)
        path_state = now
    eng.finish()
    c.events = events
    c.store = store_bits(store)
    c.summaries = bits(eng.completed)
    c.final = snapshot_engine(eng)
    return c


CASES = [
    (10, True, False, True, "base"),  # 10 Hz, learning on
    (10, True, True, False, "base"),  # faults: NaN GPS and power, duplicates, a 60 s gap
    (1, True, False, True, "base"),  # 1 Hz
    (10, False, False, True, "base"),  # battery power alone
    (1, False, True, True, "base"),  # battery alone at 1 Hz with faults
    (10, True, False, True, "none"),  # learning from scratch: recorded trips, then updated
    (10, True, True, True, "base", "rls"),  # another estimator's (theta, P)
    # issue 12: each trip starts from the last one's estimates (the engine's recent state)
    (10, True, True, True, "base", "kalman", 0.9),
    (10, False, False, True, "base", "kalman", 0.0, True),  # battery alone, standstill split
    (1, False, True, True, "base", "kalman", 0.0, True),  # the split at 1 Hz with faults
    # issue 12 point 6: learned interval tables from the second trip of a route on (a
    # running trip's tables and recorded points travel in the snapshot)
    (10, True, True, True, "base", "kalman", 0.0, False, False, 1),
    # issue 12 point 8: path matching (route told apart from a decoy, a detour and back)
    (10, True, True, True, "base", "kalman", 0.0, False, True),
]
LEARNED_INTERVAL_CASE = CASES[-2]
PATH_CASE = CASES[-1]


def run_with_cuts(c: Case, cuts: list[int], embed: bool, compress: bool) -> None:
    """Run B: cut at each index, snapshot, restore into a new engine, go on; compare."""
    store = copy.deepcopy(c.base)
    prof, learner = engine_on(store, c)
    eng = VehicleEngine(VEHICLE, c.routes, prof, learner, c.settings, c.has_drivetrain)
    out: list[Any] = []
    at = 0
    for cut in cuts:
        out.extend(feed(eng, c.samples[at:cut]))
        at = cut
        data = snapshot_engine(eng, embed_profile=embed, compress=compress)
        info = snapshot_info(data)
        assert info.vehicle_id == VEHICLE and info.size_bytes == len(data)
        assert info.samples == eng.cleaner.counters.samples
        prof, learner = engine_on(store, c)  # a fresh cache over the same store state
        eng = restore_engine(data, c.routes, prof, learner, c.settings, c.has_drivetrain)
        # the restored engine's own snapshot is the same bytes
        assert snapshot_engine(eng, embed_profile=embed, compress=compress) == data
    out.extend(feed(eng, c.samples[at:]))
    eng.finish()
    assert len(out) == len(c.predictions)
    for i, (a, b) in enumerate(zip(c.predictions, out, strict=True)):
        assert bits(a) == bits(b), f"prediction {i} differs after cuts {cuts}"
    assert bits(eng.completed) == c.summaries
    assert store_bits(store) == c.store
    assert snapshot_engine(eng) == c.final


def cut_points(c: Case) -> st.SearchStrategy[list[int]]:
    n = len(c.samples)
    special = sorted({i for idx in c.events.values() for i in idx})
    near = st.tuples(st.sampled_from(special), st.integers(-2, 2)).map(
        lambda p: min(max(p[0] + p[1], 0), n)
    )
    one = st.one_of(st.integers(0, n), near)
    return st.lists(one, min_size=1, max_size=3).map(lambda xs: sorted(set(xs)))


@settings(max_examples=30, deadline=None)
@given(
    key=st.sampled_from(CASES),
    data=st.data(),
    embed=st.booleans(),
    compress=st.booleans(),
)
def test_restored_engine_goes_on_to_the_same_numbers(key, data, embed, compress):
    c = case(*key)
    cuts = data.draw(cut_points(c), label="cuts")
    run_with_cuts(c, cuts, embed, compress)


@pytest.mark.parametrize("key", CASES)
@pytest.mark.parametrize("event", ["departure", "arrival", "gap"])
def test_cut_exactly_at_each_event(key, event):
    c = case(*key)
    found = c.events[event]
    if event == "gap" and not key[2]:
        assert found == []  # no gap in clean data
        return
    assert found, f"the case has no {event}"
    # just before the event's sample, and just after it
    run_with_cuts(c, [found[0], found[0] + 1, found[-1] + 1], embed=False, compress=True)


def test_cases_cover_what_they_claim():
    c = case(10, True, False, True, "base")
    assert len(c.events["departure"]) == 5 and len(c.events["arrival"]) == 5
    assert c.events["gap"] == []
    assert case(10, True, True, False, "base").events["gap"]
    assert case(1, False, True, True, "base").events["gap"]
    scratch = case(10, True, False, True, "none")
    final = restore_engine(
        scratch.final,
        scratch.routes,
        RouteProfiles(MemoryStore()),
        None,
        scratch.settings,
        True,
    )
    profiles = [s.profile for s in final.completed]
    assert profiles[:4] == ["none"] * 4 and profiles[4] == "updated"
    battery = restore_engine(
        case(10, False, False, True, "base").final,
        c.routes,
        RouteProfiles(MemoryStore()),
        None,
        c.settings,
        False,
    )
    assert all("battery_only" in s.flags for s in battery.completed)
    # the learned-interval case uses learned tables after each route's first trip
    learned = case(*LEARNED_INTERVAL_CASE)
    checks = [p[PREDICTION_COLUMNS.index("checks")] for p in learned.predictions if p is not None]
    ok = [bool(c & ck.INTERVAL_OK) for c in checks]
    assert any(ok) and not all(ok)
    # issue 12 point 8: the path case holds a decoy told apart, a detour flagged and
    # rejoined, and a snapshot of a trip in either state
    p = case(*PATH_CASE)
    final = restore_engine(p.final, p.routes, RouteProfiles(MemoryStore()), None, p.settings)
    assert [t.route_id for t in final.completed] == ["T-A", "T-B", "T-A", "T-B", "T-A"]
    assert ["diverted" in t.flags for t in final.completed] == [False, False, True, False, False]
    assert len(p.events["path"]) >= 4  # candidates x 3 T-A trips, diverted, rejoined


def test_cut_exactly_at_each_path_event():
    c = case(*PATH_CASE)
    for i in c.events["path"]:
        run_with_cuts(c, [i, i + 1], embed=False, compress=False)


# ---------------------------------------------------------------------- mid-trip helpers
def mid_trip(key: tuple[Any, ...] = CASES[0]) -> tuple[Case, VehicleEngine, MemoryStore, int]:
    """Run B's engine stopped half-way through the first trip."""
    c = case(*key)
    cut = (c.events["departure"][0] + c.events["arrival"][0]) // 2
    store = copy.deepcopy(c.base)
    prof, learner = engine_on(store, c)
    eng = VehicleEngine(VEHICLE, c.routes, prof, learner, c.settings, c.has_drivetrain)
    feed(eng, c.samples[:cut])
    assert eng.trip is not None and eng.trip.lookup is not None
    return c, eng, store, cut


def test_components_round_trip():
    c, eng, _, _ = mid_trip()
    cleaner = SampleCleaner()
    cleaner.set_state(eng.cleaner.get_state())
    assert bits(cleaner.get_state()) == bits(eng.cleaner.get_state())
    assert cleaner.counters == eng.cleaner.counters
    detector = TripDetector(())
    state = eng.detector.get_state()
    route = c.routes.get(state["route"])
    detector.set_state(state, eng.detector.routes, route)
    assert bits(detector.get_state()) == bits(state)
    trip = eng.trip
    assert trip is not None
    restored = restore_engine(
        snapshot_engine(eng), c.routes, RouteProfiles(c.base), None, c.settings, True
    )
    assert restored.trip is not None and restored.trip is not trip
    assert bits(restored.trip.get_state()) == bits(trip.get_state())
    for name in ("rec_t", "rec_d", "rec_ed", "rec_ea"):
        assert getattr(restored.trip, name) == getattr(trip, name)
        assert len(getattr(trip, name)) > 10
    assert restored.trip.lookup is trip.lookup or profile_digest(
        restored.trip.lookup
    ) == profile_digest(trip.lookup)
    assert bits(restored.get_state()) == bits(eng.get_state())


def test_taking_snapshots_changes_nothing():
    # the old owner may checkpoint after every batch and go on: its numbers stay the same
    c = case(*CASES[1])
    store = copy.deepcopy(c.base)
    prof, learner = engine_on(store, c)
    eng = VehicleEngine(VEHICLE, c.routes, prof, learner, c.settings, c.has_drivetrain)
    out: list[Any] = []
    for at in range(0, len(c.samples), 997):
        snapshot_engine(eng)
        snapshot_engine(eng, embed_profile=True, compress=False)
        out.extend(feed(eng, c.samples[at : at + 997]))
    eng.finish()
    assert bits(out) == bits(c.predictions)
    assert store_bits(store) == c.store
    assert snapshot_engine(eng) == c.final


def test_idle_engine_round_trips():
    c = case(*CASES[0])
    eng = VehicleEngine(VEHICLE, c.routes, RouteProfiles(c.base), None, c.settings)
    data = eng.snapshot()
    back = VehicleEngine.restore(data, c.routes, RouteProfiles(c.base), None, c.settings)
    assert back.snapshot() == data
    assert back.trip is None and back.completed == []
    info = snapshot_info(data)
    assert math.isnan(info.time_s) and info.samples == 0 and info.trip_id == ""
    assert info.meta == {} and info.has_drivetrain
    # the caller's own data rides along (a checkpoint's stream position)
    meta = {"stream_seq": 12345, "boot": "b-1"}
    info = snapshot_info(snapshot_engine(back, meta=meta))
    assert info.meta == meta


def test_a_newer_profile_in_the_store_is_not_used_by_the_running_trip():
    c, eng, store, cut = mid_trip((10, True, False, False, "base"))
    trip = eng.trip
    assert trip is not None and trip.lookup is not None
    old = trip.lookup
    plain = snapshot_engine(eng)
    carried = snapshot_engine(eng, embed_profile=True)
    assert len(carried) > len(plain)
    # the store gets a newer base profile of the route (another worker rebuilt it)
    other = MemoryStore()
    build_profile(
        table_from_frame(make_day(VEHICLE, n_trips=3, seed=99, aux_w=12000.0)),
        c.routes,
        trip.route.id,
        other,
    )
    newer = other.load_profile(trip.route.id, "base")
    store.save_profile(newer)
    assert profile_digest(newer.lookup()) != profile_digest(old)
    with pytest.raises(SnapshotError, match="profile_source|embed_profile"):
        restore_engine(plain, c.routes, RouteProfiles(store), None, c.settings, True)
    end = c.events["arrival"][0] + 1

    def source(route_id: str, kind: str, digest: str):
        return (
            old
            if (route_id, kind, digest) == (trip.route.id, "base", profile_digest(old))
            else None
        )

    for data, kwargs in ((plain, {"profile_source": source}), (carried, {})):
        back = restore_engine(
            data, c.routes, RouteProfiles(store), None, c.settings, True, **kwargs
        )
        assert back.trip is not None
        assert profile_digest(back.trip.lookup) == profile_digest(old)
        out = feed(back, c.samples[cut:end])
        for a, b in zip(c.predictions[cut:end], out, strict=True):
            assert bits(a) == bits(b)
        assert bits(back.completed[-1]) == c.summaries[0]


@functools.cache
def mid() -> tuple[Case, VehicleEngine, MemoryStore, int]:
    """:func:`mid_trip` once per session (read only)."""
    return mid_trip()


# ---------------------------------------------------------------------- bad bytes
def test_bad_bytes_raise_a_clear_error():
    c, eng, _, _ = mid_trip()
    data = snapshot_engine(eng)

    def restore(b: bytes, **kw: Any) -> VehicleEngine:
        args = dict(routes=c.routes, settings=c.settings, has_drivetrain=True)
        args.update(kw)
        return restore_engine(b, profiles=RouteProfiles(c.base), learner=None, **args)

    with pytest.raises(SnapshotError, match="magic"):
        restore(b"not a snapshot at all")
    with pytest.raises(SnapshotError, match="bytes"):
        restore("text")  # type: ignore[arg-type]
    newer = bytearray(data)
    struct.pack_into("<H", newer, 4, FORMAT_VERSION + 1)
    with pytest.raises(SnapshotError, match=f"format version {FORMAT_VERSION + 1}"):
        restore(bytes(newer))
    with pytest.raises(SnapshotError, match="truncated"):
        restore(data[:-1])
    with pytest.raises(SnapshotError, match="other engine settings"):
        restore(data, settings=dataclasses.replace(c.settings, record_step_m=20.0))
    with pytest.raises(SnapshotError, match="has_drivetrain"):
        restore(data, has_drivetrain=False)
    with pytest.raises(SnapshotError, match="unknown route"):
        restore(data, routes=RouteSet(c.routes.routes[1:]))
    moved = route_set(length_m=3100.0)
    with pytest.raises(SnapshotError, match="differ"):
        restore(data, routes=moved)
    # a body that passes its CRC but is not a valid state (a foreign writer's bug)
    body = b"\x02\x00\x00\x00{}"

    forged = struct.pack("<4sHHII", b"BESN", FORMAT_VERSION, 0, len(body), zlib.crc32(body))
    with pytest.raises(SnapshotError, match="malformed|cannot be restored"):
        restore(forged + body)


@settings(max_examples=150, deadline=None)
@given(pos=st.integers(0, 10**9), xor=st.integers(1, 255), compress=st.booleans())
def test_any_corrupted_byte_is_refused(pos, xor, compress):
    c, eng, _, _ = mid()
    data = bytearray(snapshot_engine(eng, compress=compress))
    data[pos % len(data)] ^= xor
    with pytest.raises(SnapshotError):
        restore_engine(bytes(data), c.routes, RouteProfiles(c.base), None, c.settings, True)


@pytest.mark.parametrize("compress", [False, True])
def test_a_version_field_turned_into_4_is_refused(compress):
    """The CRC covers the body only: a version 5 snapshot whose version field reads 4 (one
    flipped bit, hypothesis found it above) must not restore with its bellow state dropped."""
    c, eng, _, _ = mid()
    data = bytearray(snapshot_engine(eng, compress=compress))
    assert struct.unpack_from("<H", data, 4)[0] == FORMAT_VERSION == 5
    struct.pack_into("<H", data, 4, 4)
    with pytest.raises(SnapshotError, match="version 4 with version 5's bellow state"):
        restore_engine(bytes(data), c.routes, RouteProfiles(c.base), None, c.settings, True)


@settings(max_examples=60, deadline=None)
@given(cut=st.integers(0, 10**9))
def test_any_truncation_is_refused(cut):
    c, eng, _, _ = mid()
    data = snapshot_engine(eng)
    with pytest.raises(SnapshotError):
        restore_engine(
            data[: cut % len(data)], c.routes, RouteProfiles(c.base), None, c.settings, True
        )


def reframe(header: dict[str, Any], arrays: bytes) -> bytes:
    """An uncompressed snapshot with this header (a valid frame and CRC)."""
    head = json.dumps(header).encode()
    body = struct.pack("<I", len(head)) + head + arrays
    return struct.pack("<4sHHII", b"BESN", FORMAT_VERSION, 0, len(body), zlib.crc32(body)) + body


junk = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.lists(st.integers(0, 3), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@settings(max_examples=150, deadline=None)
@given(data=st.data(), value=junk)
def test_a_forged_field_is_refused_or_restored_never_crashes(data, value):
    # bytes with a valid CRC but a field of the wrong type or range (a foreign writer's
    # bug): restoring raises SnapshotError or gives an engine, never another error
    c, eng, _, _ = mid()
    raw = snapshot_engine(eng, compress=False)
    (n_head,) = struct.unpack_from("<I", raw, 16)
    header = json.loads(raw[20 : 20 + n_head])
    arrays = raw[20 + n_head :]
    part = data.draw(st.sampled_from(["engine", "cleaner", "detector", "trip"]), label="part")
    key = data.draw(st.sampled_from(sorted(header[part])), label="key")
    header[part][key] = value
    try:
        restore_engine(
            reframe(header, arrays), c.routes, RouteProfiles(c.base), None, c.settings, True
        )
    except SnapshotError:
        pass


@pytest.mark.parametrize(
    ("part", "key", "value"),
    [
        ("trip", "n", math.inf),
        ("cleaner", "n_dt", math.nan),
        ("detector", "state", 7),
        ("detector", "route", "no-such-route"),
        ("trip", "flags", 3),
        ("engine", "anchor", [1.0]),
        ("cleaner", "counters", {"accepted": 1}),
    ],
)
def test_forged_fields_that_must_be_refused(part, key, value):
    c, eng, _, _ = mid()
    raw = snapshot_engine(eng, compress=False)
    (n_head,) = struct.unpack_from("<I", raw, 16)
    header = json.loads(raw[20 : 20 + n_head])
    header[part][key] = value
    with pytest.raises(SnapshotError):
        restore_engine(
            reframe(header, raw[20 + n_head :]),
            c.routes,
            RouteProfiles(c.base),
            None,
            c.settings,
            True,
        )


def test_split_cases_exercise_the_split():
    # the standstill split's state (issue 8) moves: the aux gain learns at standstills
    for key in [k for k in CASES if len(k) > 7 and k[7]]:
        c = case(*key)
        gains = [p.aux_gain for p in c.predictions if p is not None]
        assert gains and any(g != 1.0 for g in gains), key

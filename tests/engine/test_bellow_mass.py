"""The load at departure from the bellows in the engine (issue 12 point 2, MR-7).

Synthetic days (tests/synth.py) with a known mass per trip, and bellow pressures made from
it as the simulator's air suspension does (busenergy.sim.people.bellow_pressures_kpa: on
each axle p = (axle load - unsprung) g / (bellows * area), plus 2 kPa noise): the layover
before a trip already carries the trip's load, so the departure window sees it.
"""

from __future__ import annotations

import copy
import math
import struct
from typing import Any

import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.engine import bellows as eb
from busenergy.engine.fleet import iter_samples
from busenergy.engine.learning import Learner, RouteProfiles
from busenergy.engine.snapshot import restore_engine, snapshot_engine
from busenergy.engine.vehicle import VehicleEngine
from busenergy.estimators.bellows import BellowCalibration, TripPressure
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set

ROUTES = route_set()
N_TRIPS = 24
#: axle shares of the mass, bellows per axle, bellow area [1], [1], [m^2]
SHARES, BELLOWS, AREA = (0.3, 0.4, 0.3), (2, 4, 4), 0.06


def masses(seed: int = 5) -> tuple[float, ...]:
    rng = np.random.default_rng(seed)
    return tuple(float(m) for m in rng.uniform(19500.0, 25000.0, N_TRIPS))


def with_bellows(frame: pd.DataFrame, rear_offset_kpa: Any = 0.0, seed: int = 3) -> pd.DataFrame:
    """The frame with bellow columns from each row's trip mass (the layover before a trip
    carries its load); ``rear_offset_kpa`` per trip index is added to the rear sensor."""
    truth = frame.attrs["truth"]
    ends = np.array([t["end_time"] for t in truth])
    k = np.minimum(np.searchsorted(ends, frame["time"].to_numpy(), side="left"), len(truth) - 1)
    m = np.array([t["mass_kg"] for t in truth])[k]
    rng = np.random.default_rng(seed)
    cols = {}
    for name, share, nb in zip(("front", "rear", "middle"), SHARES, BELLOWS, strict=True):
        p = (share * m - 800.0) * 9.81 / (nb * AREA) / 1000.0
        cols[f"bellow_{name}"] = p + rng.normal(0.0, 2.0, len(m))
    off = np.broadcast_to(np.asarray(rear_offset_kpa, dtype=float), (len(truth),))[k]
    cols["bellow_rear"] = cols["bellow_rear"] + off
    out = frame.assign(**cols)
    out.attrs["truth"] = truth
    return out


@pytest.fixture(scope="module")
def base_store() -> MemoryStore:
    store = MemoryStore()
    day = make_day(n_trips=4, seed=2, mass_kg=(21000.0, 22000.0))
    for rid in ("T-A", "T-B"):
        build_profile(table_from_frame(day), ROUTES, rid, store)
    return store


@pytest.fixture(scope="module")
def day() -> pd.DataFrame:
    return make_day(n_trips=N_TRIPS, seed=7, mass_kg=masses())


def run(frame: pd.DataFrame, store: MemoryStore, **settings: Any) -> tuple[Any, MemoryStore]:
    st = copy.deepcopy(store)
    res = replay(table_from_frame(frame), ROUTES, st, EngineSettings(**settings))
    return res, st


def first_masses(res: Any) -> pd.Series:
    return res.predictions.groupby("trip", sort=False)["mass_kg"].first()


def test_calibration_is_learned_and_the_pre_trip_mass_follows_the_load(base_store, day):
    frame = with_bellows(day)
    on, st = run(frame, base_store, bellow_mass=True)
    off, _ = run(frame, base_store, bellow_mass=False)
    state = eb.BellowState.from_json(st.bellow_states["bus1"], eb.params_for(8, 200))
    cal = state.calibration
    assert cal.usable and cal.n_trips >= 20 and state.axles == 7
    # the slope: the sum over axles rises by sum(share * g / (n * area)) / 1000 kPa per kg
    k = sum(s * 9.81 / (n * AREA) / 1000.0 for s, n in zip(SHARES, BELLOWS, strict=True))
    assert cal.slope_kg_per_kpa == pytest.approx(1.0 / k, rel=0.25)
    true = np.array(masses())
    trips = on.trips["trip"].tolist()
    assert len(trips) == N_TRIPS
    late = slice(12, N_TRIPS)  # the calibration is in use from the 9th trip on
    m_on = first_masses(on).reindex(trips).to_numpy()[late]
    m_off = first_masses(off).reindex(off.trips["trip"].tolist()).to_numpy()[late]
    # with the bellows the mass at departure follows the load; without, it cannot
    r_on = np.corrcoef(m_on, true[late])[0, 1]
    r_off = np.corrcoef(m_off, true[late])[0, 1]
    assert r_on > 0.9 and r_on > r_off + 0.3

    # and the pre-trip forecast (the trip's first projection) is better for it
    def pre_err(res: Any) -> float:
        first = res.predictions.groupby("trip", sort=False)["projected_kwh"].first()
        t = res.trips.set_index("trip")
        e = (first - t["measured_kwh"]).abs() / t["measured_kwh"]
        return float(e.reindex(res.trips["trip"]).to_numpy()[late].mean())

    assert pre_err(on) < 0.6 * pre_err(off)
    # before the calibration has its trips the start is the prior's, bit for bit
    early_on = first_masses(on).reindex(trips).to_numpy()[:8]
    early_off = first_masses(off).reindex(off.trips["trip"].tolist()).to_numpy()[:8]
    assert early_on.tobytes() == early_off.tobytes()


def test_without_bellow_columns_everything_is_as_before(base_store, day):
    off, st_off = run(day, base_store, bellow_mass=False)
    on, st_on = run(day, base_store, bellow_mass=True)
    pd.testing.assert_frame_equal(on.predictions, off.predictions, check_exact=True)
    pd.testing.assert_frame_equal(on.trips, off.trips, check_exact=True)
    assert st_on.bellow_states == {} and not on.trips["flags"].str.contains("bellow").any()


def test_a_drifting_sensor_is_found_ignored_and_flagged(base_store, day):
    # from the 13th trip on the rear sensor reads 150 kPa high, then more and more (the
    # sum's 150 kPa read as about 2.8 t: beyond 2.5 residual spreads of these synthetic
    # trips' final mass estimates, which scatter by 1-2 t; a smaller drift is not told
    # from that scatter)
    offset = np.where(np.arange(N_TRIPS) >= 12, 150.0 + 10.0 * np.arange(N_TRIPS), 0.0)
    on, st = run(with_bellows(day, offset), base_store, bellow_mass=True)
    flags = on.trips["flags"].fillna("").str.split(";")
    drift = flags.map(lambda f: eb.DRIFT in f).to_numpy()
    assert drift.any() and not drift[:12].any()
    state = eb.BellowState.from_json(st.bellow_states["bus1"], eb.params_for(8, 200))
    assert state.calibration.resets >= 1


def test_a_dead_axle_is_flagged_and_not_learned(base_store, day):
    frame = with_bellows(day)
    frame.loc[frame["time"] > day.attrs["truth"][15]["end_time"], "bellow_rear"] = np.nan
    on, st = run(frame, base_store, bellow_mass=True)
    flags = on.trips["flags"].fillna("").str.split(";").tolist()
    assert all(eb.UNUSABLE in f for f in flags[16:])
    assert not any(eb.UNUSABLE in f for f in flags[:16])
    state = eb.BellowState.from_json(st.bellow_states["bus1"], eb.params_for(8, 200))
    assert state.calibration.n_trips <= 16


def test_departure_mass_ignores_an_unusable_or_relearning_calibration():
    params = eb.params_for(8, 200)
    p = tuple(float(x) for x in np.linspace(900.0, 1100.0, 10))
    m = tuple(19000.0 + 20.0 * (x - 900.0) for x in p)
    from busenergy.estimators.bellows import calibrate

    good = eb.BellowState(calibrate(p, m, params), 7)
    tp = TripPressure(1000.0)
    mass, z, flag = eb.departure_mass(good, tp, 7, 20000.0, params)
    # by hand: z = 21000, r = 100^2 (floored residual spread), prior sd = 1.4826 * MAD
    sd0 = 1.4826 * float(np.median(np.abs(np.array(m) - np.median(m))))
    k = sd0**2 / (sd0**2 + 100.0**2)
    assert z == pytest.approx(21000.0) and flag == ""
    assert mass == pytest.approx(20000.0 + k * 1000.0)
    relearning = eb.BellowState(BellowCalibration(p[:4], m[:4], resets=1), 7, relearning=True)
    assert eb.departure_mass(relearning, tp, 7, 20000.0, params) == (
        20000.0,
        pytest.approx(math.nan, nan_ok=True),
        eb.DRIFT,
    )
    # another set of axles than the calibration's (a dead sensor): unusable
    assert eb.departure_mass(good, tp, 3, 20000.0, params)[::2] == (20000.0, eb.UNUSABLE)
    # never had bellows: no flag
    assert eb.departure_mass(eb.BellowState(), TripPressure(math.nan, ("no_bellows",)), 0,
                             20000.0, params)[::2] == (20000.0, "")  # fmt: skip
    again = eb.BellowState.from_json(good.to_json(), params)
    assert again.calibration.slope_kg_per_kpa == good.calibration.slope_kg_per_kpa


def _bits(x: Any) -> Any:
    if isinstance(x, float):
        return "nan" if x != x else struct.pack("<d", x)
    if isinstance(x, tuple | list):
        return tuple(_bits(v) for v in x)
    return x


def test_snapshot_round_trip_with_the_bellows(base_store, day):
    settings = EngineSettings(bellow_mass=True)
    samples = list(iter_samples(table_from_frame(with_bellows(day)), ambient=True, bellows=True))

    def engine(store: MemoryStore) -> VehicleEngine:
        prof = RouteProfiles(store)
        return VehicleEngine("bus1", ROUTES, prof, Learner(store, prof), settings)

    def feed(eng: VehicleEngine, rows: list[tuple[Any, ...]]) -> list[Any]:
        return [eng.step(*r[2:12], r[1], *r[12:]) for r in rows]

    st_a = copy.deepcopy(base_store)
    a = engine(st_a)
    out_a = feed(a, samples)
    # B stops in the 15th trip's layover (calibration usable, window half full) and in
    # the 16th trip, each time restored into a new engine
    truth = day.attrs["truth"]
    t_cut = [truth[14]["start_time"] - 10.0, truth[15]["start_time"] + 60.0]
    cuts = [int(np.searchsorted([r[2] for r in samples], t)) for t in t_cut]
    st_b = copy.deepcopy(base_store)
    b = engine(st_b)
    out_b = feed(b, samples[: cuts[0]])
    for lo, hi in ((cuts[0], cuts[1]), (cuts[1], len(samples))):
        data = snapshot_engine(b)
        prof = RouteProfiles(st_b)
        b = restore_engine(data, ROUTES, prof, Learner(st_b, prof), settings)
        out_b += feed(b, samples[lo:hi])
    assert _bits([tuple(p) if p is not None else None for p in out_a]) == _bits(
        [tuple(p) if p is not None else None for p in out_b]
    )
    assert st_a.bellow_states == st_b.bellow_states and st_a.bellow_states
    assert a.bellows is not None and a.bellows.calibration.usable


def test_a_version_4_snapshot_is_still_read(base_store, day):
    """A snapshot of the format before the bellows (version 4: no ``bellows``,
    ``bellow_window`` or trip ``bellow``; the settings digest of the default settings) is
    restored and goes on to the same numbers."""
    import json
    import zlib

    from busenergy.engine.snapshot import settings_digest

    settings = EngineSettings()
    samples = list(iter_samples(table_from_frame(day), ambient=True))
    cut = len(samples) // 3

    def fresh(store: MemoryStore) -> VehicleEngine:
        prof = RouteProfiles(store)
        return VehicleEngine("bus1", ROUTES, prof, Learner(store, prof), settings)

    def feed(eng: VehicleEngine, rows: list[tuple[Any, ...]]) -> list[Any]:
        return [eng.step(*r[2:12], r[1], r[12]) for r in rows]

    st_a = copy.deepcopy(base_store)
    a = fresh(st_a)
    out_a = feed(a, samples)
    st_b = copy.deepcopy(base_store)
    b = fresh(st_b)
    out_b = feed(b, samples[:cut])
    assert b.trip is not None  # mid-trip
    data = snapshot_engine(b, compress=False)
    (n_head,) = struct.unpack_from("<I", data, 16)
    header = json.loads(data[20 : 20 + n_head])
    arrays = data[20 + n_head :]
    del header["engine"]["bellows"], header["engine"]["bellow_window"]
    del header["trip"]["bellow"]
    header.pop("format_version", None)
    assert header["settings"] == settings_digest(settings)
    head = json.dumps(header).encode()
    body = struct.pack("<I", len(head)) + head + arrays
    old = struct.pack("<4sHHII", b"BESN", 4, 0, len(body), zlib.crc32(body)) + body
    prof = RouteProfiles(st_b)
    b = restore_engine(old, ROUTES, prof, Learner(st_b, prof), settings)
    out_b += feed(b, samples[cut:])
    assert _bits([tuple(p) if p is not None else None for p in out_a]) == _bits(
        [tuple(p) if p is not None else None for p in out_b]
    )


def test_the_batch_path_falls_back_to_the_per_sample_engine_with_the_bellows():
    from busenergy.engine.batch.fleet import unsupported

    assert unsupported(EngineSettings()) is None
    assert "bellow_mass" in (unsupported(EngineSettings(bellow_mass=True)) or "")

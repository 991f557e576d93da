"""The batch kernel gives the per-sample engine's numbers (issue 7 point 6).

Every case runs the same telemetry through :class:`busenergy.engine.fleet.Fleet` (the
per-sample engine, time-ordered) and :class:`busenergy.engine.batch.BatchFleet` (the
compiled kernel) on copies of one store, and compares: the same trips (all fields), the
same prediction rows (floats to rel/abs 1e-9, text and check bits exactly), the same
counters, and the same store afterwards (stored trips, updated profiles). Simulated days
are small (a 3 km route pair, two buses, four trips each) so the suite stays fast.
"""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.engine import checks as ck
from busenergy.engine.batch import BatchFleet, unsupported
from busenergy.engine.batch.fleet import HONOURED_SETTINGS
from busenergy.engine.fleet import Fleet
from busenergy.evaluate.rates import change_rate
from busenergy.records import PREDICTION_COLUMNS, Prediction
from busenergy.routes import RouteSet
from busenergy.sim import FleetConfig, simulate_fleet, synthetic_route_pair
from busenergy.sim.cli import parse_faults, routes_for_geometries
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import TelemetryTable, table_from_frame

TOL = 1e-9
BAD_FAULTS = "high_rate,duplicates,gaps,nan_current,diversion"


def _simulate(tmp: Path, faults: str = "", seed: int = 11, buses: int = 2) -> tuple:
    pair = synthetic_route_pair("K", length_m=3000.0, seed=3)
    cfg = FleetConfig(
        routes=pair,
        n_buses=buses,
        trips_per_bus_day=4,
        seed=seed,
        faults=parse_faults(faults),
    )
    tel = simulate_fleet(cfg).telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    routes = RouteSet(tuple(routes_for_geometries(pair, tmp / "routes.toml", 19000.0, "18m")))
    return tel, routes


def _base_store(table: TelemetryTable, routes: RouteSet, route_ids=None) -> MemoryStore:
    store = MemoryStore()
    for rid in route_ids if route_ids is not None else routes.ids:
        build_profile(table, routes, rid, store)
    return store


@pytest.fixture(scope="module")
def clean_day(tmp_path_factory):
    return _simulate(tmp_path_factory.mktemp("clean"))


@pytest.fixture(scope="module")
def clean_store(clean_day):
    tel, routes = clean_day
    return _base_store(_table(tel), routes)


@pytest.fixture(scope="module")
def bad_day(tmp_path_factory):
    tel, routes = _simulate(tmp_path_factory.mktemp("bad"), BAD_FAULTS, seed=5)
    rng = np.random.default_rng(2)
    tel = tel.copy()
    n = len(tel)
    # NaN GPS runs, NaN headings, a stretch with an unknown scheduled route, odometer NaN
    for start in rng.integers(0, n - 200, 6):
        tel.loc[tel.index[start : start + 150], ["lat", "lon"]] = np.nan
    tel.loc[tel.index[rng.integers(0, n, 300)], "heading"] = np.nan
    tel.loc[tel.index[rng.integers(0, n, 300)], "distance"] = np.nan
    tel.loc[tel.index[rng.integers(0, n, 200)], "speed"] = np.nan
    tel.loc[tel.index[rng.integers(0, n, 200)], "drive_current"] = np.nan
    # infinite values (a division by zero upstream): held or skipped like NaN
    for col, bad in (
        ("distance", np.inf),
        ("speed", np.inf),
        ("lat", -np.inf),
        ("heading", np.inf),
        ("battery_current", np.inf),
        ("drive_current", -np.inf),
    ):
        tel.loc[tel.index[rng.integers(0, n, 40)], col] = bad
    third = n // 3
    tel.loc[tel.index[third : third + 4000], "route_id"] = "X-99"
    tel.loc[tel.index[2 * third : 2 * third + 3000], "route_id"] = ""
    # a clock that jumps forward by 20 min for one bus (a time jump mid-day)
    bus = tel["vehicle_id"].iloc[0]
    late = (tel["vehicle_id"] == bus) & (tel["time"] > tel["time"].quantile(0.6))
    tel.loc[late, "time"] += 1200.0
    return tel, routes, _base_store(_table(tel), routes)


def _table(frame: pd.DataFrame) -> TelemetryTable:
    return table_from_frame(frame)


def _chunks(table: TelemetryTable, n: int) -> list[TelemetryTable]:
    frame = table.frame
    cuts = np.linspace(0, len(frame), n + 1).astype(int)
    return [
        TelemetryTable(
            frame.iloc[a:b].reset_index(drop=True), table.present, table.report
        )
        for a, b in zip(cuts[:-1], cuts[1:], strict=True)
    ]


def _run_both(
    table: TelemetryTable,
    routes: RouteSet,
    store: MemoryStore | None,
    settings: EngineSettings,
    chunks: int = 1,
    window_rows: int | None = None,
):
    s1, s2 = copy.deepcopy(store), copy.deepcopy(store)
    sample = Fleet(routes, s1, settings, table.has_drivetrain)
    rows: list[Prediction] = []
    sample.feed(table, on_batch=rows.extend)
    sample.finish()
    batch = BatchFleet(routes, s2, settings, table.has_drivetrain)
    batches: list[pa.RecordBatch] = []
    for part in _chunks(table, chunks) if chunks > 1 else [table]:
        if window_rows is None:
            batch.feed(part, on_batch=batches.append)
        else:
            batch.feed(part, on_batch=batches.append, window_rows=window_rows)
    batch.finish()
    p1 = pd.DataFrame(rows, columns=list(PREDICTION_COLUMNS))
    p2 = (
        pa.Table.from_batches(batches).to_pandas()
        if batches
        else pd.DataFrame([], columns=list(PREDICTION_COLUMNS))
    )
    return (sample, p1, s1), (batch, p2, s2)


def _same_value(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return math.isclose(a, b, rel_tol=TOL, abs_tol=TOL)
    return a == b


def _assert_trips_equal(t1, t2) -> None:
    assert len(t1) == len(t2)
    for a, b in zip(t1, t2, strict=True):
        da, db = a.to_dict(), b.to_dict()
        bad = {k: (da[k], db[k]) for k in da if not _same_value(da[k], db[k])}
        assert not bad, f"trip {da['trip']}: {bad}"


def _assert_predictions_equal(p1: pd.DataFrame, p2: pd.DataFrame) -> None:
    assert len(p1) == len(p2)
    for col in PREDICTION_COLUMNS:
        x, y = p1[col].to_numpy(), p2[col].to_numpy()
        if col == "checks":
            assert (x == y).all(), col
        elif col in ("vehicle_id", "route_id", "trip"):
            assert (x.astype(str) == y.astype(str)).all(), col
        else:
            x, y = x.astype(float), y.astype(float)
            np.testing.assert_allclose(y, x, rtol=TOL, atol=TOL, equal_nan=True, err_msg=col)


def _assert_same(table, routes, store, settings, chunks=1, window_rows=None):
    (f1, p1, s1), (f2, p2, s2) = _run_both(table, routes, store, settings, chunks, window_rows)
    t1, t2 = f1.drain_trips(), f2.drain_trips()
    assert t1, "the case has no trips: it tests nothing"
    _assert_trips_equal(t1, t2)
    _assert_predictions_equal(p1, p2)
    assert f1.counters() == f2.counters()
    assert f1.profiles.problems == f2.profiles.problems
    if s1 is not None:
        _assert_trips_equal(s1.trips, s2.trips)
        assert sorted(s1.profiles) == sorted(s2.profiles)
        for key, prof in s1.profiles.items():
            other = s2.profiles[key]
            assert prof.trip_count == other.trip_count
            np.testing.assert_allclose(other.rci_m_s2, prof.rci_m_s2, rtol=TOL, atol=TOL)
        # (issue 12 point 6) the learned intervals: same windows, levels and tables
        assert s1.interval_states == s2.interval_states
    return t1, p1, f1.counters()


def test_import_does_not_load_numba():
    code = (
        "import sys, busenergy.engine, busenergy.engine.batch, busenergy.engine.replay, "
        "busenergy.cli; print('numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_warm_up_in_background_loads_the_c_kernel_not_numba():
    # the kernel is C (engine/batch/_ckernel.c): the warm-up imports it, never numba
    code = (
        "import sys\n"
        "from busenergy.engine.batch import warm_up_in_background\n"
        "t = warm_up_in_background()\n"
        "assert warm_up_in_background() is t\n"
        "t.join()\n"
        "from busenergy.engine.batch import _kernel\n"
        "print('numba' in sys.modules, 'busenergy.engine.batch._ckernel' in sys.modules,"
        " _kernel.COMPILED)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True", "True"]


def test_c_layout_is_the_references():
    # _ckernel.c and _kernel.py index the same state arrays the same way
    from busenergy.engine.batch import _ckernel, _kernel

    layout = _ckernel.layout()
    assert layout == {name: getattr(_kernel, name) for name in layout}


def test_c_kernel_refuses_wrong_arrays(clean_day, clean_store):
    # a wrong array is a TypeError naming the argument (never a crash or a silent misread)
    from busenergy.engine.batch import _ckernel, _kernel

    fs, st, cur, hits, dts = _kernel.new_state(2, True)
    args = [fs, st, np.zeros(_kernel.PF_SIZE), np.zeros(_kernel.PI_SIZE, dtype=np.int64)]
    args += [np.zeros((2, _kernel.R_SIZE)), np.zeros((2, 2), dtype=np.int64)]
    args += [np.zeros((1, 2), dtype=np.int64), np.zeros(1, dtype=np.int64), cur, hits, dts]
    args += [np.zeros(3) for _ in range(10)]
    args += [np.zeros(3, dtype=np.int64), np.arange(3, dtype=np.int64), 3]
    args += [np.zeros(2) for _ in range(4)] + [np.zeros(8, dtype=np.float32) for _ in range(4)]
    args += [np.zeros((len(_kernel.OUT_COLUMNS), 3)), np.zeros((3, 3), dtype=np.int64), 0]
    assert _ckernel.run(*args) == _kernel.RET_DONE
    wrong = list(args)
    wrong[11] = np.zeros(3, dtype=np.float32)  # t as float32
    with pytest.raises(TypeError, match="t must be a 1D float64"):
        _ckernel.run(*wrong)
    wrong = list(args)
    wrong[2] = np.zeros(_kernel.PF_SIZE)[::2]  # pf strided
    with pytest.raises(TypeError, match="pf must be a C-contiguous"):
        _ckernel.run(*wrong)
    wrong = list(args)
    wrong[21] = np.full(3, 5, dtype=np.int64)  # a route code without candidates
    st[_kernel.S_NEXT] = 0
    with pytest.raises(ValueError, match="route code"):
        _ckernel.run(*wrong)


@pytest.mark.parametrize(
    "case",
    ["kalman", "rls_battery_only_split", "nlms_interval_source"],
)
def test_c_kernel_equals_its_python_reference(bad_day, monkeypatch, case):
    # the C loop and _kernel.py's Python loop give the same bits on a day with faults
    from busenergy.engine.batch import _kernel
    from busenergy.engine.batch import fleet as batch_fleet

    tel, routes, store = bad_day
    settings = EngineSettings()
    if case == "rls_battery_only_split":
        tel = tel.drop(columns=["drive_voltage", "drive_current"])
        store = _base_store(_table(tel), routes)
        settings = EngineSettings(estimator="rls", battery_only_split=True)
    elif case == "nlms_interval_source":
        settings = replace(INTERVAL_SETTINGS, estimator="nlms", projection="source")
    table = _table(tel)
    frames = []
    for run in (_kernel.kernel_run, _kernel.run):
        monkeypatch.setattr(batch_fleet, "kernel_run", run)
        batch = BatchFleet(routes, copy.deepcopy(store), settings, table.has_drivetrain)
        batches: list[pa.RecordBatch] = []
        batch.feed(table, on_batch=batches.append)
        batch.finish()
        frames.append((pa.Table.from_batches(batches).to_pandas(), batch.drain_trips()))
    (p_c, t_c), (p_py, t_py) = frames
    assert t_c and len(p_c) > 1000, "the case has no trips: it tests nothing"
    pd.testing.assert_frame_equal(p_c, p_py, check_exact=True)
    assert _trips_same_nan(t_c, t_py)


def _trips_same_nan(t1, t2) -> bool:
    """Trip summaries equal bit for bit, NaN equal to NaN."""
    for a, b in zip(t1, t2, strict=True):
        for key, va in a.to_dict().items():
            vb = b.to_dict()[key]
            if isinstance(va, float) and math.isnan(va):
                if not (isinstance(vb, float) and math.isnan(vb)):
                    return False
            elif va != vb:
                return False
    return len(t1) == len(t2)


def test_every_setting_is_supported():
    for est in ("kalman", "rls", "nlms", "lms"):
        assert unsupported(EngineSettings(estimator=est)) is None
    # every field is honoured by name; a new one (here a made-up subclass) is named
    assert set(EngineSettings.__dataclass_fields__) == HONOURED_SETTINGS

    @dataclass(frozen=True)
    class Later(EngineSettings):
        new_knob_share: float = 0.0

    why = unsupported(Later())
    assert why is not None and "new_knob_share" in why


def test_10hz_two_buses_learning_on(clean_day, clean_store):
    tel, routes = clean_day
    table = _table(tel)
    trips, pred, _ = _assert_same(table, routes, clean_store, EngineSettings())
    assert {t.status for t in trips} == {"complete"}
    assert any("profile_updated" in t.flags for t in trips)  # learning changed profiles
    assert len(pred) > 10_000


def test_chunked_input_equals_whole(clean_day, clean_store):
    tel, routes = clean_day
    table = _table(tel)
    # five chunk tables and windows of 7,777 rows: pauses land inside trips and events
    _assert_same(table, routes, clean_store, EngineSettings(), chunks=5, window_rows=7_777)


def test_replaced_profiles_are_let_go(clean_day, clean_store):
    """A learning replay makes a new profile every second trip; the kernel holds the tables
    of each route's active profile only (issue 7 point 7: it kept one per profile ever
    used, so a replay's memory grew with its trips)."""
    tel, routes = clean_day
    table = _table(tel)
    fleet = BatchFleet(routes, copy.deepcopy(clean_store), EngineSettings(), True)
    fleet.feed(table, on_batch=lambda batch: None)
    fleet.finish()
    assert fleet.learner is not None and fleet.learner.updates >= 2 * len(routes.ids)
    assert 0 < len(fleet._tables) <= len(routes.ids)


@pytest.mark.parametrize(
    ("power_sampling", "settings"),
    [
        ("instant", EngineSettings()),
        ("interval_mean", EngineSettings(power_sampling="interval_mean")),
    ],
)
def test_1hz(clean_day, power_sampling, settings):
    tel, routes = clean_day
    thin = change_rate(tel, 1.0, irregular=True, seed=3, power_sampling=power_sampling)
    table = _table(thin)
    store = _base_store(table, routes)
    _assert_same(table, routes, store, settings, chunks=3)


@pytest.mark.parametrize(
    "settings",
    [
        EngineSettings(),
        # the ramps apply with drive-train data only; floor 0 is SYSTEM.md 7's error
        EngineSettings(reliability_floor_share=0.0, mass_ramp_to_share=0.5),
    ],
    ids=["default", "floor0-ramp-ignored"],
)
def test_battery_only(tmp_path, settings):
    tel, routes = _simulate(tmp_path, "no_drivetrain", seed=8)
    table = _table(tel)
    assert not table.has_drivetrain
    store = _base_store(table, routes)
    trips, _, _ = _assert_same(table, routes, store, settings)
    assert all("battery_only" in t.flags for t in trips)


@pytest.mark.parametrize("faults", ["no_drivetrain", "no_drivetrain,gaps,nan_current,high_rate"])
def test_battery_only_split(tmp_path, faults):
    # the standstill split (issue 8): recorder, aux filter from standstills, bounded
    # aux correction; base profiles built with the split carry an aux part
    settings = EngineSettings(battery_only_split=True)
    tel, routes = _simulate(tmp_path, faults, seed=8)
    table = _table(tel)
    store = MemoryStore()
    for rid in routes.ids:
        build_profile(table, routes, rid, store, settings=settings)
    assert all(p.aux_power_w.max() > 0.0 for p in store.profiles.values())
    trips, preds, _ = _assert_same(table, routes, store, settings)
    assert all("battery_only" in t.flags for t in trips)
    gains = preds["aux_gain"].to_numpy()
    assert np.any(gains != 1.0), "the aux gain never learned: the split is not exercised"


@pytest.mark.parametrize(
    "settings",
    [
        EngineSettings(),
        EngineSettings(learning=False, estimator="rls", projection="source"),
        EngineSettings(estimator="nlms", mass_half_share=0.4, aux_half_share=0.5),
        EngineSettings(estimator="lms", record_step_m=0.0, record_every_s=0.0),
        EngineSettings(max_gap_s=10.0, gap_s=0.5, update_history_trips=0),
    ],
    ids=["default", "rls-source-nolearn", "nlms-halfshares", "lms-record-all", "short-gaps"],
)
def test_bad_input(bad_day, settings):
    tel, routes, store = bad_day
    table = _table(tel)
    _, _, c = _assert_same(table, routes, store, settings, chunks=2)
    for name in ("gps_held", "heading_held", "distance_integrated", "gaps", "high_rate"):
        assert c[name] > 0, name  # the case exercises these repairs
    assert c["unknown_route_switches"] > 0


NO_RAMPS = {
    "mass_ramp_from_share": 0.0,
    "mass_ramp_to_share": 0.0,
    "aux_ramp_from_share": 0.0,
    "aux_ramp_to_share": 0.0,
}
#: issue 8's settings: the reliability's floor share 0 / 0.3 / 1 and the evidence ramps
#: on (default), off, as steps, and combined with the half-share weights
ISSUE8_SETTINGS = {
    "floor0-noramps": EngineSettings(reliability_floor_share=0.0, **NO_RAMPS),  # type: ignore[arg-type]
    "floor0.3-ramps": EngineSettings(reliability_floor_share=0.3),
    "floor1-noramps": EngineSettings(reliability_floor_share=1.0, **NO_RAMPS),  # type: ignore[arg-type]
    "floor1-late-ramps": EngineSettings(
        mass_ramp_from_share=0.2,
        mass_ramp_to_share=0.6,
        aux_ramp_from_share=0.0,
        aux_ramp_to_share=0.5,
    ),
    "floor0.3-steps-halves": EngineSettings(
        reliability_floor_share=0.3,
        mass_ramp_from_share=0.3,
        mass_ramp_to_share=0.3,
        aux_ramp_from_share=0.0,
        aux_ramp_to_share=0.3,
        mass_half_share=0.3,
        aux_half_share=0.4,
        estimator="rls",
    ),
}


@pytest.mark.parametrize("name", list(ISSUE8_SETTINGS))
def test_issue8_settings(bad_day, name):
    tel, routes, store = bad_day
    table = _table(tel)
    _, _, c = _assert_same(table, routes, store, ISSUE8_SETTINGS[name], chunks=2)
    assert c["gaps"] > 0  # bridged energy enters the reliability's error


def _batch_predictions(table, routes, store, settings) -> pd.DataFrame:
    fleet = BatchFleet(routes, copy.deepcopy(store), settings, table.has_drivetrain)
    batches: list[pa.RecordBatch] = []
    fleet.feed(table, on_batch=batches.append)
    fleet.finish()
    return pa.Table.from_batches(batches).to_pandas()


def test_issue8_settings_change_the_kernel_output(clean_day, clean_store):
    # each of the new settings reaches the kernel: the variants above test something
    tel, routes = clean_day
    table = _table(tel)
    base = EngineSettings(learning=False)
    p0 = _batch_predictions(table, routes, clean_store, base)
    for change, column in (
        ({"reliability_floor_share": 0.0}, "reliability"),
        ({"reliability_floor_share": 0.3}, "reliability"),
        # the mass filter waits for mass_update_after_m: a later ramp than the default
        ({"mass_ramp_to_share": 0.6, "mass_ramp_from_share": 0.2}, "remainder_kwh"),
        ({"mass_ramp_to_share": 0.3, "mass_ramp_from_share": 0.3}, "remainder_kwh"),
        ({"aux_ramp_to_share": 0.0, "aux_ramp_from_share": 0.0}, "remainder_kwh"),
    ):
        p1 = _batch_predictions(table, routes, clean_store, replace(base, **change))
        assert len(p1) == len(p0)
        assert not np.allclose(p1[column], p0[column], rtol=TOL, atol=TOL), change


def test_unsorted_input_and_bad_times(bad_day):
    # a table that bypassed the readers' sorting: times going back, NaN times, duplicates
    tel, routes, store = bad_day
    frame = _table(tel).frame.copy()
    rng = np.random.default_rng(9)
    idx = rng.integers(1, len(frame) - 1, 400)
    t = frame["time"].to_numpy().copy()
    t[idx[:100]] = np.nan
    t[idx[100:200]] = t[idx[100:200] - 1]  # repeats of the previous row's time
    frame["time"] = t
    swap = idx[200:]
    frame.iloc[swap], frame.iloc[swap + 1] = frame.iloc[swap + 1].to_numpy(), frame.iloc[
        swap
    ].to_numpy()
    table = TelemetryTable(frame, _table(tel).present, _table(tel).report)
    _, _, c = _assert_same(table, routes, store, EngineSettings())
    assert c["bad_time"] > 0 and c["duplicate"] > 0 and c["time_backwards"] > 0


def test_route_without_profile(clean_day):
    # one direction has no profile: its first trips are recorded whole, without
    # predictions, and learned from (its later trips run on the profile they gave)
    tel, routes = clean_day
    table = _table(tel)
    store = _base_store(table, routes, route_ids=[routes.ids[0]])
    trips, pred, _ = _assert_same(table, routes, store, EngineSettings())
    unprofiled = [t for t in trips if t.profile == "none"]
    assert unprofiled and all("no_profile" in t.flags for t in unprofiled)
    assert not set(pred["trip"]) & {t.trip for t in unprofiled}


def test_record_only_without_store(clean_day):
    tel, routes = clean_day
    _assert_same(_table(tel), routes, None, EngineSettings(learning=False))


def test_replay_engines_give_the_same_frames(clean_day, clean_store):
    tel, routes = clean_day
    table = _table(tel)
    a = replay(table, routes, copy.deepcopy(clean_store), EngineSettings(), engine="sample")
    b = replay(table, routes, copy.deepcopy(clean_store), EngineSettings(), engine="batch")
    pd.testing.assert_frame_equal(a.trips, b.trips, rtol=TOL, atol=TOL)
    pd.testing.assert_frame_equal(a.predictions, b.predictions, rtol=TOL, atol=TOL)
    assert a.counters == b.counters


def test_the_comparison_can_fail(clean_day, clean_store):
    # a kernel run with other settings differs, and the comparison says so
    tel, routes = clean_day
    table = _table(tel)
    (_, p1, _), _ = _run_both(table, routes, clean_store, EngineSettings(learning=False))
    other = replace(EngineSettings(learning=False), estimator="rls")
    batch = BatchFleet(routes, copy.deepcopy(clean_store), other, table.has_drivetrain)
    batches: list[pa.RecordBatch] = []
    batch.feed(table, on_batch=batches.append)
    batch.finish()
    with pytest.raises(AssertionError):
        _assert_predictions_equal(p1, pa.Table.from_batches(batches).to_pandas())


def test_records_for_profile_building_are_the_same(clean_day):
    # on_record (profile building) gets the same trip records from both engines
    tel, routes = clean_day
    table = _table(tel)
    settings = EngineSettings(learning=False, record_step_m=0.0, record_every_s=0.0)
    got: dict[str, list] = {"sample": [], "batch": []}
    Fleet(routes, None, settings, True, on_record=lambda r, s: got["sample"].append(r)).feed(table)
    batch = BatchFleet(routes, None, settings, True, on_record=lambda r, s: got["batch"].append(r))
    batch.feed(table)
    batch.finish()
    assert got["sample"] and len(got["sample"]) == len(got["batch"])
    for a, b in zip(got["sample"], got["batch"], strict=True):
        assert (a.trip_id, a.route_id, a.mass_kg) == (b.trip_id, b.route_id, b.mass_kg)
        for name in ("time_s", "distance_m", "drive_energy_j", "aux_energy_j"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


#: (issue 12 point 6) interval settings: non-default tables and the filters' variance on
INTERVAL_SETTINGS = EngineSettings(
    interval_low_pct=(-9.0, -7.0, -6.5, -5.0, -4.0, -3.0, -2.5, -2.0, -1.0, -0.5, -0.2),
    interval_high_pct=(11.0, 8.0, 7.0, 6.0, 4.5, 3.0, 2.0, 1.5, 1.2, 0.8, 0.3),
    interval_filter_z=1.645,
)


@pytest.mark.parametrize("battery_only", [False, True])
def test_interval_columns_are_the_same(bad_day, battery_only):
    tel, routes, store = bad_day
    if battery_only:
        tel = tel.drop(columns=["drive_voltage", "drive_current"])
        store = _base_store(_table(tel), routes)
    _, p1, _ = _assert_same(_table(tel), routes, store, INTERVAL_SETTINGS, chunks=2)
    assert np.isfinite(p1["projected_low_kwh"]).all()
    assert (p1["projected_low_kwh"] < p1["projected_high_kwh"]).all()


def test_interval_settings_change_the_kernel_output(clean_day, clean_store):
    # the tables and z reach the kernel: the parity case above tests something
    tel, routes = clean_day
    table = _table(tel)
    base = EngineSettings(learning=False)
    p0 = _batch_predictions(table, routes, clean_store, base)
    for change, column in (
        ({"interval_low_pct": INTERVAL_SETTINGS.interval_low_pct}, "projected_low_kwh"),
        ({"interval_high_pct": INTERVAL_SETTINGS.interval_high_pct}, "projected_high_kwh"),
        ({"interval_filter_z": 1.645}, "projected_low_kwh"),
        ({"interval_filter_z": 1.645}, "projected_high_kwh"),
    ):
        p1 = _batch_predictions(table, routes, clean_store, replace(base, **change))
        assert len(p1) == len(p0)
        assert not np.allclose(p1[column], p0[column], rtol=TOL, atol=TOL), change


#: (issue 12 point 6) learned per-route tables from the first trip on, adapting fast: each
#: trip's tables come from Python at its start, its projections at the points are recorded
#: in the kernel (F_INT_PTS) and learned from at its end
LEARNED_SETTINGS = EngineSettings(
    interval_min_trips=1, interval_window_trips=3, interval_adapt_rate=0.3
)


def test_learned_interval_is_the_same(bad_day):
    tel, routes, store = bad_day
    t1, p1, _ = _assert_same(_table(tel), routes, store, LEARNED_SETTINGS, chunks=2)
    ok = (p1["checks"].to_numpy() & ck.INTERVAL_OK) != 0
    # the first trip of each route runs on the default band, later ones on learned tables
    assert ok.any() and not ok.all()
    default = _batch_predictions(_table(tel), routes, store, EngineSettings(interval_learned=False))
    assert len(default) == len(p1)
    assert not np.allclose(p1["projected_low_kwh"], default["projected_low_kwh"])
    np.testing.assert_allclose(p1["projected_kwh"], default["projected_kwh"], rtol=TOL)


#: issue 12 point 3: trips start from the vehicle's recent state (engine/prior.py); the
#: start is Python in both engines, the kernel reads it from F_MASS0 / F_GAIN0 (also at a
#: restart) and weighs the remainder's aux correction against F_GAIN0
PRIOR_SETTINGS = {
    "prior-full": EngineSettings(prior_recent_share=1.0, prior_mass_tau_s=7200.0),
    "prior-fast-decay-nolearn": EngineSettings(
        learning=False, prior_recent_share=0.6, prior_mass_tau_s=60.0, prior_aux_tau_s=300.0
    ),
    "prior-halves": EngineSettings(prior_recent_share=0.8, aux_half_share=0.4, **NO_RAMPS),  # type: ignore[arg-type]
}


@pytest.mark.parametrize("name", list(PRIOR_SETTINGS))
def test_departure_prior_settings(bad_day, name):
    tel, routes, store = bad_day
    table = _table(tel)
    _assert_same(table, routes, store, PRIOR_SETTINGS[name], chunks=2)


def test_departure_prior_changes_the_kernel_output(clean_day, clean_store):
    # the prior reaches the kernel: the aux gain, the remainder and the projection move,
    # the source's normative estimate stays (the parity cases above then test something)
    tel, routes = clean_day
    table = _table(tel)
    base = EngineSettings(learning=False, prior_recent_share=0.0)
    p0 = _batch_predictions(table, routes, clean_store, base)
    p1 = _batch_predictions(
        table, routes, clean_store, replace(base, prior_recent_share=1.0, prior_aux_tau_s=1e5)
    )
    assert len(p1) == len(p0)
    for column in ("aux_gain", "remainder_kwh", "projected_kwh"):
        assert not np.allclose(p1[column], p0[column], rtol=TOL, atol=TOL), column
    np.testing.assert_array_equal(p1["normative_kwh"], p0["normative_kwh"])
    # every bus's first trip knows nothing yet: the same numbers as without the prior
    first = p0.groupby("vehicle_id")["trip"].transform("first") == p0["trip"]
    np.testing.assert_allclose(
        p1.loc[first, "projected_kwh"], p0.loc[first, "projected_kwh"], rtol=1e-12
    )


def test_charging_inside_a_trip(tmp_path):
    # issue 8: a charger feeding the battery at a standstill inside a trip is flagged
    # ``charging`` by both engines alike (tests/engine/test_split.py: not learned from)
    from tests.engine.test_split import _charge_inside_a_trip

    tel, routes = _simulate(tmp_path, seed=5)
    charged, _ = _charge_inside_a_trip(tel, routes)
    store = _base_store(_table(tel), routes)
    trips, _, _ = _assert_same(_table(charged), routes, store, EngineSettings())
    assert sum("charging" in t.flags.split(";") for t in trips) == 1


# --------------------------------------------------------------------------- issue 12 4-5
def _with_context(store: MemoryStore, routes: RouteSet) -> MemoryStore:
    """The store with a hand-made context model in each base profile (its trips are too
    few for a fit): heating below 16 degC, a pace and a load factor for every cell."""
    from busenergy.profiles.context import CellFactors, ContextModel, TemperatureFit

    out = copy.deepcopy(store)
    for rid in routes.ids:
        prof = out.load_profile(rid, "base")
        lk = prof.lookup()
        aux = TemperatureFit("v", (lk.aux_power_mean_w * 0.6, 300.0, 150.0),
                             lk.aux_power_mean_w, -10.0, 30.0, 1.0, 2.0)  # fmt: skip
        cells = [f"{d}/{b}" for d in ("weekday", "saturday", "sunday") for b in range(5)]
        pace = CellFactors({c: 1.06 + 0.02 * i for i, c in enumerate(cells)}, 2.0, 0.1, 0.2)
        load = CellFactors({c: 1.05 - 0.01 * i for i, c in enumerate(cells)}, 2.0, 0.1, 0.2)
        ctx = ContextModel(rid, 20, 0.0, aux, None, pace, load, lk.duration_s,
                           lk.aux_power_mean_w, lk.psi_drive_total_kwh_kg)  # fmt: skip
        out.save_profile(replace(prof, provenance=dict(prof.provenance, context=ctx.to_dict())))
    return out


def _ambient_runs(tel: pd.DataFrame) -> pd.DataFrame:
    # the ambient temperature drifts and drops out (NaN runs): the last known value counts
    rng = np.random.default_rng(12)
    tel = tel.copy()
    n = len(tel)
    tel["ambient_temperature"] = np.linspace(-6.0, 24.0, n)
    for start in rng.integers(0, n - 3000, 8):
        tel.loc[tel.index[start : start + 2500], "ambient_temperature"] = np.nan
    return tel


@pytest.mark.parametrize(
    "settings",
    [
        EngineSettings(context_profiles=True),
        EngineSettings(context_profiles=True, prior_recent_share=0.0, learning=False),
    ],
    ids=["context-prior-learning", "context-only"],
)
def test_context_settings(bad_day, settings):
    tel, routes, store = bad_day
    _assert_same(_table(_ambient_runs(tel)), routes, _with_context(store, routes), settings,
                 chunks=3, window_rows=20_000)  # fmt: skip


def test_context_changes_the_kernel_output(clean_day, clean_store):
    # the context reaches the kernel (gain, mass, the pace of the remainder), the source's
    # normative estimate stays; the parity cases above then test something
    tel, routes = clean_day
    table = _table(_ambient_runs(tel))
    store = _with_context(clean_store, routes)
    base = EngineSettings(learning=False, prior_recent_share=0.0, context_profiles=False)
    p0 = _batch_predictions(table, routes, store, base)
    p1 = _batch_predictions(table, routes, store, replace(base, context_profiles=True))
    assert len(p1) == len(p0)
    for column in ("aux_gain", "mass_kg", "remainder_kwh", "projected_kwh"):
        assert not np.allclose(p1[column], p0[column], rtol=TOL, atol=TOL), column
    np.testing.assert_array_equal(p1["normative_kwh"], p0["normative_kwh"])


def test_context_through_arrow_chunks(clean_day, clean_store, tmp_path):
    # the batch path's columnar chunks (a Parquet stream) carry ambient_temperature
    from busenergy.telemetry.stream import open_telemetry

    tel, routes = clean_day
    path = tmp_path / "tel.parquet"
    _ambient_runs(tel).to_parquet(path)
    store = _with_context(clean_store, routes)
    s = EngineSettings(context_profiles=True)
    a = replay(_table(_ambient_runs(tel)), routes, copy.deepcopy(store), s, engine="sample")
    with open_telemetry([path], unit_rows=5000, chunk_rows=20_000) as stream:
        b = replay(stream, routes, copy.deepcopy(store), s, engine="batch")
    pd.testing.assert_frame_equal(a.trips, b.trips, rtol=TOL, atol=TOL)
    pd.testing.assert_frame_equal(a.predictions, b.predictions, rtol=TOL, atol=TOL)

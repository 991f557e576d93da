"""The ``busenergy`` command end to end on generated multi-day logs, with faults mixed in.

Three service days of two buses shuttling on the synthetic routes T-A/T-B of
``tests/synth.py`` (4 trips a bus a day, 2 km), with known true trip energies
(``make_day``'s ``attrs["truth"]``). Days 1-2 build the base profiles with
``profile build``; day 3 is replayed, clean and with faults, through ``replay``.
Bad input must exit 2 with one ``busenergy: error:`` line on stderr and leave the store
as it was (CONTRACT.md "Commands").
"""

from __future__ import annotations

import gzip
import json
import os
import secrets
import shutil
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import psycopg
import pytest
from psycopg import sql
from sqlalchemy.engine import make_url
from typer.testing import CliRunner, Result

from busenergy.cli import app
from busenergy.routes import write_routes
from busenergy.store import open_store
from busenergy.telemetry import write_telemetry
from tests.store.conftest import (
    PG_DEFAULT_URL,
    SCHEMA_PREFIX,
    _drop_stale_schemas,
    _libpq_url,
)
from tests.synth import make_day, route_set

T0_S = 1_700_000_000.0
DAY_S = 86_400.0
LENGTH_M = 2000.0
VEHICLES = ("bus1", "bus2")
N_TRIPS = 4  # per bus and day, alternating T-A, T-B

#: CONTRACT.md "Predictions CSV" (the two optional interval columns left out).
PREDICTION_CONTRACT = (
    "time",
    "vehicle_id",
    "route_id",
    "trip",
    "distance",
    "progress",
    "normative_kwh",
    "projected_kwh",
    "measured_kwh",
    "estimated_kwh",
    "reliability",
    "mass_kg",
    "aux_gain",
)
#: CONTRACT.md "Trips CSV", in this order.
TRIPS_CONTRACT = (
    "vehicle_id",
    "route_id",
    "trip",
    "start_time",
    "end_time",
    "distance_m",
    "measured_kwh",
    "normative_kwh",
    "final_projected_kwh",
    "profile",
    "status",
)


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class Logs:
    """The generated files and the truth of day 3."""

    folder: Path
    routes: Path
    train: tuple[Path, Path]  # days 1 and 2, CSV
    day3: Path  # day 3, CSV
    day3_parquet: Path
    frame3: pd.DataFrame  # day 3 as written
    truth3: pd.DataFrame  # day 3's true trips: vehicle_id, route_id, start/end, battery_kwh


def _day(index: int) -> tuple[pd.DataFrame, list[dict[str, object]]]:
    """One day of both buses, interleaved by time.

    bus1's odometer runs on over the days; bus2's starts from 0 every morning (a reset the
    engine must handle).
    """
    frames, truth = [], []
    for k, vid in enumerate(VEHICLES):
        frame = make_day(
            vehicle_id=vid,
            n_trips=N_TRIPS,
            length_m=LENGTH_M,
            seed=10 * index + k + 1,
            t0=T0_S + index * DAY_S + 37.0 * k,
        )
        if vid == "bus1":
            frame["distance"] += index * N_TRIPS * LENGTH_M
        truth.extend(frame.attrs["truth"])
        frame.attrs = {}
        frames.append(frame)
    day = pd.concat(frames, ignore_index=True).sort_values("time", kind="stable")
    return day.reset_index(drop=True), truth


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Logs:
    folder = tmp_path_factory.mktemp("logs")
    days = [_day(i) for i in range(3)]
    routes = folder / "routes.toml"
    write_routes(route_set(length_m=LENGTH_M), routes)
    train = (
        write_telemetry(days[0][0], folder / "day1.csv"),
        write_telemetry(days[1][0], folder / "day2.csv"),
    )
    frame3, truth3 = days[2]
    day3 = write_telemetry(frame3, folder / "day3.csv")
    parquet = write_telemetry(frame3, folder / "day3.parquet")
    return Logs(folder, routes, train, day3, parquet, frame3, pd.DataFrame(truth3))


def run(*args: object) -> Result:
    """``busenergy ARGS`` in this process."""
    return CliRunner().invoke(app, [str(a) for a in args])


@dataclass(frozen=True)
class Built:
    store: Path
    results: dict[str, Result]


@pytest.fixture(scope="module")
def built(logs: Logs, tmp_path_factory: pytest.TempPathFactory) -> Built:
    """A SQLite store with the base profiles of T-A and T-B built from days 1-2."""
    store = tmp_path_factory.mktemp("built") / "base.sqlite"
    results = {
        rid: run(
            "profile",
            "build",
            "--routes",
            logs.routes,
            "--route",
            rid,
            "--store",
            store,
            *logs.train,
        )
        for rid in ("T-A", "T-B")
    }
    return Built(store, results)


@pytest.fixture
def store(built: Built, tmp_path: Path) -> Path:
    """A private copy of the built store."""
    for result in built.results.values():
        assert result.exit_code == 0, result.output
    copy = tmp_path / "store.sqlite"
    shutil.copyfile(built.store, copy)
    return copy


def store_counts(path: Path) -> dict[str, int]:
    """Rows per table of a SQLite store."""
    with sqlite3.connect(path) as conn:
        tables = [
            r[0]
            for r in conn.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'"
            )
        ]
        counts = {t: conn.execute(f'SELECT count(*) FROM "{t}"').fetchone()[0] for t in tables}
    conn.close()
    return counts


def replay(
    logs: Logs, store: Path | str, tmp: Path, *files: Path, extra: tuple[str, ...] = ()
) -> tuple[Result, pd.DataFrame, pd.DataFrame]:
    """``replay`` of ``files`` (default: the clean day 3); the predictions and trips read."""
    pred, trips = tmp / "pred.csv", tmp / "trips.csv"
    result = run(
        "replay",
        "--routes",
        logs.routes,
        "--store",
        store,
        "--out",
        pred,
        "--trips",
        trips,
        *extra,
        *(files or (logs.day3,)),
    )
    assert result.exit_code == 0, result.output
    return result, pd.read_csv(pred), pd.read_csv(trips, keep_default_na=False)


def match_truth(trips: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """The detected trips joined to the true ones by vehicle and start time (+-0.5 s)."""
    rows = []
    for trip in trips.itertuples():
        near = truth[
            (truth.vehicle_id == trip.vehicle_id)
            & ((truth.start_time - trip.start_time).abs() < 0.5)
        ]
        assert len(near) == 1, f"trip {trip.trip} matches {len(near)} true trips"
        rows.append(
            {
                "trip": trip.trip,
                "true_kwh": near.battery_kwh.iloc[0],
                "measured_kwh": trip.measured_kwh,
                "route_id": near.route_id.iloc[0],
            }
        )
    return pd.DataFrame(rows)


def counters(output: str) -> dict[str, int]:
    """The ``cleaning:`` line of replay's output as a dict."""
    lines = [ln for ln in output.splitlines() if ln.startswith("cleaning: ")]
    assert len(lines) == 1, output
    pairs = (item.split("=") for item in lines[0][len("cleaning: ") :].split(", "))
    return {k: int(v.replace(",", "")) for k, v in pairs}


# --------------------------------------------------------------------------- profile build


def test_profile_build_uses_the_trips_of_days_1_and_2(built: Built):
    # 2 buses x 2 days x 2 trips of each route
    for rid, result in built.results.items():
        assert result.exit_code == 0, result.output
        assert f"built base profile of route {rid} from 8 trips" in result.stdout
    with open_store(str(built.store)) as st:
        for rid in ("T-A", "T-B"):
            prof = st.load_profile(rid, "base")
            assert prof is not None and prof.trip_count == 8
            assert prof.length_m == pytest.approx(LENGTH_M, rel=0.01)
    assert (built.store.parent / "rmse_T-A.csv").is_file()


def test_profile_build_seeds_the_routes_interval(built: Built):
    # (issue 12 point 6) the training trips replayed against the new profile: each route's
    # learned interval starts from them (8 < interval_min_trips: not yet calibrated)
    from busenergy.engine.interval import RouteInterval

    for rid, result in built.results.items():
        assert f"interval of route {rid} seeded from 8 trips" in result.stdout
    with open_store(str(built.store)) as st:
        for rid in ("T-A", "T-B"):
            text = st.load_interval_state(rid)
            assert text is not None
            state = RouteInterval.from_json(text, 11, 60)
            assert state.trips_seen == 8 and len(state.window) == 8
            # a trip's errors shrink towards its end (the projection converges)
            pre = [abs(e[0]) for e in state.window]
            end = [abs(e[9]) for e in state.window]
            assert sum(end) < sum(pre)


def test_replay_with_an_interval_file(logs: Logs, store: Path, tmp_path: Path):
    from busenergy.engine import checks as ck

    low, high = [-3.0] * 11, [4.0] * 11
    path = tmp_path / "interval.json"
    path.write_text(json.dumps({"interval_low_pct": low, "interval_high_pct": high}))
    _, pred, _ = replay(logs, store, tmp_path, extra=("--interval", str(path)))
    assert len(pred)
    assert ((pred["checks"].to_numpy() & ck.INTERVAL_OK) != 0).all()
    band = (pred["projected_high_kwh"] - pred["projected_low_kwh"]) / pred["normative_kwh"].abs()
    np.testing.assert_allclose(band, 0.07, rtol=1e-4)  # CSV rounding
    # without the file: the store's tables (8 seeded trips: not yet calibrated, the default)
    _, plain, _ = replay(logs, store, tmp_path)
    assert ((plain["checks"].to_numpy() & ck.INTERVAL_OK) == 0).any()
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    result = run(
        "replay", "--routes", logs.routes, "--store", store, "--out", tmp_path / "p.csv",
        "--interval", bad, logs.day3,
    )  # fmt: skip
    assert result.exit_code == 2
    assert "not an interval.json" in result.output


def test_profile_show_lists_the_base_profiles(store: Path):
    result = run("profile", "show", "--store", store)
    assert result.exit_code == 0, result.output
    rows = [ln for ln in result.stdout.splitlines() if " base " in ln]
    assert len(rows) == 2 and "T-A" in rows[0] and "T-B" in rows[1]
    only = run("profile", "show", "--store", store, "--route", "T-B")
    assert "T-B" in only.stdout and "T-A" not in only.stdout


def test_profile_show_lists_the_others_when_one_row_is_corrupt(store: Path):
    """Bad-input sweep: one profile row with text in its trip count made ``profile show``
    an error, and no profile was listed. Expected: the intact ones in the table, a warning
    naming the damaged one and what to do, exit 0."""
    with sqlite3.connect(store) as conn:
        conn.execute("UPDATE profiles SET trip_count = 'x' WHERE route_id = 'T-A'")
    conn.close()
    result = run("profile", "show", "--store", store)
    assert result.exit_code == 0, result.output
    assert [ln for ln in result.stdout.splitlines() if " base " in ln and "T-B" in ln]
    assert not [ln for ln in result.stdout.splitlines() if "T-A" in ln]
    (warning,) = result.stderr.strip().splitlines()
    assert warning.startswith("warning: base profile 1 of route T-A is corrupt (trip_count")
    assert warning.endswith("rebuild it with 'busenergy profile build'")


def test_profile_show_refuses_a_store_that_does_not_exist(tmp_path: Path):
    """Issue 7 (5): ``profile show --store typo.sqlite`` created an empty store."""
    typo = tmp_path / "typo.sqlite"
    result = run("profile", "show", "--store", typo)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(typo) in lines[0] and "does not exist" in lines[0]
    assert "profile build" in lines[0], "says how to create a store"
    assert not typo.exists()


def test_names_are_printed_as_they_are_not_as_emoji(tmp_path: Path):
    """Regression: rich replaced ":thumbs_up:" in a file name (or a vehicle or route id) with
    an emoji, even with markup off: an error named a file that does not exist."""
    odd = tmp_path / "day:thumbs_up:1.sqlite"
    result = run("profile", "show", "--store", odd)
    assert result.exit_code == 2, result.output
    assert str(odd) in result.stderr and "\N{THUMBS UP SIGN}" not in result.stderr


# --------------------------------------------------------------------------- replay


def test_replay_writes_contract_files_and_learns(logs: Logs, store: Path, tmp_path: Path):
    result, pred, trips = replay(logs, store, tmp_path)
    assert tuple(pred.columns[: len(PREDICTION_CONTRACT)]) == PREDICTION_CONTRACT
    assert tuple(trips.columns[: len(TRIPS_CONTRACT)]) == TRIPS_CONTRACT
    assert len(trips) == len(VEHICLES) * N_TRIPS
    assert trips["trip"].is_unique
    assert (trips["status"] == "complete").all()
    assert set(trips["profile"]) <= {"base", "updated"}
    # one prediction row per sample of each estimated trip, inside the trip, in time order
    per_trip = pred.groupby("trip").size()
    assert per_trip.reindex(trips["trip"]).tolist() == trips["n_samples"].tolist()
    for trip in trips.itertuples():
        rows = pred[pred.trip == trip.trip]
        assert rows["time"].is_monotonic_increasing and rows["time"].is_unique
        assert rows["time"].min() >= trip.start_time and rows["time"].max() <= trip.end_time
        assert (rows["vehicle_id"] == trip.vehicle_id).all()
    assert f"{len(pred):,} prediction rows, 8 trips" in result.stdout
    # the trips table is printed whole, also when stdout is not a terminal (here)
    for trip in trips.itertuples():
        assert f" {trip.trip} " in result.stdout
    assert "complete" in result.stdout and "comp…" not in result.stdout
    # measured trip energy within 1 % of the true energy between departure and arrival
    joined = match_truth(trips, logs.truth3)
    np.testing.assert_allclose(joined.measured_kwh, joined.true_kwh, rtol=0.01)
    assert (joined.route_id.to_numpy() == trips.route_id.to_numpy()).all()
    # two trips of each route end by 2/3 through the day: updated profiles from then on
    for rid in ("T-A", "T-B"):
        assert list(trips[trips.route_id == rid]["profile"]) == ["base"] * 2 + ["updated"] * 2
    with open_store(str(store)) as st:
        for rid in ("T-A", "T-B"):
            updated = st.load_profile(rid, "updated")
            assert updated is not None and updated.trip_count > 8
        assert len(st.list_trips()) == len(trips)
    # clean data: nothing repaired, one profile update per route after each second trip
    assert counters(result.stdout) == {"profile_updates": 4}


def test_replay_of_parquet_matches_csv(logs: Logs, store: Path, tmp_path: Path):
    csv_copy = tmp_path / "csv.sqlite"
    shutil.copyfile(store, csv_copy)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _, pred_csv, trips_csv = replay(logs, csv_copy, tmp_path / "a", logs.day3)
    _, pred_pq, trips_pq = replay(logs, store, tmp_path / "b", logs.day3_parquet)
    pd.testing.assert_frame_equal(pred_pq, pred_csv)
    pd.testing.assert_frame_equal(trips_pq, trips_csv)


def test_replay_of_iso_8601_times_matches_seconds(logs: Logs, store: Path, tmp_path: Path):
    """Bad-input sweep: ``time`` as ISO 8601 text (as telematics exports write it) was "not a
    number" in every row, every row dropped, exit 0. Expected: the replay of the same times
    in seconds, row for row (the times to the millisecond in both files)."""
    import datetime as dt

    f = logs.frame3.assign(time=np.round(logs.frame3.time, 3))
    seconds_csv, iso_csv = tmp_path / "seconds.csv", tmp_path / "iso.csv"
    f.to_csv(seconds_csv, index=False)
    iso = [dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="milliseconds") for t in f.time]
    f.assign(time=iso).to_csv(iso_csv, index=False)
    seconds = tmp_path / "seconds.sqlite"
    shutil.copyfile(store, seconds)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _, pred_s, trips_s = replay(logs, seconds, tmp_path / "a", seconds_csv)
    result, pred_i, trips_i = replay(logs, store, tmp_path / "b", iso_csv)
    assert "not numbers" not in result.stderr, result.stderr
    assert len(trips_i) == len(VEHICLES) * N_TRIPS
    pd.testing.assert_frame_equal(trips_i, trips_s, check_exact=True)
    pd.testing.assert_frame_equal(pred_i, pred_s, check_exact=True)


@pytest.mark.parametrize("content", ["every row dropped", "header only"])
def test_telemetry_without_a_usable_sample_is_an_error(
    logs: Logs, store: Path, tmp_path: Path, content: str
):
    """Bad-input sweep: a replay that kept 0 rows (every ``time`` text, or no rows) exited 0
    with an empty output, and profile build blamed the routes file's geofences. Expected:
    exit 2 with one line saying there was no usable sample, and nothing stored."""
    part = logs.frame3.head(50)
    bad = part.assign(time="12 o'clock") if content == "every row dropped" else part.head(0)
    path = tmp_path / "bad.csv"
    bad.to_csv(path, index=False)
    before = store_counts(store)
    replayed = run("replay", "--routes", logs.routes, "--store", store, "--out",
                   tmp_path / "p.csv", path)  # fmt: skip
    built = run("profile", "build", "--routes", logs.routes, "--route", "T-A", "--store", store,
                path)  # fmt: skip
    why = "all 50 rows were dropped" if content == "every row dropped" else "hold no data rows"
    for result, what in ((replayed, "nothing was replayed"), (built, "no profile was built")):
        assert result.exit_code == 2, result.output
        last = result.stderr.strip().splitlines()[-1]
        assert last.startswith("busenergy: error: ") and last.endswith(what), last
        assert why in last, last
    assert store_counts(store) == before


def test_a_replay_without_trips_says_what_the_positions_show(
    logs: Logs, store: Path, tmp_path: Path
):
    """Bad-input sweep: lat and lon swapped gave "no trips detected" and nothing more."""
    f = logs.frame3
    swapped = tmp_path / "swapped.csv"
    f.rename(columns={"lat": "lon", "lon": "lat"}).to_csv(swapped, index=False)
    result, _, trips = replay(logs, store, tmp_path, swapped)
    assert len(trips) == 0 and "no trips detected" in result.stdout
    assert "hint: the GPS positions (lat " in result.stderr
    assert "would be with lat and lon swapped: check the lat and lon columns" in result.stderr
    clean, _, _ = replay(logs, store, tmp_path, logs.day3)
    assert "hint:" not in clean.stderr


def test_replay_of_files_split_by_vehicle_and_format(logs: Logs, store: Path, tmp_path: Path):
    """Several files in one replay (one CSV, one Parquet) are merged in time order."""
    whole = tmp_path / "whole.sqlite"
    shutil.copyfile(store, whole)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _, pred_one, trips_one = replay(logs, whole, tmp_path / "a", logs.day3)
    f = logs.frame3
    one = write_telemetry(f[f.vehicle_id == "bus1"], tmp_path / "bus1.csv")
    two = write_telemetry(f[f.vehicle_id == "bus2"], tmp_path / "bus2.parquet")
    _, pred_two, trips_two = replay(logs, store, tmp_path / "b", one, two)
    pd.testing.assert_frame_equal(trips_two, trips_one)
    pd.testing.assert_frame_equal(pred_two, pred_one)


def test_console_script_runs_replay(logs: Logs, store: Path, tmp_path: Path):
    """The installed ``busenergy`` entry point, as a separate process."""
    exe = Path(sys.executable).with_name("busenergy")
    assert exe.is_file(), f"console script not installed beside {sys.executable}"
    pred = tmp_path / "pred.csv"
    done = subprocess.run(
        [
            exe,
            "replay",
            "--routes",
            logs.routes,
            "--store",
            store,
            "--out",
            pred,
            logs.day3_parquet,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "8 trips" in done.stdout
    assert len(pd.read_csv(pred)) > 0
    bad = subprocess.run(
        [
            exe,
            "replay",
            "--routes",
            logs.routes,
            "--store",
            store,
            "--out",
            pred,
            tmp_path / "missing.csv",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bad.returncode == 2
    # one line, even though the message is longer than the 80 columns rich assumes
    # when stderr is not a terminal
    assert bad.stderr.splitlines() == [bad.stderr.strip()]
    assert bad.stderr.startswith("busenergy: error: telemetry file ")


_IMPORTS_OF_REPLAY = """
import sys
from busenergy.cli import main
sys.argv = ["busenergy", *sys.argv[1:]]
try:
    main()
except SystemExit as exc:
    assert not exc.code, exc.code
heavy = ("pandas", "matplotlib", "fastapi", "uvicorn", "nats", "aiomqtt", "scipy.linalg",
         "busenergy.service.run", "busenergy.evaluate", "busenergy.onboard.cli",
         "busenergy.security.cli", "busenergy.service.cli", "busenergy.uplink.cli",
         "rich.progress")
kernel = "busenergy.engine.batch._ckernel"
print("IMPORTED", *sorted(m for m in (*heavy, "numba", kernel) if m in sys.modules))
"""


@pytest.mark.parametrize("data", ["day3", "day3_parquet"])
def test_batch_replay_imports_only_what_it_needs(
    logs: Logs, store: Path, tmp_path: Path, data: str
):
    """``replay`` on the batch kernel reads Parquet/CSV through Arrow into numpy and
    writes through Arrow: no pandas, plots or service stack (issue 7 point 6); the files
    and the read report are byte for byte those of the per-sample engine."""
    outputs = {}
    for engine in ("batch", "sample"):
        copy = tmp_path / f"{engine}.sqlite"
        shutil.copyfile(store, copy)
        pred, trips = tmp_path / f"{engine}.csv", tmp_path / f"{engine}-trips.csv"
        done = subprocess.run(
            [sys.executable, "-c", _IMPORTS_OF_REPLAY, "replay", "--routes", logs.routes,
             "--store", copy, "--out", pred, "--trips", trips, "--engine", engine,
             getattr(logs, data)],
            capture_output=True, text=True, timeout=300, check=False,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        imported = done.stdout.splitlines()[-1].split()[1:]
        outputs[engine] = (pred.read_bytes(), trips.read_bytes(), done.stderr)
        if engine == "batch":
            assert imported == ["busenergy.engine.batch._ckernel"]  # C, not numba
    assert outputs["batch"] == outputs["sample"]


@pytest.mark.parametrize("estimator", ["rls", "nlms", "lms"])
def test_replay_with_other_estimators(logs: Logs, store: Path, tmp_path: Path, estimator: str):
    _, pred, trips = replay(logs, store, tmp_path, extra=("--estimator", estimator))
    assert len(trips) == 8 and (trips["status"] == "complete").all()
    assert len(pred) == trips["n_samples"].sum()
    assert np.isfinite(pred["projected_kwh"]).all()
    # the measured energy does not depend on the estimator
    joined = match_truth(trips, logs.truth3)
    np.testing.assert_allclose(joined.measured_kwh, joined.true_kwh, rtol=0.01)


def test_replay_without_learning_leaves_the_profiles(logs: Logs, store: Path, tmp_path: Path):
    result, pred, trips = replay(logs, store, tmp_path, extra=("--no-learning",))
    assert len(trips) == 8 and (trips["profile"] == "base").all()
    assert len(pred) == trips["n_samples"].sum()
    with open_store(str(store)) as st:
        assert [p.kind for p in st.list_profiles()] == ["base", "base"]
    assert "cleaning:" not in result.stdout  # clean data, and no profile updates


# --------------------------------------------------------------------------- faults


def _rows_of(frame: pd.DataFrame, vehicle: str, route: str, nth: int) -> pd.Index:
    """Index of the rows of a vehicle's nth (0-based) block of rows scheduled on route."""
    own = frame[frame.vehicle_id == vehicle]
    block = (own.route_id != own.route_id.shift()).cumsum()
    blocks = [g.index for _, g in own.groupby(block) if g.route_id.iloc[0] == route]
    return blocks[nth]


def test_replay_survives_mixed_faults(logs: Logs, store: Path, tmp_path: Path):
    rng = np.random.default_rng(7)
    bad = logs.frame3.copy()
    bad["speed"] = bad["speed"].astype(object)
    n = len(bad)
    # NaN GPS runs: 10 runs of 30 samples
    for start in rng.choice(np.arange(1000, n - 1000), 10, replace=False):
        bad.loc[start : start + 29, ["lat", "lon"]] = np.nan
    # NaN battery currents
    bad.loc[rng.choice(n, 200, replace=False), "battery_current"] = np.nan
    # unknown route ids in the route_id column, for bus2's second T-B trip
    bad.loc[_rows_of(bad, "bus2", "T-B", 1), "route_id"] = "X-99"
    # a malformed row: text in a numeric column
    bad.loc[5000, "speed"] = "fast"
    # a 30 s gap inside bus1's first T-A trip (in motion: 60 s after its layover)
    a1 = _rows_of(bad, "bus1", "T-A", 0)
    t_gap = bad.loc[a1[0], "time"] + 180.0
    gap = (bad.vehicle_id == "bus1") & (bad.time > t_gap) & (bad.time < t_gap + 30.0)
    bad = bad[~gap]
    # a 20 Hz stretch: midpoints inserted into 60 s of bus2's first T-B trip
    b2 = bad.loc[_rows_of(bad, "bus2", "T-B", 0)]
    stretch = b2.iloc[1500:2100]
    mid = stretch.copy()
    num = [
        "time",
        "lat",
        "lon",
        "heading",
        "distance",
        "battery_voltage",
        "battery_current",
        "drive_voltage",
        "drive_current",
    ]
    nxt = b2.iloc[1501:2101]
    mid[num] = (stretch[num].to_numpy() + nxt[num].to_numpy()) / 2.0
    mid["speed"] = (
        stretch["speed"].astype(float).to_numpy() + nxt["speed"].astype(float).to_numpy()
    ) / 2.0
    # duplicated rows
    dup = bad.iloc[20_000:20_100]
    bad = pd.concat([bad, mid, dup]).sort_values("time", kind="stable")
    path = tmp_path / "faults.csv"
    bad.to_csv(path, index=False)

    result, pred, trips = replay(logs, store, tmp_path, path)
    assert len(trips) == 8 and (trips["status"] == "complete").all(), trips
    assert trips["trip"].is_unique
    c = counters(result.stdout)
    assert c["gps_held"] >= 250  # some runs fall into layovers at the same place
    assert c["power_missing"] >= 190
    assert c["high_rate"] >= 590
    assert c["gaps"] >= 1
    assert c["unknown_route_switches"] >= 1
    assert c["speed_held"] >= 1
    assert "exact duplicates dropped: 100" in result.stderr
    assert "unparseable values set to NaN: speed 1" in result.stderr
    first = trips[(trips.vehicle_id == "bus1") & (trips.route_id == "T-A")].iloc[0]
    assert "gap_bridged" in first["flags"]
    # the trip on an unknown route id is still found by its geofences
    assert list(trips[trips.vehicle_id == "bus2"]["route_id"]) == ["T-A", "T-B"] * 2
    joined = match_truth(trips, logs.truth3)
    # the bridged gap is the model's estimate: 3 %; the others are measured: 1 %
    err = (joined.measured_kwh / joined.true_kwh - 1.0).abs()
    is_gap = joined.trip == first["trip"]
    assert err[is_gap].max() < 0.03
    assert err[~is_gap].max() < 0.01
    assert len(pred) == trips["n_samples"].sum()


def test_replay_without_drivetrain_flags_battery_only(logs: Logs, store: Path, tmp_path: Path):
    path = tmp_path / "nodrive.csv"
    logs.frame3.drop(columns=["drive_voltage", "drive_current"]).to_csv(path, index=False)
    result, pred, trips = replay(logs, store, tmp_path, path)
    assert len(trips) == 8 and (trips["status"] == "complete").all()
    assert all("battery_only" in f for f in trips["flags"])
    assert "no drive-train columns" in result.stderr
    joined = match_truth(trips, logs.truth3)
    np.testing.assert_allclose(joined.measured_kwh, joined.true_kwh, rtol=0.01)
    assert np.isfinite(pred["projected_kwh"]).all()


def test_bus_leaving_its_route_is_abandoned(logs: Logs, store: Path, tmp_path: Path):
    bad = logs.frame3.copy()
    # bus1 leaves T-A 1300 samples (~110 s) after its first layover began and drives on,
    # 5.5 km north of the route, for three trips' distance (6 km > 1.5 x 2 km + 1 km)
    # without reaching a zone; its fourth trip (T-B) is back on the route.
    rows = np.concatenate(
        [
            _rows_of(bad, "bus1", "T-A", 0)[1300:],
            _rows_of(bad, "bus1", "T-B", 0),
            _rows_of(bad, "bus1", "T-A", 1),
        ]
    )
    bad.loc[rows, "lat"] += 0.05
    path = tmp_path / "diverted.csv"
    bad.to_csv(path, index=False)
    result, _, trips = replay(logs, store, tmp_path, path)
    bus1 = trips[trips.vehicle_id == "bus1"]
    assert list(bus1["status"]) == ["abandoned", "complete"], bus1
    assert "left_route" in bus1["flags"].iloc[0]
    assert bus1["route_id"].iloc[1] == "T-B"
    # abandoned at the distance limit, not at the end of the stream
    assert bus1["distance_m"].iloc[0] == pytest.approx(1.5 * LENGTH_M + 1000.0, abs=50.0)
    bus2 = trips[trips.vehicle_id == "bus2"]
    assert len(bus2) == 4 and (bus2["status"] == "complete").all()
    assert "abandoned" in result.stdout


# --------------------------------------------------------------------------- bad input


def _bad_cases(logs: Logs, tmp: Path, store: Path) -> dict[str, tuple[list[object], str]]:
    nospeed = tmp / "nospeed.csv"
    logs.frame3.drop(columns=["speed"]).head(100).to_csv(nospeed, index=False)
    broken = tmp / "broken.toml"
    broken.write_text('[[routes]]\nid = "T-A"\nstart = {lat = \n')
    incomplete = tmp / "incomplete.toml"
    incomplete.write_text('[[routes]]\nid = "T-A"\n')
    garbage = tmp / "garbage.sqlite"
    garbage.write_text("not a database\n")
    pred = tmp / "pred.csv"
    gzipped = tmp / "gzipped.csv"  # a gzipped CSV without its .gz
    gzipped.write_bytes(gzip.compress(Path(logs.day3).read_bytes()[:20_000]))
    latin1 = tmp / "latin1.toml"
    latin1.write_bytes(
        Path(logs.routes).read_text().replace("T-A", "T-\u00c4", 1).encode("latin-1")
    )
    rep = ["replay", "--routes", logs.routes, "--store", store, "--out", pred]
    build = ["profile", "build", "--routes", logs.routes, "--store", store]
    return {
        "gzip named .csv": ([*rep, gzipped], "is gzip-compressed, not CSV text; name it .csv.gz"),
        "gzip named .csv (build)": ([*build, "--route", "T-A", gzipped], "name it .csv.gz"),
        "routes not UTF-8": (
            ["replay", "--routes", latin1, "--store", store, "--out", pred, logs.day3],
            "is not UTF-8 text (byte 0xc4",
        ),
        "trips file is the predictions file": (
            [*rep, "--trips", pred, logs.day3],
            "--trips " + str(pred) + " is also an input or output",
        ),
        "predictions file is the store": (
            [*rep[:6], store, logs.day3],
            "is also an input or output",
        ),
        "missing column": ([*rep, nospeed], "lacks required columns: speed"),
        "missing file": ([*rep, tmp / "nope.csv"], "nope.csv does not exist"),
        "missing file (build)": ([*build, "--route", "T-A", tmp / "nope.csv"], "does not exist"),
        "unknown route": (
            [*build, "--route", "T-C", logs.day3],
            "unknown route 'T-C'; known routes: T-A, T-B",
        ),
        "malformed TOML": (
            ["replay", "--routes", broken, "--store", store, "--out", pred, logs.day3],
            "not valid TOML",
        ),
        "incomplete routes": (
            ["replay", "--routes", incomplete, "--store", store, "--out", pred, logs.day3],
            "incomplete.toml",
        ),
        "missing routes file": (
            ["replay", "--routes", tmp / "none.toml", "--store", store, "--out", pred, logs.day3],
            "none.toml",
        ),
        "store folder missing": (
            [
                "replay",
                "--routes",
                logs.routes,
                "--store",
                tmp / "no" / "s.sqlite",
                "--out",
                pred,
                logs.day3,
            ],
            "does not exist",
        ),
        "out folder missing": (
            [
                "replay",
                "--routes",
                logs.routes,
                "--store",
                store,
                "--out",
                tmp / "no" / "p.csv",
                logs.day3,
            ],
            "does not exist",
        ),
        "bogus estimator": (
            [*rep, "--estimator", "bogus", logs.day3],
            "unknown estimator 'bogus'; choose one of kalman, rls, nlms, lms",
        ),
        "not a SQLite store": (
            [*rep[:4], garbage, *rep[5:], logs.day3],
            "is not a SQLite database",
        ),
        "PostgreSQL unreachable": (
            [*rep[:4], "postgresql://nobody@127.0.0.1:1/none", *rep[5:], logs.day3],
            "is the server running?",
        ),
        "no trips of the route": (
            [*build, "--route", "T-A", nospeed.with_name("short.csv")],
            "no complete trip of route 'T-A'",
        ),
    }


BAD_CASES = (
    "gzip named .csv",
    "gzip named .csv (build)",
    "routes not UTF-8",
    "trips file is the predictions file",
    "predictions file is the store",
    "missing column",
    "missing file",
    "missing file (build)",
    "unknown route",
    "malformed TOML",
    "incomplete routes",
    "missing routes file",
    "store folder missing",
    "out folder missing",
    "bogus estimator",
    "not a SQLite store",
    "PostgreSQL unreachable",
    "no trips of the route",
)


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_exits_2_with_one_line_and_keeps_the_store(
    logs: Logs, store: Path, tmp_path: Path, case: str
):
    logs.frame3.head(500).to_csv(tmp_path / "short.csv", index=False)  # standing only
    args, message = _bad_cases(logs, tmp_path, store)[case]
    before = store_counts(store)
    before_bytes = store.read_bytes()
    result = run(*args)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("busenergy: error:")]
    assert len(errors) == 1 and errors[0] == lines[-1], result.stderr
    assert message in errors[0]
    if case != "no trips of the route":  # found only after reading the telemetry
        assert lines == errors, "nothing but the error line on stderr"
    assert store_counts(store) == before
    assert store.read_bytes() == before_bytes
    assert not (tmp_path / "pred.csv").exists()
    assert not list(tmp_path.glob("*.tmp")), "no temporary file left behind"
    assert (tmp_path / "garbage.sqlite").read_text() == "not a database\n"


def test_replay_refuses_to_write_over_its_telemetry(logs: Logs, store: Path, tmp_path: Path):
    """Regression: ``replay --out day.csv day.csv`` replaced the telemetry with its
    predictions (the CSV is spilled before the output is written, so nothing failed) and
    stored the day's trips. Expected: exit 2 at once, the file and the store untouched."""
    day = tmp_path / "day.csv"
    shutil.copy(logs.day3, day)
    before, before_bytes = day.read_bytes(), store.read_bytes()
    for option in ("--out", "--trips"):
        args = ["--trips", str(day)] if option == "--trips" else []
        out = tmp_path / "pred.csv" if option == "--trips" else day
        result = run(
            "replay", "--routes", logs.routes, "--store", store, "--out", out, *args, day
        )  # fmt: skip
        assert result.exit_code == 2, result.output
        assert f"{option} {day} is also an input or output ({day})" in result.stderr
        assert day.read_bytes() == before
        assert store.read_bytes() == before_bytes
    assert not (tmp_path / "pred.csv").exists()


def test_evaluate_with_an_unreadable_truth_file_is_one_line(logs: Logs, tmp_path: Path):
    """Regression: ``evaluate --truth`` of an empty file ended in pandas' EmptyDataError
    traceback (exit 1) after the telemetry was read."""
    truth = tmp_path / "truth.csv"
    truth.write_text("")
    result = run(
        "evaluate", "--routes", logs.routes, "--out", tmp_path / "ev", "--truth", truth,
        *logs.train, logs.day3,
    )  # fmt: skip
    assert result.exit_code == 2, result.output
    assert result.stderr.strip().splitlines()[-1] == (
        f"busenergy: error: --truth {truth} is not a CSV file (No columns to parse from "
        "file); give the truth.csv that busenergy simulate writes"
    )


def _corrupt(store: Path, route_id: str, kinds: tuple[str, ...]) -> None:
    with sqlite3.connect(store) as conn:
        for kind in kinds:
            conn.execute(
                "UPDATE profiles SET arrays = zeroblob(length(arrays)) WHERE id = "
                "(SELECT max(id) FROM profiles WHERE route_id = ? AND kind = ?)",
                (route_id, kind),
            )
    conn.close()


def test_corrupt_profile_is_passed_over_with_a_warning(logs: Logs, store: Path, tmp_path: Path):
    """A corrupt base profile of T-A: its trips run without a profile and learn anew.

    What a user expects: the replay does not crash and does not stop the whole fleet for
    one broken row; it says which profile is corrupt and what to do, and goes on with
    what it has (the next usable profile, or none: the first two trips are recorded and
    make the route's first updated profile).
    """
    _corrupt(store, "T-A", ("base",))
    result, pred, trips = replay(logs, store, tmp_path)
    warnings = [ln for ln in result.stderr.splitlines() if "warning:" in ln]
    assert len(warnings) == 1, result.stderr
    assert "base profile 1 of route T-A is corrupt" in warnings[0]
    assert "busenergy profile build" in warnings[0]
    a = trips[trips.route_id == "T-A"]
    assert list(a["profile"]) == ["none", "none", "updated", "updated"]
    assert all("no_profile" in f for f in a["flags"].iloc[:2])
    assert list(trips[trips.route_id == "T-B"]["profile"]) == ["base"] * 2 + ["updated"] * 2
    assert set(pred["trip"]) == set(trips["trip"]) - set(a["trip"].iloc[:2])
    joined = match_truth(trips, logs.truth3)
    np.testing.assert_allclose(joined.measured_kwh, joined.true_kwh, rtol=0.01)


def test_a_corrupt_pending_trip_profile_is_set_aside_and_the_route_goes_on_learning(
    logs: Logs, store: Path, tmp_path: Path
):
    """Regression: a stored trip profile (one trip's data waiting for the next to make an
    updated profile) that is corrupt ended the whole replay with exit 2 at the route's next
    trip; then (session 7) it stopped the route's updates until its row was deleted by hand.
    Expected: a warning naming it, the row kept but set aside (consumed), every trip
    predicted and stored, and both routes learning from their other trips."""
    frame = logs.frame3[logs.frame3.vehicle_id == "bus1"]
    truth = logs.truth3[logs.truth3.vehicle_id == "bus1"]
    first = truth[truth.route_id == "T-A"].sort_values("end_time").iloc[0]
    cut = float(first["end_time"]) + 20.0
    frame[frame.time <= cut].to_csv(tmp_path / "morning.csv", index=False)
    frame[frame.time > cut].to_csv(tmp_path / "rest.csv", index=False)
    result, _, _ = replay(logs, store, tmp_path, tmp_path / "morning.csv")
    assert result.exit_code == 0, result.output
    with sqlite3.connect(store) as conn:
        (trip,) = conn.execute("SELECT trip FROM trip_profiles WHERE NOT consumed").fetchone()
        conn.execute("UPDATE trip_profiles SET arrays = zeroblob(length(arrays))")
    conn.close()
    result, pred, trips = replay(logs, store, tmp_path, tmp_path / "rest.csv")
    assert result.exit_code == 0, result.output
    warnings = [ln.strip() for ln in result.stderr.splitlines() if "warning:" in ln]
    assert warnings == [
        f"warning: trip profile of trip {trip} (route T-A) is corrupt (checksum mismatch); "
        "set aside (marked consumed, its row kept): route T-A's profile is updated from its "
        "other trips"
    ], result.stderr
    assert len(trips) == len(truth) - 1 and (trips.status == "complete").all()
    flags = {r: ";".join(trips[trips.route_id == r]["flags"].fillna("")) for r in ("T-A", "T-B")}
    assert "profile_updated" in flags["T-B"]
    rest_a = list(trips[trips.route_id == "T-A"]["trip"])
    with sqlite3.connect(store) as conn:
        kept = conn.execute("SELECT consumed FROM trip_profiles WHERE trip = ?", (trip,)).fetchall()
        pending = conn.execute(
            "SELECT trip FROM trip_profiles WHERE NOT consumed AND route_id = 'T-A'"
        ).fetchall()
    conn.close()
    assert kept == [(1,)], "the corrupt row is kept, consumed"
    assert [t for (t,) in pending] == rest_a, "T-A's new trip waits for the next one"
    # a later week: T-A's next trip and the one waiting make an updated profile
    later = tmp_path / "later.csv"
    frame.assign(time=frame["time"] + 7 * DAY_S).to_csv(later, index=False)
    result, _, trips = replay(logs, store, tmp_path, later)
    assert "warning:" not in result.stderr, result.stderr
    assert "profile_updated" in ";".join(trips[trips.route_id == "T-A"]["flags"].fillna(""))


def test_corrupt_updated_profile_falls_back_to_base(logs: Logs, store: Path, tmp_path: Path):
    _, _, first = replay(logs, store, tmp_path)  # makes updated profiles
    _corrupt(store, "T-A", ("updated",))
    # a later week (same day 3 shifted): new trips, which the store learns from again
    later = tmp_path / "later.csv"
    logs.frame3.assign(time=logs.frame3["time"] + 7 * DAY_S).to_csv(later, index=False)
    result, _, trips = replay(logs, store, tmp_path, later)
    assert not set(first["trip"]) & set(trips["trip"]), "trip ids are unique in the store"
    assert "updated profile" in result.stderr and "is corrupt" in result.stderr
    a = trips[trips.route_id == "T-A"]
    assert list(a["profile"]) == ["base", "base", "updated", "updated"]


def test_replaying_the_same_data_twice_stores_and_learns_nothing_twice(
    logs: Logs, store: Path, tmp_path: Path
):
    """Issue 7 (8): a second replay of the same files held 20 trips for 10 and updated the
    profiles again from the copies; trips are their vehicle and departure time."""
    first_result, _, first = replay(logs, store, tmp_path)
    assert "skipped" not in first_result.stdout
    after_first = store_counts(store)
    assert after_first["trips"] == len(first) > 0
    result, _, again = replay(logs, store, tmp_path)
    assert list(again["start_time"]) == list(first["start_time"])  # the same trips
    assert all("already_stored" in f.split(";") for f in again["flags"])
    assert f"skipped {len(again)} of {len(again)} trips already in {store}" in result.stdout
    # no trip, trip profile or updated profile more (trip ids were drawn, nothing else)
    counts = store_counts(store)
    assert {**counts, "trip_counter": 0} == {**after_first, "trip_counter": 0}


# --------------------------------------------------------------------------- PostgreSQL


@pytest.fixture
def pg_store() -> Iterator[str]:
    """A fresh PostgreSQL schema (approach of tests/store/conftest.py), dropped afterwards."""
    base = os.environ.get("BUSENERGY_TEST_PG_URL", PG_DEFAULT_URL)
    libpq = _libpq_url(base)
    try:
        with psycopg.connect(libpq, connect_timeout=5, autocommit=True) as conn:
            _drop_stale_schemas(conn)
    except psycopg.Error as exc:
        message = f"PostgreSQL not reachable at {base}: {exc}"
        if os.environ.get("CI"):
            pytest.fail(message + " (CI is set, so PostgreSQL tests must run)")
        pytest.skip(message)
    name = f"{SCHEMA_PREFIX}{int(time.time())}_{secrets.token_hex(4)}"
    with psycopg.connect(libpq, autocommit=True) as conn:
        conn.execute(sql.SQL("CREATE SCHEMA {}").format(sql.Identifier(name)))
    url = make_url(base).update_query_dict({"options": f"-csearch_path={name}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with psycopg.connect(libpq, autocommit=True) as conn:
            conn.execute("SET lock_timeout = '10s'")
            conn.execute(sql.SQL("DROP SCHEMA IF EXISTS {} CASCADE").format(sql.Identifier(name)))


@pytest.mark.postgres
def test_build_and_replay_on_postgresql(
    logs: Logs, pg_store: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    for rid in ("T-A", "T-B"):
        result = run(
            "profile",
            "build",
            "--routes",
            logs.routes,
            "--route",
            rid,
            "--store",
            pg_store,
            "--report",
            tmp_path,
            *logs.train,
        )
        assert result.exit_code == 0, result.output
        assert "from 8 trips" in result.stdout
    # without --report a database store saves no curve (nothing lands in the working folder)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    again = run("profile", "build", "--routes", logs.routes, "--route", "T-A",
                "--store", pg_store, *logs.train)
    assert again.exit_code == 0, again.output
    assert "pass --report DIR to save it" in again.stdout
    assert list(cwd.iterdir()) == []
    result, pred, trips = replay(logs, pg_store, tmp_path)
    assert len(trips) == 8 and (trips["status"] == "complete").all()
    assert trips["trip"].is_unique
    joined = match_truth(trips, logs.truth3)
    np.testing.assert_allclose(joined.measured_kwh, joined.true_kwh, rtol=0.01)
    with open_store(pg_store) as st:
        for rid in ("T-A", "T-B"):
            assert st.load_profile(rid, "base").trip_count == 8
            assert st.load_profile(rid, "updated") is not None
        assert sorted(t.trip for t in st.list_trips()) == sorted(trips["trip"])
    # bad input leaves the PostgreSQL store as it was
    with open_store(pg_store) as st:
        before = (len(st.list_profiles()), len(st.list_trips()))
    bad = run(
        "replay",
        "--routes",
        logs.routes,
        "--store",
        pg_store,
        "--out",
        tmp_path / "p.csv",
        "--estimator",
        "bogus",
        logs.day3,
    )
    assert bad.exit_code == 2 and bad.stderr.startswith("busenergy: error:")
    with open_store(pg_store) as st:
        assert (len(st.list_profiles()), len(st.list_trips())) == before


def test_live_commands_are_loaded_when_asked():
    """The live commands are registered lazily (``busenergy replay`` imports none of them,
    above): still listed by ``--help``, run, and suggested for a typo."""
    from typer.testing import CliRunner

    from busenergy.cli import LAZY_COMMANDS, app

    runner = CliRunner()
    listed = runner.invoke(app, ["--help"])
    assert listed.exit_code == 0
    assert all(f" {name} " in listed.output for name in LAZY_COMMANDS)
    sub = runner.invoke(app, ["security", "--help"])
    assert sub.exit_code == 0 and "nats-config" in sub.output
    typo = runner.invoke(app, ["sever"])
    assert typo.exit_code == 2
    assert "Did you mean 'serve'" in typo.output + getattr(typo, "stderr", "")


@pytest.mark.parametrize("command", ["serve", "publish", "onboard"])
def test_every_broker_command_takes_the_shared_broker_options(command):
    """``serve``, ``publish`` and ``onboard`` take the deployment's subject prefix and the
    broker's CA bundle from one definition (``uplink/options.py``): same flag, same
    environment variable, so one ``BUSENERGY_SUBJECT_PREFIX`` configures every part."""
    import typer.main

    from busenergy.cli import app

    group = typer.main.get_command(app)
    cmd = group.get_command(typer.Context(group), command)  # type: ignore[attr-defined]
    assert cmd is not None
    by_flag = {opt: p for p in cmd.params for opt in getattr(p, "opts", [])}
    prefix, ca = by_flag["--subject-prefix"], by_flag["--broker-ca"]
    assert (prefix.envvar, prefix.default) == ("BUSENERGY_SUBJECT_PREFIX", "busenergy")
    assert (ca.envvar, ca.default) == ("BUSENERGY_BROKER_CA", None)


def test_ctrl_c_in_replay_says_how_things_stand(
    logs: Logs, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    """Regression: Ctrl-C in replay exited 130 without a word (typer turns the
    KeyboardInterrupt into a silent exit; cli.main's handler never saw it). Expected: one
    line saying the store holds whole trips only and a rerun goes on; no output file."""
    import importlib

    engine_replay = importlib.import_module("busenergy.engine.replay")  # not the function

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(engine_replay, "run_replay", interrupted)
    before = store.read_bytes()
    result = run(
        "replay", "--routes", logs.routes, "--store", store, "--out", tmp_path / "pred.csv",
        logs.day3,
    )  # fmt: skip
    assert result.exit_code == 130, result.output
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("busenergy: interrupted; every store write is one transaction")
    assert store.read_bytes() == before and not (tmp_path / "pred.csv").exists()

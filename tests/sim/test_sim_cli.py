"""``busenergy simulate``: files, bad names, and that the engine finds the simulated trips."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from busenergy.cli import app
from busenergy.engine import cut_trips
from busenergy.errors import InputError
from busenergy.routes import load_routes
from busenergy.routes.config import RouteSet
from busenergy.sim import FaultConfig, FleetConfig, simulate_fleet
from busenergy.sim.cli import (
    FAULT_PRESETS,
    ROUTE_PAIRS,
    parse_faults,
    parse_route_pairs,
    routes_for_geometries,
)
from busenergy.sim.geo import SYSTEM_MD_ZONES, line_401
from busenergy.telemetry import table_from_frame


@pytest.fixture(scope="module")
def sim_401(tmp_path_factory):
    """The CLI's 1-bus, 1-day, 2-trip run of line 401 (CSV only)."""
    out = tmp_path_factory.mktemp("sim401")
    result = CliRunner().invoke(
        app,
        [
            "simulate",
            "--out",
            str(out),
            "--route",
            "401",
            "--buses",
            "1",
            "--days",
            "1",
            "--trips-per-day",
            "2",
            "--format",
            "csv",
        ],
    )
    return out, result


def test_simulate_writes_files(sim_401):
    out, result = sim_401
    assert result.exit_code == 0, result.output
    for name in ("telemetry.csv", "truth.csv", "routes.toml", "ATTRIBUTION.txt"):
        assert (out / name).is_file(), name
    assert not (out / "telemetry.parquet").exists()  # --format csv only
    tel = pd.read_csv(out / "telemetry.csv")
    truth = pd.read_csv(out / "truth.csv")
    assert {
        "time",
        "vehicle_id",
        "lat",
        "lon",
        "heading",
        "speed",
        "battery_voltage",
        "battery_current",
    } <= set(tel.columns)
    assert set(tel["vehicle_id"]) == {"bus-000"}
    assert len(truth) == 2
    assert set(truth["route_id"]) == {"401-A", "401-B"}
    assert "rows" in result.output and "2 trips" in result.output  # the summary
    assert "hand-drawn" in (out / "ATTRIBUTION.txt").read_text()


def test_routes_file_has_system_md_zones_and_bus_mass(sim_401):
    out, _ = sim_401
    rs = load_routes(out / "routes.toml")
    assert rs.ids == ("401-A", "401-B")
    for rid in rs.ids:
        r = rs.get(rid)
        assert (r.start, r.stop) == SYSTEM_MD_ZONES[rid]  # SYSTEM.md 4, exactly
        assert r.unladen_mass_kg == 19000.0  # the 18m bus type's unladen mass
    assert rs.get("401-B").stop.heading_range == 5.0


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--route", "40"], "unknown route pair '40'"),
        (["--faults", "gaps,foo"], "unknown fault 'foo'"),
        (["--format", "xls"], "unknown output format"),
        (["--bus-type", "9m"], "unknown bus type '9m'"),
    ],
)
def test_bad_names_exit_2_with_message(tmp_path, args, match):
    result = CliRunner().invoke(app, ["simulate", "--out", str(tmp_path / "o"), *args])
    assert result.exit_code == 2
    text = " ".join(result.stderr.split())
    assert text.startswith("busenergy: error: ")
    assert match in text
    assert not (tmp_path / "o").exists()  # nothing written


def test_bad_names_list_the_valid_ones():
    with pytest.raises(InputError, match="401, BT, CNS-130, all"):
        parse_route_pairs(["XYZ"])
    with pytest.raises(InputError, match="high_rate, duplicates, gaps, nan_current"):
        parse_faults("hi_rate")


def test_bad_name_message_is_one_line(tmp_path):
    """Regression: rich wrapped error messages at 80 columns (CONTRACT.md: one line)."""
    result = CliRunner().invoke(app, ["simulate", "--out", str(tmp_path), "--faults", "foo"])
    assert result.exit_code == 2
    assert len(result.stderr.strip().splitlines()) == 1


def test_fault_names_map_to_config():
    assert parse_faults("") == FaultConfig()
    assert parse_faults("diversion") == FaultConfig(diverted_trips=1)
    assert parse_faults("gaps, nan_current") == FaultConfig(
        time_gaps=2, time_gap_s=30.0, nan_current_runs=2, nan_current_s=5.0
    )
    every = parse_faults("all")
    assert every == parse_faults(",".join(FAULT_PRESETS))
    assert every.drop_drive_columns and every.hz20_stretches == 2
    assert every.duplicate_fraction == pytest.approx(0.002)


def test_route_pairs_all_and_repeats():
    assert [p.name for p in parse_route_pairs(["all"])] == list(ROUTE_PAIRS)
    assert [p.name for p in parse_route_pairs(["401", "401,BT"])] == ["401", "BT"]


def _detected_vs_truth(faults: FaultConfig, seed: int, trips: int, tmp_path):
    g = line_401()
    cfg = FleetConfig(
        routes=(g["401-A"], g["401-B"]),
        n_buses=1,
        n_days=1,
        trips_per_bus_day=trips,
        seed=seed,
        start_date="2026-01-12",
        faults=faults,
    )
    res = simulate_fleet(cfg)
    routes = RouteSet(
        tuple(routes_for_geometries(list(g.values()), tmp_path / "r.toml", 19000.0, "18m"))
    )
    table = table_from_frame(res.telemetry)
    out = {}
    for rid in ("401-A", "401-B"):
        records, _ = cut_trips(table, routes, rid)
        truth = res.truth[(res.truth["route_id"] == rid) & ~res.truth["diverted"]]
        out[rid] = (records, truth)
    return out


def test_engine_detects_every_simulated_401_trip(tmp_path):
    """The SYSTEM.md 4 geofences (401-B's stop zone: heading_range 5 deg) catch every
    simulated trip: same count, and the same energy within 2 % (the detector may start a
    trip later when the bus stops again inside the start zone, see the report)."""
    for rid, (records, truth) in _detected_vs_truth(FaultConfig(), 1, 8, tmp_path).items():
        assert len(records) == len(truth) == 4, rid
        for rec, (_, row) in zip(records, truth.iterrows(), strict=True):
            assert rec.measured_kwh == pytest.approx(row["battery_kwh"], rel=0.02), rid
            assert rec.length_m == pytest.approx(row["distance_m"], rel=0.01), rid


def test_diverted_trip_does_not_swallow_the_next(tmp_path):
    """Regression: a diverted trip that never reached its stop zone kept running (no
    profile -> 60 km / 3 h limits in cut_trips) and swallowed the next trips as one
    'complete' multi-trip record. Fixed by abandoning when the bus arms at another
    route's start and by the routes file's length_m limits."""
    # seed 5: the bus's 401-B trip 1 is diverted, trips 2..7 are normal
    found = _detected_vs_truth(FaultConfig(diverted_trips=1), 5, 8, tmp_path)
    for rid, (records, truth) in found.items():
        assert len(records) == len(truth), rid


def _simulate_bt(out, *extra):
    args = ["simulate", "--out", str(out), "--route", "BT", "--buses", "1", "--days", "1"]
    args += ["--trips-per-day", "2", "--format", "csv", "--seed", "3", *extra]
    return CliRunner().invoke(app, args, env={"BUSENERGY_PUBLIC_DATA": ""})


def test_public_data_option_rebuilds_the_same_routes(tmp_path, public_fixtures):
    # Packaged BT against BT built from raw OSM/SRTM files (the in-repository extracts):
    # the same bytes, so shipping processed geometry changed nothing.
    packaged = _simulate_bt(tmp_path / "packaged")
    rebuilt = _simulate_bt(tmp_path / "rebuilt", "--public-data", str(public_fixtures))
    assert packaged.exit_code == 0, packaged.output
    assert rebuilt.exit_code == 0, rebuilt.output
    for name in ("routes.toml", "ATTRIBUTION.txt"):
        assert (tmp_path / "packaged" / name).read_bytes() == (
            tmp_path / "rebuilt" / name
        ).read_bytes(), name
    # The same simulation to 1e-9: the geometry built from the raw files may differ in the
    # last bits on another machine (its maths library), and the simulated signals with it.
    for name in ("telemetry.csv", "truth.csv"):
        a = pd.read_csv(tmp_path / "packaged" / name)
        b = pd.read_csv(tmp_path / "rebuilt" / name)
        pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-9, atol=1e-9, obj=name)


def test_public_data_folder_without_the_files_is_a_clear_error(tmp_path):
    (tmp_path / "mine" / "osm").mkdir(parents=True)
    result = _simulate_bt(tmp_path / "out", "--public-data", str(tmp_path / "mine"))
    assert result.exit_code == 2
    assert "busenergy: error: OSM extract" in result.output
    assert "does not exist" in result.output


def test_version_comes_from_the_package_metadata():
    from importlib.metadata import version

    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output == f"busenergy {version('busenergy')}\n"


def test_route_pair_fleet_config_takes_the_pairs_routes_place_and_seeded_weather():
    """RoutePair.fleet_config (the benchmarks' simulations): the pair's two routes, its UTC
    offset, its climate with the simulation's seed, and the other fields as given."""
    pair = ROUTE_PAIRS["CNS-130"]
    cfg = pair.fleet_config(7, n_buses=2, n_days=3, start_date="2026-01-19", vehicle_prefix="x-")
    assert [g.route_id for g in cfg.routes] == list(pair.route_ids)
    assert cfg.utc_offset_h == pair.utc_offset_h == 10.0
    assert cfg.weather == pair.weather(7) and cfg.weather.seed == 7 == cfg.seed
    got = (cfg.n_buses, cfg.n_days, cfg.start_date, cfg.vehicle_prefix)
    assert got == (2, 3, "2026-01-19", "x-")

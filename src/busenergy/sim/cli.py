"""``busenergy simulate``: built-in route pairs, fault names, outputs and a summary.

The command's work lives here so that ``busenergy.cli`` stays a thin parser:
:func:`run_simulate` turns the command's options into one :class:`FleetConfig` per route
pair, runs :func:`simulate_fleet` with a rich progress bar, writes the telemetry and
ground truth (:func:`write_outputs`), the routes file and the data attribution, and
prints a summary.

Built-in route pairs (:data:`ROUTE_PAIRS`):

===========  =================================================  ====================
name         routes                                             made from
===========  =================================================  ====================
``401``      401-A, 401-B (the source's Eindhoven line 401)     hand-drawn path
``BT``       BT-A, BT-B (north of Bayreuth, OSM + SRTM)         OSM, SRTM
``CNS-130``  CNS-130-A, CNS-130-B (Sunbus Cairns 130, GTFS)     GTFS
``all``      every pair above
===========  =================================================  ====================

Every pair's geometry is package data (:mod:`busenergy.sim.geo.builtin`); with a public
data folder (``data_dir``, ``--public-data``) BT and CNS-130 are built from its raw files.

Each pair is simulated as its own fleet (own depot, climate and time zone: a bus never
"deadheads" from Eindhoven to Cairns), with ``buses`` buses per pair. With one pair the
vehicles are ``bus-000``, ``bus-001``, ...; with several, ``<pair>-bus-000``, ...
"""

from __future__ import annotations

import dataclasses
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from busenergy.errors import InputError, SimulationError
from busenergy.routes.config import Route
from busenergy.sim.faults import FaultConfig
from busenergy.sim.fleet import FleetConfig, SimResult, rich_progress, simulate_fleet, write_outputs
from busenergy.sim.geo.builtin import SYSTEM_MD_ZONES, bayreuth_routes, cairns_routes, line_401
from busenergy.sim.geo.routes_file import write_routes_file
from busenergy.sim.route_geometry import RouteGeometry
from busenergy.sim.vehicles import get_bus_type
from busenergy.sim.weather import WeatherModel


@dataclass(frozen=True)
class RoutePair:
    """A built-in pair of routes (both directions of one line) and its climate.

    Attributes
    ----------
    name : str
        Name on the command line (``--route``).
    route_ids : tuple of str
        Ids of its two routes, (A, B).
    needs_public_data : bool
        True when its geometry was made from public data (OSM, SRTM, GTFS): packaged,
        or rebuilt from a public data folder when one is given.
    climate : WeatherModel
        The place's weather (its ``seed`` is replaced by the simulation's).
    """

    name: str
    route_ids: tuple[str, str]
    needs_public_data: bool
    climate: WeatherModel

    @property
    def utc_offset_h(self) -> float:
        """Local time minus UTC of the place [h]."""
        return self.climate.utc_offset_h

    def geometries(self, data_dir: str | Path | None = None) -> dict[str, RouteGeometry]:
        """The pair's route geometries by id, in (A, B) order."""
        loaders: dict[str, Callable[[str | Path | None], dict[str, RouteGeometry]]] = {
            "401": lambda _d: line_401(),
            "BT": bayreuth_routes,
            "CNS-130": cairns_routes,
        }
        geoms = loaders[self.name](data_dir)
        return {rid: geoms[rid] for rid in self.route_ids}

    def weather(self, seed: int) -> WeatherModel:
        """The place's weather model for a seed."""
        return dataclasses.replace(self.climate, seed=seed)

    def fleet_config(self, seed: int, **fields: Any) -> FleetConfig:
        """A :class:`FleetConfig` of this pair's routes, place (UTC offset) and weather for
        ``seed``; ``fields`` are FleetConfig's other fields (``n_buses``, ``n_days``, ...)."""
        return FleetConfig(
            routes=tuple(self.geometries().values()),
            seed=seed,
            weather=self.weather(seed),
            utc_offset_h=self.utc_offset_h,
            **fields,
        )


#: Built-in route pairs by command-line name. Climates: Eindhoven (WeatherModel defaults),
#: Bayreuth (colder, more continental: DWD 1991-2020 normals, about 8.5 degC mean,
#: -0.5 degC January, 18 degC July), Cairns (tropical, southern hemisphere: BoM normals,
#: about 25 degC mean, coldest in July).
ROUTE_PAIRS: dict[str, RoutePair] = {
    "401": RoutePair("401", ("401-A", "401-B"), False, WeatherModel(0)),
    "BT": RoutePair(
        "BT",
        ("BT-A", "BT-B"),
        True,
        WeatherModel(0, mean_c=8.5, seasonal_amplitude_c=9.2, daily_amplitude_c=4.5),
    ),
    "CNS-130": RoutePair(
        "CNS-130",
        ("CNS-130-A", "CNS-130-B"),
        True,
        WeatherModel(
            0,
            mean_c=25.0,
            seasonal_amplitude_c=3.3,
            daily_amplitude_c=3.5,
            anomaly_sd_c=1.2,
            coldest_doy=200,
            utc_offset_h=10.0,
        ),
    ),
}

#: Route ids of every built-in route, in pair order.
BUILTIN_ROUTE_IDS: tuple[str, ...] = tuple(
    rid for pair in ROUTE_PAIRS.values() for rid in pair.route_ids
)

#: Fault names of ``--faults`` and what each turns on (moderate amounts per bus day).
FAULT_PRESETS: dict[str, dict[str, Any]] = {
    "high_rate": {"hz20_stretches": 2, "hz20_duration_s": 60.0},
    "duplicates": {"duplicate_fraction": 0.002},
    "gaps": {"time_gaps": 2, "time_gap_s": 30.0},
    "nan_current": {"nan_current_runs": 2, "nan_current_s": 5.0},
    "no_drivetrain": {"drop_drive_columns": True},
    "diversion": {"diverted_trips": 1},
    "detour": {"detour_trips": 1},
    "no_route_id": {"blank_route_ids": True},
    "wrong_route_id": {"wrong_route_ids": True},
    # (issue 12 point 2) the rear bellow sensor from the second day on (day 1)
    "bellow_drift": {"bellow_drift_kpa_per_day": 60.0, "bellow_fault_day": 1},
    "bellow_stuck": {"bellow_stuck": True, "bellow_fault_day": 1},
    "bellow_dead": {"bellow_dead": True, "bellow_fault_day": 1},
}

OUTPUT_FORMATS = ("csv", "parquet")

#: (issue 12 point 8) Spacing of the ``polyline`` (reference path) written into the routes
#: file of simulated routes: a 25 m chord of a 20 m radius bend is < 4 m off the road [m].
POLYLINE_STEP_M = 25.0


def parse_route_pairs(names: Sequence[str]) -> list[RoutePair]:
    """The route pairs named on the command line (``all`` = every pair), without repeats.

    Raises
    ------
    InputError
        For an unknown name; the message lists the valid ones.
    """
    valid = [*ROUTE_PAIRS, "all"]
    if not names:
        raise InputError(f"no route pair given; choose from {', '.join(valid)}")
    out: dict[str, RoutePair] = {}
    for raw in names:
        for name in (n.strip() for n in raw.split(",")):
            if not name:
                continue
            if name == "all":
                out.update(ROUTE_PAIRS)
            elif name in ROUTE_PAIRS:
                out[name] = ROUTE_PAIRS[name]
            else:
                raise InputError(
                    f"unknown route pair {name!r}; built-in route pairs: {', '.join(valid)}"
                )
    if not out:
        raise InputError(f"no route pair given; choose from {', '.join(valid)}")
    return list(out.values())


def parse_faults(spec: str) -> FaultConfig:
    """A :class:`FaultConfig` from comma-separated fault names (empty = no faults).

    Names are the keys of :data:`FAULT_PRESETS`, or ``all``.

    Raises
    ------
    InputError
        For an unknown name; the message lists the valid ones.
    """
    values: dict[str, Any] = {}
    for name in (n.strip() for n in spec.split(",")):
        if not name or name == "none":
            continue
        if name == "all":
            for preset in FAULT_PRESETS.values():
                values.update(preset)
        elif name in FAULT_PRESETS:
            values.update(FAULT_PRESETS[name])
        else:
            raise InputError(
                f"unknown fault {name!r}; valid faults: {', '.join([*FAULT_PRESETS, 'all'])}"
            )
    return FaultConfig(**values)


def builtin_geometry(route_id: str, data_dir: str | Path | None = None) -> RouteGeometry:
    """The built-in geometry of one route id (401-A, 401-B, BT-A, ...).

    Raises
    ------
    InputError
        For an id that is not built in; the message lists the built-in ids.
    """
    for pair in ROUTE_PAIRS.values():
        if route_id in pair.route_ids:
            return pair.geometries(data_dir)[route_id]
    raise InputError(
        f"route {route_id!r} has no built-in geometry; built-in routes: "
        f"{', '.join(BUILTIN_ROUTE_IDS)}; pass its geometry (a RouteGeometry) instead"
    )


def routes_for_geometries(
    geoms: Sequence[RouteGeometry],
    path: str | Path,
    unladen_mass_kg: float,
    bus_type: str,
) -> list[Route]:
    """Write the contract routes file for simulated routes; returns the routes.

    Line 401 gets exactly SYSTEM.md's zones (:data:`SYSTEM_MD_ZONES`); the others their
    computed zones (:func:`busenergy.sim.geo.route_from_geometry`). Every entry carries
    ``unladen_mass_kg`` [kg] and the optional keys ``bus_type``, ``length_m``, ``n_stops``,
    ``attribution`` and ``polyline`` (the reference path, :data:`POLYLINE_STEP_M`).
    """
    return write_routes_file(
        geoms,
        path,
        unladen_mass_kg,
        zones=SYSTEM_MD_ZONES,
        extra={"bus_type": bus_type},
        polyline_step_m=POLYLINE_STEP_M,
    )


def attribution_text(geoms: Sequence[RouteGeometry]) -> str:
    """The data credits of the routes (OSM / SRTM / GTFS, per ``SOURCES.md``), one per line."""
    lines = [
        "Data attribution for the simulated telemetry in this folder.",
        "The telemetry itself is synthetic (busenergy simulator); the route geometry it",
        "was driven on comes from:",
        "",
    ]
    by_text: dict[str, list[str]] = {}
    for g in geoms:
        by_text.setdefault(g.attribution or "(no attribution recorded)", []).append(g.route_id)
    for text, ids in by_text.items():
        lines.append(f"{', '.join(ids)}: {text}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class SimulateSummary:
    """What :func:`run_simulate` did.

    Attributes
    ----------
    result : SimResult
        Telemetry and truth of all pairs together.
    files : dict of str to Path
        Written files by name.
    routes : list of Route
        The routes written to ``routes.toml``.
    elapsed_s : float
        Wall-clock time of simulating and writing [s].
    """

    result: SimResult
    files: dict[str, Path]
    routes: list[Route]
    elapsed_s: float

    @property
    def n_rows(self) -> int:
        """Telemetry rows [1]."""
        return len(self.result.telemetry)

    @property
    def n_trips(self) -> int:
        """Trips in the ground truth [1]."""
        return len(self.result.truth)


def _combine(parts: list[SimResult]) -> SimResult:
    if len(parts) == 1:
        return parts[0]
    tel = pd.concat([p.telemetry for p in parts], ignore_index=True)
    for col in ("vehicle_id", "route_id"):
        tel[col] = tel[col].astype(str).astype("category")
    return SimResult(
        telemetry=tel,
        truth=pd.concat([p.truth for p in parts], ignore_index=True),
        routes=[r for p in parts for r in p.routes],
        elapsed_s=sum(p.elapsed_s for p in parts),
    )


def run_simulate(
    out_dir: str | Path,
    routes: list[str],
    buses: int,
    days: int,
    start_date: str,
    bus_type: str,
    seed: int,
    trips_per_day: int,
    faults: str,
    charger: bool,
    formats: tuple[str, ...],
    console: Any,
    data_dir: str | Path | None = None,
    load_variation: float = 0.0,
) -> SimulateSummary:
    """Simulate the named route pairs and write everything into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Folder for ``telemetry.csv`` / ``telemetry.parquet``, ``truth.csv``,
        ``routes.toml`` and ``ATTRIBUTION.txt`` (created when missing).
    routes : list of str
        Route pair names (:data:`ROUTE_PAIRS` keys or ``all``).
    buses : int
        Buses per route pair [1].
    days : int
        Consecutive service days [1].
    start_date : str
        First day, ISO ``YYYY-MM-DD``.
    bus_type : str
        ``12m`` or ``18m``.
    seed : int
        Root seed (same seed, same bytes).
    trips_per_day : int
        Trips per bus and day [1].
    faults : str
        Comma-separated fault names (:func:`parse_faults`).
    charger : bool
        Opportunity chargers at the terminals.
    formats : tuple of str
        ``csv`` and/or ``parquet``.
    console : rich.console.Console
        Where the summary is printed.
    data_dir : path, optional
        Public data folder to build BT and CNS-130 from (default: the packaged routes).
    load_variation : float
        (issue 12 point 2) Spread of the per-trip demand factor
        (:attr:`FleetConfig.load_variation`; 0: none) [1].

    Raises
    ------
    InputError
        For an unknown route pair, fault, format or bus type, before anything is written.
    SimulationError
        When a given public data folder lacks a file a pair needs, or the configuration
        cannot be run.
    """
    t0 = _time.perf_counter()
    pairs = parse_route_pairs(routes)
    fault_cfg = parse_faults(faults)
    bad = sorted(set(formats) - set(OUTPUT_FORMATS))
    if bad or not formats:
        raise InputError(
            f"unknown output format(s) {', '.join(bad) or '(none)'}; valid: csv, parquet "
            "(comma-separated)"
        )
    try:
        bus = get_bus_type(bus_type)
    except SimulationError as exc:  # names the known bus types
        raise InputError(str(exc)) from None
    geoms_by_pair = {p.name: p.geometries(data_dir) for p in pairs}
    parts: list[SimResult] = []
    for pair in pairs:
        geoms = geoms_by_pair[pair.name]
        cfg = FleetConfig(
            routes=tuple(geoms.values()),
            n_buses=buses,
            start_date=start_date,
            n_days=days,
            bus_type=bus_type,
            seed=seed,
            trips_per_bus_day=trips_per_day,
            charger_at_terminals=charger,
            faults=fault_cfg,
            utc_offset_h=pair.utc_offset_h,
            weather=pair.weather(seed),
            vehicle_prefix="bus-" if len(pairs) == 1 else f"{pair.name}-bus-",
            load_variation=load_variation,
        )
        with rich_progress(f"simulating {pair.name}: {buses} buses x {days} days") as cb:
            parts.append(simulate_fleet(cfg, progress=cb))
    result = _combine(parts)
    out = Path(out_dir)
    files = write_outputs(result, out, formats)
    all_geoms = [g for geoms in geoms_by_pair.values() for g in geoms.values()]
    routes_path = out / "routes.toml"
    written = routes_for_geometries(all_geoms, routes_path, bus.chassis.unladen_mass_kg, bus.name)
    files["routes.toml"] = routes_path
    attr = out / "ATTRIBUTION.txt"
    attr.write_text(attribution_text(all_geoms), encoding="utf-8")
    files["ATTRIBUTION.txt"] = attr
    summary = SimulateSummary(
        result=result, files=files, routes=written, elapsed_s=_time.perf_counter() - t0
    )
    _print_summary(summary, pairs, buses, days, bus.name, console)
    return summary


def _print_summary(
    s: SimulateSummary, pairs: list[RoutePair], buses: int, days: int, bus_type: str, console: Any
) -> None:
    truth = s.result.truth
    n_div = int(truth["diverted"].sum()) if len(truth) else 0
    console.print(
        f"simulated {', '.join(p.name for p in pairs)}: {buses} {bus_type} buses x {days} days "
        f"per pair, {s.n_rows:,} rows, {s.n_trips} trips"
        + (f" ({n_div} diverted)" if n_div else "")
        + f" in {s.result.elapsed_s:.1f} s ({s.elapsed_s:.1f} s with writing)",
        highlight=False,
    )
    for name, path in s.files.items():
        size = path.stat().st_size
        console.print(f"  {name:<18} {size / 1e6:8.2f} MB  {path}", highlight=False)


__all__ = [
    "BUILTIN_ROUTE_IDS",
    "FAULT_PRESETS",
    "OUTPUT_FORMATS",
    "ROUTE_PAIRS",
    "RoutePair",
    "SimulateSummary",
    "attribution_text",
    "builtin_geometry",
    "parse_faults",
    "parse_route_pairs",
    "routes_for_geometries",
    "run_simulate",
]

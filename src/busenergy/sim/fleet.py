"""The fleet simulator: configuration, one call per fleet, outputs and ground truth.

``simulate_fleet(config)`` runs every bus and day (each a continuous log at ``hz``),
returns the telemetry (CONTRACT.md "Telemetry CSV" columns, exact names) and the per-trip
ground truth in a separate frame. Randomness: ``SeedSequence(seed).spawn(n_buses)[bus]
.spawn(n_days)[day]`` then one child stream per topic, so the same seed gives the same
bytes, and bus 3 on day 0 does not change when more buses or days are added.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from busenergy.errors import SimulationError
from busenergy.sim.auxiliaries import AuxInputs, AuxTrace, simulate_aux
from busenergy.sim.battery import BatteryTrace, simulate_battery
from busenergy.sim.driver import DriverProfile, draw_driver
from busenergy.sim.faults import (
    FaultConfig,
    apply_faults,
    bellow_fault_kind,
    bellow_offset_kpa,
)
from busenergy.sim.people import PASSENGER_MASS_KG, bellow_pressures_kpa
from busenergy.sim.people import mass_kg as _mass_kg
from busenergy.sim.physics import DrivePower, drive_power
from busenergy.sim.route_geometry import RouteGeometry
from busenergy.sim.sensors import SensorConfig, gps_fix, jitter_times
from busenergy.sim.service import DayPlan, Timeline, _Builder, _trip_piece, build_day
from busenergy.sim.synthetic import offset_latlon
from busenergy.sim.vehicles import BusType, get_bus_type
from busenergy.sim.weather import WeatherModel
from busenergy.telemetry.columns import CSV_DECIMALS as COLUMN_CSV_DECIMALS

FloatArray = npt.NDArray[np.float64]

#: Telemetry columns in output order (CONTRACT.md).
TELEMETRY_COLUMNS: tuple[str, ...] = (
    "time",
    "vehicle_id",
    "route_id",
    "lat",
    "lon",
    "heading",
    "speed",
    "distance",
    "battery_voltage",
    "battery_current",
    "drive_voltage",
    "drive_current",
    "bellow_front",
    "bellow_rear",
    "bellow_middle",
    "ambient_temperature",
    "soc",
)
#: Ground-truth columns, one row per trip.
TRUTH_COLUMNS: tuple[str, ...] = (
    "vehicle_id",
    "route_id",
    "trip_index",
    "date",
    "start_time",
    "end_time",
    "duration_s",
    "distance_m",
    "battery_kwh",
    "drive_kwh",
    "aux_kwh",
    "mean_mass_kg",
    "mean_passengers",
    "mean_ambient_c",
    "driver_aggressiveness",
    "diverted",
    "detour_m",
    "departure_mass_kg",
    "load_factor",
    "bellow_fault",
    "bellow_offset_kpa",
)
#: Decimals per column when writing CSV (the frame keeps full precision).
CSV_DECIMALS = COLUMN_CSV_DECIMALS


@dataclass(frozen=True)
class FleetConfig:
    """What to simulate.

    Attributes
    ----------
    routes : tuple of RouteGeometry
        Routes in pairs (A, B); a bus alternates A, B, A, ... on one pair (switching to the
        next pair halfway through the day when there are several). An odd last route is
        driven in one direction with deadheads back.
    n_buses : int
        Buses in the fleet [1].
    start_date : str
        First service day, ISO ``YYYY-MM-DD`` (local date).
    n_days : int
        Consecutive days [1].
    bus_type : str or BusType
        Named bus type (``"12m"``, ``"18m"``) or a parameter set.
    seed : int
        Root seed.
    trips_per_bus_day : int
        Trips per bus per day [1].
    charger_at_terminals : bool
        Opportunity charging during layovers at the start terminals.
    faults : FaultConfig
        Faults to inject (all off by default).
    hz : float
        Sample rate of the logs [1/s].
    sensors : SensorConfig
        Normal sensor imperfections.
    first_departure_h : float
        Local hour when the first bus leaves the depot [h].
    headway_s : float
        Interval between the buses' depot departures [s].
    depot : tuple of float or None
        Depot (lat, lon); default 1.2 km south-east of the first route's start [deg].
    utc_offset_h : float
        Local time minus UTC [h].
    weather : WeatherModel or None
        Default: ``WeatherModel(seed)`` (Eindhoven-like).
    vehicle_prefix : str
        Vehicle ids are ``f"{vehicle_prefix}{i:03d}"``.
    load_variation : float
        (issue 12 point 2) Spread of a per-trip demand factor: each trip's boarding (at
        the start terminal and the stops) is scaled by ``exp(N(0, s) - s^2 / 2)`` (mean 1);
        0 (default): no factor, the same days as before [1].
    """

    routes: tuple[RouteGeometry, ...]
    n_buses: int = 20
    start_date: str = "2024-01-15"
    n_days: int = 1
    bus_type: str | BusType = "18m"
    seed: int = 0
    trips_per_bus_day: int = 8
    charger_at_terminals: bool = True
    faults: FaultConfig = field(default_factory=FaultConfig)
    hz: float = 10.0
    sensors: SensorConfig = field(default_factory=SensorConfig)
    first_departure_h: float = 6.0
    headway_s: float = 450.0
    depot: tuple[float, float] | None = None
    utc_offset_h: float = 1.0
    weather: WeatherModel | None = None
    vehicle_prefix: str = "bus-"
    load_variation: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "routes", tuple(self.routes))
        if not self.routes or not all(isinstance(r, RouteGeometry) for r in self.routes):
            raise SimulationError("FleetConfig.routes must be a non-empty tuple of RouteGeometry")
        ids = [r.route_id for r in self.routes]
        if len(set(ids)) != len(ids):
            raise SimulationError(f"FleetConfig.routes: duplicate route ids in {ids}")
        if not (1 <= self.n_buses <= 10000 and 1 <= self.n_days <= 3660):
            raise SimulationError("FleetConfig: n_buses must be 1..10000 and n_days 1..3660")
        if not (1 <= self.trips_per_bus_day <= 60):
            raise SimulationError("FleetConfig: trips_per_bus_day must be 1..60")
        if not (1.0 <= self.hz <= 50.0):
            raise SimulationError(f"FleetConfig: hz={self.hz} must be within 1..50")
        try:
            np.datetime64(self.start_date, "D")
        except ValueError:
            raise SimulationError(
                f"FleetConfig: start_date {self.start_date!r} is not an ISO date (YYYY-MM-DD)"
            ) from None
        if not (0.0 <= self.load_variation <= 2.0):
            raise SimulationError(
                f"FleetConfig: load_variation={self.load_variation} must be within 0..2"
            )
        if not (0.0 <= self.first_departure_h < 24.0):
            raise SimulationError("FleetConfig: first_departure_h must be in [0, 24)")
        get_bus_type(self.bus_type)

    @property
    def bus(self) -> BusType:
        """The bus type's parameters."""
        return get_bus_type(self.bus_type)

    @property
    def dt_s(self) -> float:
        """Sample interval [s]."""
        return 1.0 / self.hz


@dataclass(frozen=True)
class SimResult:
    """Result of :func:`simulate_fleet`.

    Attributes
    ----------
    telemetry : DataFrame
        TELEMETRY_COLUMNS (drive columns absent with ``drop_drive_columns``), rows in time
        order per vehicle, vehicles one after another.
    truth : DataFrame
        TRUTH_COLUMNS, one row per trip (never part of the telemetry).
    routes : list of RouteGeometry
        The routes driven.
    elapsed_s : float
        Wall-clock time of the simulation [s].
    """

    telemetry: pd.DataFrame
    truth: pd.DataFrame
    routes: list[RouteGeometry]
    elapsed_s: float = 0.0


@dataclass(frozen=True)
class EnergyTrace:
    """Energy-side signals of a timeline, shape (n,), indexed by sample.

    Attributes
    ----------
    ambient_c : Ambient temperature [degC].
    mass_kg : Vehicle mass [kg].
    drive : Drive-train powers.
    aux : Auxiliary powers.
    battery : Battery signals.
    drive_voltage_v, drive_current_a : At the traction inverter [V], [A].
    """

    ambient_c: FloatArray
    mass_kg: FloatArray
    drive: DrivePower
    aux: AuxTrace
    battery: BatteryTrace
    drive_voltage_v: FloatArray
    drive_current_a: FloatArray


def compute_energy(
    bus: BusType,
    tl: Timeline,
    ambient_c: FloatArray,
    solar: FloatArray,
    charging: npt.NDArray[np.bool_],
    rng: np.random.Generator,
    soc0_pct: float | None = None,
) -> EnergyTrace:
    """Physics, auxiliaries and battery for a timeline (all samples at once)."""
    m = _mass_kg(bus, tl.passengers)
    batt_temp = np.clip(20.0 + 0.3 * (ambient_c - 20.0), 10.0, 30.0)
    drv = drive_power(bus, m, tl.speed_m_s, tl.accel_m_s2, tl.grade, ambient_c)
    aux = simulate_aux(
        bus.aux,
        AuxInputs(
            speed_m_s=tl.speed_m_s,
            doors_open=tl.doors_open,
            kneeling=tl.kneeling,
            passengers=tl.passengers,
            ambient_c=ambient_c,
            friction_brake_power_w=drv.friction_brake_power_w,
            solar=solar,
        ),
        tl.dt_s,
        rng,
    )
    bat = simulate_battery(
        bus.battery, drv.drive_power_w + aux.total_w, charging, tl.dt_s, soc0_pct, batt_temp
    )
    # little regeneration into a nearly full battery: redo with the regen share reduced
    allowed = np.clip((99.0 - bat.soc_pct) / 3.0, 0.0, 1.0)
    if np.any(allowed < 1.0):
        drv = drive_power(
            bus, m, tl.speed_m_s, tl.accel_m_s2, tl.grade, ambient_c, regen_allowed=allowed
        )
        bat = simulate_battery(
            bus.battery, drv.drive_power_w + aux.total_w, charging, tl.dt_s, soc0_pct, batt_temp
        )
    # drive-train measuring point: a small cable drop from the battery voltage
    i_approx = drv.drive_power_w / bat.voltage_v
    v_drive = bat.voltage_v - bus.battery.cable_resistance_ohm * i_approx
    i_drive = drv.drive_power_w / v_drive
    return EnergyTrace(
        ambient_c=ambient_c,
        mass_kg=m,
        drive=drv,
        aux=aux,
        battery=bat,
        drive_voltage_v=np.asarray(v_drive, dtype=float),
        drive_current_a=np.asarray(i_drive, dtype=float),
    )


def _trip_sequence(
    routes: tuple[RouteGeometry, ...], bus_index: int, n_trips: int
) -> tuple[RouteGeometry, ...]:
    pairs = [routes[i : i + 2] for i in range(0, len(routes), 2)]
    p = bus_index % len(pairs)
    seq = []
    for k in range(n_trips):
        pair = (
            pairs[p]
            if (len(pairs) == 1 or k < n_trips // 2 or n_trips < 4)
            else pairs[(p + 1) % len(pairs)]
        )
        kk = k if (len(pairs) == 1 or k < n_trips // 2 or n_trips < 4) else k - n_trips // 2
        seq.append(pair[kk % len(pair)])
    return tuple(seq)


def _epoch_midnight(cfg: FleetConfig, day: int) -> float:
    d = np.datetime64(cfg.start_date, "D") + np.timedelta64(day, "D")
    return float(d.astype("datetime64[s]").astype(np.int64)) - cfg.utc_offset_h * 3600.0


@dataclass(frozen=True)
class BusDay:
    """One bus day: telemetry columns, truth rows and the internals (for tests)."""

    columns: dict[str, npt.NDArray[Any]]
    truth: list[dict[str, Any]]
    timeline: Timeline
    energy: EnergyTrace
    time_s: FloatArray
    driver: DriverProfile


def simulate_bus_day(cfg: FleetConfig, bus_index: int, day: int) -> BusDay:
    """Simulate one bus on one day (see :func:`simulate_fleet`)."""
    bus = cfg.bus
    ss = np.random.SeedSequence(cfg.seed).spawn(bus_index + 1)[bus_index].spawn(day + 1)[day]
    (r_plan, r_day, r_aux, r_sens, r_bellow, r_fault) = (
        np.random.default_rng(s) for s in ss.spawn(6)
    )
    vid = f"{cfg.vehicle_prefix}{bus_index:03d}"
    first = cfg.routes[0]
    if cfg.depot is None:
        dlat, dlon = offset_latlon(float(first.lat_deg[0]), float(first.lon_deg[0]), 800.0, -900.0)
        depot = (float(dlat), float(dlon))
    else:
        depot = cfg.depot
    trips = _trip_sequence(cfg.routes, bus_index, cfg.trips_per_bus_day)
    n_div = min(cfg.faults.diverted_trips, max(0, len(trips) - 1))
    diverted = (
        frozenset(
            int(i) for i in r_plan.choice(np.arange(1, len(trips)), size=n_div, replace=False)
        )
        if n_div
        else frozenset()
    )
    driver = draw_driver(r_plan)
    # (issue 12 point 8) detours drawn after everything else, so that a day with detours
    # is the same day as without them up to the first detour
    n_det = min(cfg.faults.detour_trips, max(0, len(trips) - 1 - n_div))
    detours: tuple[tuple[int, float], ...] = ()
    if n_det:
        pick = r_plan.choice(
            np.array([k for k in range(1, len(trips)) if k not in diverted]),
            size=n_det,
            replace=False,
        )
        detours = tuple(
            sorted((int(k), float(r_plan.uniform(0.3, 0.55))) for k in pick)
        )
    start_s = cfg.first_departure_h * 3600.0 + bus_index * cfg.headway_s
    # (issue 12 point 2) per-trip demand factors from a stream of their own (drawn only
    # when asked for: without them the day is the same as before)
    factors: tuple[float, ...] = ()
    if cfg.load_variation > 0.0:
        r_load = np.random.default_rng(ss.spawn(1)[0])
        s = cfg.load_variation
        factors = tuple(
            float(x) for x in np.exp(r_load.normal(-0.5 * s * s, s, size=len(trips)))
        )
    plan = DayPlan(
        trips=trips,
        depot_lat=depot[0],
        depot_lon=depot[1],
        start_s=start_s,
        diverted=diverted,
        charger=cfg.charger_at_terminals,
        detours=detours,
        load_factors=factors,
    )
    tl = build_day(bus, plan, driver, r_day, cfg.dt_s)
    t = np.asarray(
        _epoch_midnight(cfg, day) + start_s + np.arange(tl.n) * cfg.dt_s, dtype=np.float64
    )
    weather = cfg.weather or WeatherModel(cfg.seed, utc_offset_h=cfg.utc_offset_h)
    ambient = weather.temperature_c(t)
    solar = weather.solar_factor(t)
    charging = tl.charge_ok & (tl.speed_m_s == 0) & cfg.charger_at_terminals
    en = compute_energy(bus, tl, ambient, solar, charging, r_aux)
    soc = en.battery.soc_pct
    if soc.min() < 0.0:
        raise SimulationError(
            f"{vid} day {day}: the battery ran empty (SoC {soc.min():.1f} %); enable "
            "charger_at_terminals, reduce trips_per_bus_day or use a bus type with more battery"
        )
    # ground truth per trip, before sensors and faults
    dt = cfg.dt_s
    rows = []
    date = str(np.datetime64(cfg.start_date, "D") + np.timedelta64(day, "D"))
    bellow_fault, bellow_offset = bellow_fault_truth(cfg.faults, day, t, tl)
    for tr in tl.trips:
        a, b = tr.start_index, tr.end_index
        rows.append(
            {
                "vehicle_id": vid,
                "route_id": tr.route_id,
                "trip_index": tr.trip_index,
                "date": date,
                "start_time": float(t[a]),
                "end_time": float(t[a] + (b - a) * dt),
                "duration_s": (b - a) * dt,
                "distance_m": float(tl.distance_m[b] - tl.distance_m[a])
                if b < tl.n
                else float(tl.distance_m[-1] - tl.distance_m[a]),
                "battery_kwh": float(en.battery.power_w[a:b].sum() * dt / 3.6e6),
                "drive_kwh": float(en.drive.drive_power_w[a:b].sum() * dt / 3.6e6),
                "aux_kwh": float(en.aux.total_w[a:b].sum() * dt / 3.6e6),
                "mean_mass_kg": float(en.mass_kg[a:b].mean()),
                "mean_passengers": float(tl.passengers[a:b].mean()),
                "mean_ambient_c": float(ambient[a:b].mean()),
                "driver_aggressiveness": driver.aggressiveness,
                "diverted": tr.diverted,
                "detour_m": tr.detour_m,
                "departure_mass_kg": float(en.mass_kg[a]),
                "load_factor": factors[tr.trip_index] if factors else 1.0,
                "bellow_fault": bellow_fault,
                "bellow_offset_kpa": float(bellow_offset[a]) if bellow_fault else 0.0,
            }
        )
    # sensors
    protected = np.zeros(tl.n, bool)
    w0, w1 = int(60.0 / dt), int(60.0 / dt)
    for tr in tl.trips:
        protected[max(0, tr.start_index - w0) : tr.start_index + w1] = True
        protected[max(0, tr.end_index - w0) : tr.end_index + w1] = True
    lat, lon, head = gps_fix(
        tl.lat_deg, tl.lon_deg, tl.heading_deg, tl.speed_m_s, dt, cfg.sensors, r_sens, protected
    )
    front, rear, middle = bellow_pressures_kpa(
        bus, tl.passengers, tl.accel_m_s2, tl.kneeling, r_bellow
    )
    route_codes_global = np.array(
        [cfg_route_index(cfg, rid) for rid in tl.route_ids] + [-1], dtype=np.int16
    )[tl.route_code]
    if cfg.faults.blank_route_ids:
        # (issue 12 point 8) no route id at all: the engine must recognise the route
        route_codes_global = np.full_like(route_codes_global, -1)
    elif cfg.faults.wrong_route_ids and len(cfg.routes) > 1:
        # (issue 12 point 8) every trip names another of the fleet's routes
        route_codes_global = np.where(
            route_codes_global >= 0, (route_codes_global + 1) % len(cfg.routes), -1
        ).astype(np.int16)
    cols: dict[str, npt.NDArray[Any]] = {
        "time": jitter_times(t, cfg.sensors, r_sens),
        "vehicle_id": np.full(tl.n, bus_index, np.int32),
        "route_id": route_codes_global,
        "lat": lat,
        "lon": lon,
        "heading": head,
        "speed": tl.speed_m_s,
        "distance": tl.distance_m,
        "battery_voltage": en.battery.voltage_v,
        "battery_current": en.battery.current_a,
        "drive_voltage": en.drive_voltage_v,
        "drive_current": en.drive_current_a,
        "bellow_front": front,
        "bellow_rear": rear,
        "bellow_middle": middle,
        "ambient_temperature": ambient,
        "soc": soc,
    }
    if cfg.faults.any:
        cols = apply_faults(cols, cfg.faults, dt, r_fault, day=day)
    return BusDay(columns=cols, truth=rows, timeline=tl, energy=en, time_s=t, driver=driver)


def bellow_fault_truth(
    faults: FaultConfig, day: int, t: FloatArray, tl: Timeline
) -> tuple[str, FloatArray]:
    """(issue 12 point 2) The rear bellow sensor's fault on this day (``""``, ``drift``,
    ``stuck`` or ``dead``) and its offset from the true pressure per sample (drift; NaN
    for a dead sensor, 0 otherwise) [kPa]."""
    kind = bellow_fault_kind(faults, day)
    off = bellow_offset_kpa(faults, day, t) if kind == "drift" else np.zeros(tl.n)
    if kind == "dead":
        off = np.full(tl.n, np.nan)
    return kind, off


def cfg_route_index(cfg: FleetConfig, route_id: str) -> int:
    """Index of a route id among the config's routes; -1 for deadhead/diversion paths."""
    for i, r in enumerate(cfg.routes):
        if r.route_id == route_id:
            return i
    return -1


ProgressCallback = Callable[[int, int], None]


def simulate_fleet(config: FleetConfig, progress: ProgressCallback | None = None) -> SimResult:
    """Simulate every bus on every day.

    Parameters
    ----------
    progress : Called as ``progress(done, total)`` after each bus day (see
        :func:`rich_progress`).
    """
    t0 = _time.perf_counter()
    parts: list[dict[str, npt.NDArray[Any]]] = []
    truth: list[dict[str, Any]] = []
    total = config.n_buses * config.n_days
    done = 0
    for b in range(config.n_buses):
        for d in range(config.n_days):
            bd = simulate_bus_day(config, b, d)
            parts.append(bd.columns)
            truth.extend(bd.truth)
            done += 1
            if progress is not None:
                progress(done, total)
    keys = [c for c in TELEMETRY_COLUMNS if c in parts[0]]
    data: dict[str, Any] = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    vids = [f"{config.vehicle_prefix}{i:03d}" for i in range(config.n_buses)]
    data["vehicle_id"] = pd.Categorical.from_codes(data["vehicle_id"], categories=vids)
    data["route_id"] = pd.Categorical.from_codes(
        data["route_id"].astype(np.int64), categories=[r.route_id for r in config.routes]
    )
    telemetry = pd.DataFrame(data, columns=keys)
    truth_df = pd.DataFrame(truth, columns=list(TRUTH_COLUMNS))
    return SimResult(
        telemetry=telemetry,
        truth=truth_df,
        routes=list(config.routes),
        elapsed_s=_time.perf_counter() - t0,
    )


def rich_progress(description: str = "simulating bus days") -> Any:
    """A context manager yielding a progress callback drawn with rich.

    ``with rich_progress() as cb: simulate_fleet(cfg, progress=cb)``
    """
    from contextlib import contextmanager

    from rich.progress import Progress

    @contextmanager
    def _cm() -> Any:
        with Progress() as prog:
            task = prog.add_task(description, total=None)

            def cb(done: int, total: int) -> None:
                prog.update(task, completed=done, total=total)

            yield cb

    return _cm()


def telemetry_for_csv(telemetry: pd.DataFrame) -> pd.DataFrame:
    """A copy rounded per :data:`CSV_DECIMALS` (compact, deterministic CSV)."""
    out = telemetry.copy()
    for c, dec in CSV_DECIMALS.items():
        if c in out:
            out[c] = out[c].round(dec)
    return out


def write_outputs(
    result: SimResult, out_dir: str | Path, formats: Sequence[str] = ("csv", "parquet")
) -> dict[str, Path]:
    """Write ``telemetry.csv`` / ``telemetry.parquet`` (same columns) and ``truth.csv``.

    Returns the written paths by name.
    """
    unknown = set(formats) - {"csv", "parquet"}
    if unknown:
        raise SimulationError(f"unknown output formats {sorted(unknown)}; known: csv, parquet")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    if "csv" in formats:
        p = out / "telemetry.csv"
        telemetry_for_csv(result.telemetry).to_csv(p, index=False, lineterminator="\n")
        paths["telemetry.csv"] = p
    if "parquet" in formats:
        p = out / "telemetry.parquet"
        result.telemetry.to_parquet(p, index=False, compression="zstd")
        paths["telemetry.parquet"] = p
    p = out / "truth.csv"
    result.truth.to_csv(p, index=False, lineterminator="\n")
    paths["truth.csv"] = p
    return paths


@dataclass(frozen=True)
class TripSimulation:
    """One simulated trip, shape (n,), indexed by sample (sample i covers [t, t + dt)).

    Attributes
    ----------
    time_s : From departure [s].
    distance_m, speed_m_s, accel_m_s2, grade : Kinematics along the route [m], [m/s],
        [m/s^2], [1].
    mass_kg : Vehicle mass [kg].
    drive_power_w, aux_power_w, battery_power_w : Powers [W].
    battery_voltage_v, battery_current_a, soc_pct : Battery [V], [A], [%].
    ambient_c : Ambient temperature [degC].
    """

    time_s: FloatArray
    distance_m: FloatArray
    speed_m_s: FloatArray
    accel_m_s2: FloatArray
    grade: FloatArray
    mass_kg: FloatArray
    drive_power_w: FloatArray
    aux_power_w: FloatArray
    battery_power_w: FloatArray
    battery_voltage_v: FloatArray
    battery_current_a: FloatArray
    soc_pct: FloatArray
    ambient_c: FloatArray

    def energy_kwh(self, which: str = "battery") -> float:
        """Trip energy of ``battery``, ``drive`` or ``aux`` [kWh]."""
        p = {"battery": self.battery_power_w, "drive": self.drive_power_w, "aux": self.aux_power_w}[
            which
        ]
        dt = float(self.time_s[1] - self.time_s[0]) if len(self.time_s) > 1 else 0.0
        return float(p.sum() * dt / 3.6e6)


def simulate_trip(
    geometry: RouteGeometry,
    bus_type: str | BusType = "18m",
    mass_kg: float | None = None,
    ambient_c: float = 10.0,
    seed: int = 0,
    hz: float = 10.0,
    hour: float = 11.0,
    driver: DriverProfile | None = None,
    solar: float = 0.3,
) -> TripSimulation:
    """Simulate one trip of ``geometry`` from departure to arrival, at a fixed mass.

    Stops, signals and queues are drawn as in a service day (hour ``hour``); the mass is
    held at ``mass_kg`` (default: unladen + driver + 30 passengers).
    """
    bus = get_bus_type(bus_type)
    if not (1.0 <= hz <= 50.0):
        raise SimulationError(f"simulate_trip: hz={hz} must be within 1..50")
    r_drv, r_trip, r_aux = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    drv = driver or draw_driver(r_drv)
    b = _Builder(dt_s=1.0 / hz, route_ids=[])
    _trip_piece(b, bus, geometry, geometry.route_id, hour, drv, r_trip, 20, [], False)
    tl = b.build()
    pax_fixed = (
        30.0 if mass_kg is None else (mass_kg - float(_mass_kg(bus, 0.0))) / PASSENGER_MASS_KG
    )
    if pax_fixed < 0:
        raise SimulationError("simulate_trip: mass_kg is below the unladen mass + driver")
    tl.passengers = np.full(tl.n, pax_fixed)
    amb = np.full(tl.n, float(ambient_c))
    en = compute_energy(bus, tl, amb, np.full(tl.n, solar), np.zeros(tl.n, bool), r_aux)
    return TripSimulation(
        time_s=np.arange(tl.n) / hz,
        distance_m=tl.distance_m - tl.distance_m[0],
        speed_m_s=tl.speed_m_s,
        accel_m_s2=tl.accel_m_s2,
        grade=tl.grade,
        mass_kg=en.mass_kg,
        drive_power_w=en.drive.drive_power_w,
        aux_power_w=en.aux.total_w,
        battery_power_w=en.battery.power_w,
        battery_voltage_v=en.battery.voltage_v,
        battery_current_a=en.battery.current_a,
        soc_pct=en.battery.soc_pct,
        ambient_c=amb,
    )

"""Prior reference profiles: a route with no history gets a profile from its geometry.

:func:`build_prior_profile` simulates single trips of the route (:func:`simulate_trip`)
over a spread of passenger loads, a year's ambient temperatures, hours of the day and
drivers, turns each into a :class:`~busenergy.profiles.TripRecord` and averages them
with :func:`~busenergy.profiles.build_base_profile` into a profile of kind ``prior``.
The engine uses it like a base profile until real trips have been learned.

Randomness: ``SeedSequence(seed)`` spawns one child for the strata and one per trip, so
the same seed and trip count give the same profile (the strata depend on the count).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from busenergy.errors import InputError, SimulationError
from busenergy.profiles.build import TripRecord, build_base_profile
from busenergy.profiles.profile import RouteProfile
from busenergy.routes.config import Route
from busenergy.sim.cli import BUILTIN_ROUTE_IDS, ROUTE_PAIRS, builtin_geometry
from busenergy.sim.driver import DriverProfile, draw_driver
from busenergy.sim.fleet import TripSimulation, simulate_trip
from busenergy.sim.people import DRIVER_MASS_KG, PASSENGER_MASS_KG
from busenergy.sim.route_geometry import RouteGeometry
from busenergy.sim.vehicles import BusType, get_bus_type
from busenergy.sim.weather import WeatherModel

FloatArray = npt.NDArray[np.float64]

#: Sample rate of the simulated trips [1/s].
PRIOR_HZ = 10.0

#: Range of the passenger load as a share of the bus's capacity [1].
LOAD_SHARE_RANGE = (0.05, 0.6)

#: Range of the departure hours of the simulated trips (local time) [h].
HOUR_RANGE = (6.0, 22.0)


@dataclass(frozen=True)
class PriorTripConditions:
    """The conditions of one simulated prior trip.

    Attributes
    ----------
    mass_kg : float
        Vehicle mass with driver and passengers [kg].
    ambient_c : float
        Ambient temperature [degC].
    hour : float
        Local departure hour [h].
    solar : float
        Solar gain factor [1].
    aggressiveness : float
        Driver aggressiveness, 0 (calm) .. 1 (sporty) [1].
    seed : int
        Seed of the trip's stops, signals and auxiliaries [1].
    """

    mass_kg: float
    ambient_c: float
    hour: float
    solar: float
    aggressiveness: float
    seed: int


def _weather_for(route_id: str, seed: int) -> WeatherModel:
    for pair in ROUTE_PAIRS.values():
        if route_id in pair.route_ids:
            return pair.weather(seed)
    return WeatherModel(seed)


def prior_conditions(
    route_id: str, bus: BusType, n_trips: int, seed: int
) -> list[PriorTripConditions]:
    """Conditions of the ``n_trips`` simulated trips: stratified over load, day of the
    year and hour (each trip its own stratum, shuffled), with a random driver each.

    The temperature comes from the route's climate (a built-in pair's, else Eindhoven's
    :class:`WeatherModel`) on evenly spread days of 2025.
    """
    root = np.random.SeedSequence(seed)
    children = root.spawn(n_trips + 1)
    rng = np.random.default_rng(children[0])
    weather = _weather_for(route_id, seed)
    u_load, u_day, u_hour = (
        (rng.permutation(n_trips) + rng.random(n_trips)) / n_trips for _ in range(3)
    )
    lo, hi = LOAD_SHARE_RANGE
    h0, h1 = HOUR_RANGE
    out = []
    for k in range(n_trips):
        pax = round((lo + (hi - lo) * u_load[k]) * bus.capacity_passengers)
        hour = h0 + (h1 - h0) * u_hour[k]
        day = np.datetime64("2025-01-01") + np.timedelta64(int(u_day[k] * 365), "D")
        epoch = (
            float(day.astype("datetime64[s]").astype(np.int64))
            + hour * 3600.0
            - weather.utc_offset_h * 3600.0
        )
        trip_rng = np.random.default_rng(children[k + 1])
        driver = draw_driver(trip_rng)
        out.append(
            PriorTripConditions(
                mass_kg=bus.chassis.unladen_mass_kg + DRIVER_MASS_KG + PASSENGER_MASS_KG * pax,
                ambient_c=float(weather.temperature_c(epoch)),
                hour=float(hour),
                solar=float(weather.solar_factor(epoch)),
                aggressiveness=driver.aggressiveness,
                seed=int(trip_rng.integers(0, 2**31 - 1)),
            )
        )
    return out


def trip_record(
    sim: TripSimulation, route_id: str, trip_id: str, mass_kg: float, vehicle_id: str = "prior"
) -> TripRecord:
    """A :class:`TripRecord` from a simulated trip.

    Sample i of the simulation covers [t_i, t_i + dt); the record has one point more, at
    the end of the last sample, so its cumulative energies total exactly the trip's
    energies (``sim.energy_kwh``).

    Parameters
    ----------
    sim : TripSimulation
        The simulated trip.
    route_id, trip_id, vehicle_id : str
        Identifiers of the record.
    mass_kg : float
        Mass the profile's RCI is computed with (the route's unladen mass) [kg].
    """
    n = len(sim.time_s)
    dt = float(sim.time_s[1] - sim.time_s[0]) if n > 1 else 1.0 / PRIOR_HZ
    time_s = np.arange(n + 1, dtype=np.float64) * dt
    distance_m = np.append(sim.distance_m, sim.distance_m[-1] + max(0.0, sim.speed_m_s[-1]) * dt)

    def cumulative(power_w: FloatArray) -> FloatArray:
        return np.concatenate(([0.0], np.cumsum(power_w * dt)))

    return TripRecord(
        time_s=time_s,
        distance_m=distance_m,
        drive_energy_j=cumulative(sim.drive_power_w),
        aux_energy_j=cumulative(sim.aux_power_w),
        battery_energy_j=cumulative(sim.battery_power_w),
        route_id=route_id,
        vehicle_id=vehicle_id,
        trip_id=trip_id,
        mass_kg=mass_kg,
    )


def build_prior_profile(
    route: Route,
    bus_type: str = "18m",
    n_trips: int = 16,
    seed: int = 1,
    geometry: RouteGeometry | None = None,
    data_dir: str | Path | None = None,
) -> RouteProfile:
    """A prior reference profile of ``route`` from simulated trips of its geometry.

    Parameters
    ----------
    route : Route
        The route (its id picks the built-in geometry; its ``reference_mass_kg``, unladen
        mass plus mean load, is the profile's reference mass m0; each simulated trip's RCI
        is per kg of its own simulated mass, issue 12 point 1) [kg].
    bus_type : str
        Bus type that drives the simulated trips (``12m``, ``18m``).
    n_trips : int
        Simulated trips to average, 1..200 [1].
    seed : int
        Seed; the same seed gives the same profile.
    geometry : RouteGeometry, optional
        The route's geometry; default the built-in one of ``route.id``.
    data_dir : path, optional
        Public data folder for the BT and CNS-130 geometries.

    Returns
    -------
    RouteProfile
        Kind ``prior``; provenance names the source, bus type, trip count, seed and the
        geometry's attribution.

    Raises
    ------
    InputError
        For an unknown bus type, a trip count out of range, or a route with no built-in
        geometry and none given (the message lists the built-in ids).
    """
    try:
        bus = get_bus_type(bus_type)
    except SimulationError as exc:  # names the known bus types
        raise InputError(str(exc)) from None
    if not (isinstance(n_trips, int) and 1 <= n_trips <= 200):
        raise InputError(f"n_trips must be an integer in 1..200, got {n_trips!r}")
    if geometry is None:
        if route.id not in BUILTIN_ROUTE_IDS:
            raise InputError(
                f"route {route.id!r} has no built-in geometry (built-in routes: "
                f"{', '.join(BUILTIN_ROUTE_IDS)}); pass its geometry to build a prior profile"
            )
        geometry = builtin_geometry(route.id, data_dir)
    records = []
    for k, c in enumerate(prior_conditions(route.id, bus, n_trips, seed)):
        sim = simulate_trip(
            geometry,
            bus_type=bus,
            mass_kg=c.mass_kg,
            ambient_c=c.ambient_c,
            seed=c.seed,
            hz=PRIOR_HZ,
            hour=c.hour,
            driver=DriverProfile.from_aggressiveness(c.aggressiveness),
            solar=c.solar,
        )
        records.append(trip_record(sim, route.id, f"prior-{seed}-{k:03d}", c.mass_kg))
    result = build_base_profile(
        records,
        route_id=route.id,
        unladen_mass_kg=route.reference_mass_kg,
        kind="prior",
        provenance={
            "source": "busenergy profile prior",
            "bus_type": bus.name,
            "n_trips": n_trips,
            "seed": seed,
            "geometry": geometry.route_id,
            "geometry_length_m": round(geometry.length_m, 1),
            "attribution": geometry.attribution,
        },
    )
    return result.profile


__all__ = ["PriorTripConditions", "build_prior_profile", "prior_conditions", "trip_record"]

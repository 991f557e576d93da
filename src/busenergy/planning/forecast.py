"""State of charge at the end of each remaining leg of a bus's block (issue 12 point 7).

From the SoC now, each remaining leg takes, in order:

- the **running trip** (when the bus is on one): what the engine still expects,
  ``projected_kwh - measured_kwh`` of its latest prediction (never below 0);
- for each **planned trip**: the pre-trip estimate from the route's reference profile,
  ``mass_kg * drive_kwh_per_kg + aux_energy(planned duration)`` (the normative drive energy
  at the profile's reference mass, the auxiliaries over the *planned* duration, growing with the
  profile's mean auxiliary power past the reference duration);
- the **deadhead** before a leg: ``deadhead_km * kWh/km`` (a setting, else the mean
  kWh/km of the route's energy map at the same mass);
- the **layover** before a leg: auxiliary power x standing time (a setting, else the
  route profile's mean auxiliary power).

SoC falls by ``100 * energy_kwh / capacity_kwh`` percent points.

**What the bus did today.** Two figures learned from the bus's finished trips correct the
planned legs (the live service passes them; 1 and the nameplate when it has none):
``energy_factor`` (:func:`day_factor`), measured over normative energy of its trips today,
shrunk towards 1 (a winter-trained profile on a summer day, a heavy load pattern), and the
battery energy per 100 % of its SoC gauge (:func:`soc_capacity_kwh`), which is not the
nameplate when the gauge counts charge through the pack's losses.

**Uncertainty band.** Past complete trips of a route give the spread of the measured energy
around the normative one, ``r = measured / normative - 1``; its 5 % and 95 % quantiles
(``band`` = 0.9) scale each planned leg's energy to a low and a high value. The legs of one
bus on one day share their causes (weather, driver, load pattern), so the band is added up
as fully correlated: the SoC band at the end of leg k is the SoC with every leg so far at
its low (resp. high) energy. Fewer than ``min_trips`` past trips: ``+-default_spread``. The
running trip's band is the engine's own 90 % interval when the prediction carries one, else
the route's spread on what is left.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from busenergy.errors import BusEnergyError, InputError, ProfileError
from busenergy.planning.schedule import Block, PlannedLeg
from busenergy.profiles.profile import RouteProfile
from busenergy.records import Prediction, ProfileStore, TripSummary, choose_profile
from busenergy.routes.config import RouteSet

#: Flags a leg may carry.
LEG_FLAGS: tuple[str, ...] = ("no_profile", "no_soc")


@dataclass(frozen=True)
class PlanSettings:
    """How a block is forecast and when a re-scheduling message is raised.

    Attributes
    ----------
    capacity_kwh : float
        Usable battery energy from 0 to 100 % SoC [kWh].
    reserve_pct : float
        SoC that must remain at every leg's end; below it a message is raised [%].
    deadhead_kwh_per_km : float or None
        Energy of empty driving; None: the mean of the next route's energy map [kWh/km].
    layover_aux_w : float or None
        Auxiliary power while standing; None: the route profile's mean auxiliary power [W].
    band : float
        Central share of past trips' spread the band covers (0.9: 5 % to 95 %) [0..1].
    min_trips : int
        Past trips of a route needed to use their spread [1].
    default_spread : float
        Relative half-width of the band with fewer trips [1].
    """

    capacity_kwh: float
    reserve_pct: float = 20.0
    deadhead_kwh_per_km: float | None = None
    layover_aux_w: float | None = None
    band: float = 0.9
    min_trips: int = 5
    default_spread: float = 0.10

    def __post_init__(self) -> None:
        if not (math.isfinite(self.capacity_kwh) and self.capacity_kwh > 0):
            raise InputError(
                f"battery capacity must be > 0 kWh, got {self.capacity_kwh}; give "
                "--capacity-kwh or battery_capacity_kwh in the routes file"
            )
        if not (0.0 <= self.reserve_pct < 100.0):
            raise InputError(f"reserve must be in 0..100 %, got {self.reserve_pct}")
        for name in ("deadhead_kwh_per_km", "layover_aux_w"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be >= 0 or unset, got {v}")
        if not (0.0 < self.band < 1.0):
            raise InputError(f"band must be in (0, 1), got {self.band}")
        if self.min_trips < 1:
            raise InputError(f"min_trips must be >= 1, got {self.min_trips}")
        if not (0.0 <= self.default_spread < 1.0):
            raise InputError(f"default_spread must be in [0, 1), got {self.default_spread}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        return {
            "capacity_kwh": self.capacity_kwh,
            "reserve_pct": self.reserve_pct,
            "deadhead_kwh_per_km": self.deadhead_kwh_per_km,
            "layover_aux_w": self.layover_aux_w,
            "band": self.band,
            "min_trips": self.min_trips,
            "default_spread": self.default_spread,
        }


@dataclass(frozen=True)
class Spread:
    """Relative spread of past trips' measured energy around the normative one.

    Attributes
    ----------
    low, high : float
        Quantiles of ``measured / normative - 1`` (low <= 0 <= high not required) [1].
    n_trips : int
        Trips they come from (0: the default spread) [1].
    """

    low: float
    high: float
    n_trips: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low <= self.high):
            raise InputError(f"spread needs finite low <= high, got {self.low}, {self.high}")
        if self.low <= -1.0:
            raise InputError(f"spread low must be > -1, got {self.low}")


def soc_capacity_kwh(
    energy_kwh: Iterable[float], soc_drop_pct: Iterable[float], min_drop_pct: float = 2.0
) -> float | None:
    """Battery energy per 100 % of the SoC gauge, learned from trips (issue 12 point 7).

    A gauge that counts charge (Ah), or a pack whose usable energy is not its nameplate,
    moves by more or less than ``100 * kWh / nameplate`` per trip; the ratio of the trips'
    measured battery energy to their SoC drop is what converts the forecast's kWh into the
    gauge's percent: ``100 * sum(energy_kwh) / sum(soc_drop_pct)``. Pairs with a non-finite
    value or a drop <= 0 are left out; None when the drops add up to less than
    ``min_drop_pct`` [kWh].
    """
    e_sum = d_sum = 0.0
    for e, d in zip(energy_kwh, soc_drop_pct, strict=True):
        if math.isfinite(e) and math.isfinite(d) and d > 0.0 and e > 0.0:
            e_sum += e
            d_sum += d
    if d_sum < min_drop_pct:
        return None
    return 100.0 * e_sum / d_sum


def day_factor(
    measured_kwh: Iterable[float], normative_kwh: Iterable[float], prior_trips: float = 1.0
) -> float:
    """How much more (or less) than normative the bus's trips take today (issue 12 point 3
    applied to the block): ``1 + w * (sum(measured) / sum(normative) - 1)`` with
    ``w = n / (n + prior_trips)`` for ``n`` finished trips, so one trip moves the factor
    half way and no trip leaves it at 1. Pairs with a non-finite or non-positive value are
    left out [1]."""
    m_sum = n_sum = 0.0
    n = 0
    for m, e in zip(measured_kwh, normative_kwh, strict=True):
        if math.isfinite(m) and math.isfinite(e) and m > 0.0 and e > 0.0:
            m_sum += m
            n_sum += e
            n += 1
    if n == 0:
        return 1.0
    w = n / (n + prior_trips)
    return 1.0 + w * (m_sum / n_sum - 1.0)


def trip_spread(trips: Iterable[TripSummary], route_id: str, settings: PlanSettings) -> Spread:
    """The spread of the complete past trips of ``route_id`` (see the module docstring)."""
    ratios = [
        t.measured_kwh / t.normative_kwh - 1.0
        for t in trips
        if t.route_id == route_id
        and t.status == "complete"
        and math.isfinite(t.measured_kwh)
        and math.isfinite(t.normative_kwh)
        and t.normative_kwh > 0
        and t.measured_kwh > 0
    ]
    if len(ratios) < settings.min_trips:
        d = settings.default_spread
        return Spread(-d, d, 0)
    tail = 0.5 * (1.0 - settings.band)
    lo, hi = np.quantile(np.asarray(ratios), [tail, 1.0 - tail])
    return Spread(min(float(lo), 0.0), max(float(hi), 0.0), len(ratios))


@dataclass(frozen=True)
class RouteBasis:
    """What the forecast needs of one route: its profile, mass and spread.

    Attributes
    ----------
    profile : RouteProfile
        The route's active reference profile.
    mass_kg : float
        Mass of the pre-trip estimate (the profile's reference mass, as the engine uses:
        profiles are per kg of real mass, issue 12 point 1) [kg].
    spread : Spread
        Past trips' spread.
    """

    profile: RouteProfile
    mass_kg: float
    spread: Spread = field(default_factory=lambda: Spread(-0.1, 0.1, 0))

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ProfileError(f"route basis mass must be > 0 kg, got {self.mass_kg}")
        self.profile.lookup()  # raises ProfileError naming the problems of a bad profile

    @property
    def route_id(self) -> str:
        """The route."""
        return self.profile.route_id

    def trip_kwh(self, duration_s: float) -> float:
        """Pre-trip estimate of a trip planned to last ``duration_s`` [kWh]."""
        lk = self.profile.lookup()
        return self.mass_kg * lk.psi_drive_total_kwh_kg + lk.aux_energy(max(0.0, duration_s))

    @property
    def kwh_per_km(self) -> float:
        """Mean reference energy per km at ``mass_kg`` [kWh/km]."""
        return self.profile.normative_kwh(self.mass_kg) / (self.profile.length_m / 1000.0)

    @property
    def aux_power_w(self) -> float:
        """Mean reference auxiliary power [W]."""
        return self.profile.lookup().aux_power_mean_w


@dataclass(frozen=True)
class RunningTrip:
    """The trip a bus is on, as its latest prediction sees it.

    Attributes
    ----------
    route_id : str
        Its route.
    start_time_s : float
        When it started (matches it to a planned leg) [s].
    remaining_kwh : float
        Energy still to come: projected less measured, >= 0 [kWh].
    remaining_low_kwh, remaining_high_kwh : float or None
        The band of what is left (None: from the route's spread) [kWh].
    progress : float
        Share of the route driven [0..1].
    """

    route_id: str
    start_time_s: float
    remaining_kwh: float
    remaining_low_kwh: float | None = None
    remaining_high_kwh: float | None = None
    progress: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.remaining_kwh) and self.remaining_kwh >= 0):
            raise InputError(f"remaining_kwh must be >= 0, got {self.remaining_kwh}")

    @classmethod
    def from_prediction(cls, p: Prediction, start_time_s: float) -> RunningTrip:
        """From the engine's latest prediction of the trip (projected less measured)."""
        projected = p.projected_kwh if math.isfinite(p.projected_kwh) else p.normative_kwh
        measured = p.measured_kwh if math.isfinite(p.measured_kwh) else 0.0
        rem = max(0.0, projected - measured) if math.isfinite(projected) else 0.0
        low = getattr(p, "projected_low_kwh", None)
        high = getattr(p, "projected_high_kwh", None)
        rl = rh = None
        if low is not None and high is not None and math.isfinite(low) and math.isfinite(high):
            rl, rh = max(0.0, low - measured), max(0.0, high - measured)
        prog = p.progress if math.isfinite(p.progress) else 0.0
        return cls(p.route_id, start_time_s, rem, rl, rh, min(1.0, max(0.0, prog)))


@dataclass(frozen=True)
class LegForecast:
    """One remaining leg's energy and the SoC at its end.

    Attributes
    ----------
    index : int
        Leg number in the block, from 0 [1].
    trip_id, route_id : str
        The leg (route ``""`` for a deadhead-only leg).
    status : str
        ``running`` (the bus is on it) or ``planned``.
    departure_s, arrival_s : float
        Planned departure and arrival [s].
    trip_kwh, deadhead_kwh, layover_kwh : float
        Energy of the trip (the rest of it when running), the deadhead and the layover
        before it [kWh].
    energy_kwh : float
        Their sum [kWh].
    soc_end_pct : float
        Predicted SoC at the leg's arrival [%].
    soc_end_low_pct, soc_end_high_pct : float
        Band of it (low: every leg so far at its high energy) [%].
    below_reserve : bool
        ``soc_end_pct`` is below the reserve.
    flags : str
        ``no_profile`` when the route has no usable profile (energy unknown from here on).
    """

    index: int
    trip_id: str
    route_id: str
    status: str
    departure_s: float
    arrival_s: float
    trip_kwh: float
    deadhead_kwh: float
    layover_kwh: float
    energy_kwh: float
    soc_end_pct: float
    soc_end_low_pct: float
    soc_end_high_pct: float
    below_reserve: bool
    flags: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (the API's and the CSV's fields)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


#: Columns of the plan CSV, in order.
PLAN_COLUMNS: tuple[str, ...] = (
    "vehicle_id",
    "block_id",
    "time",
    "soc_now_pct",
    "index",
    "trip_id",
    "route_id",
    "status",
    "departure_s",
    "arrival_s",
    "trip_kwh",
    "deadhead_kwh",
    "layover_kwh",
    "energy_kwh",
    "soc_end_pct",
    "soc_end_low_pct",
    "soc_end_high_pct",
    "below_reserve",
    "flags",
)


@dataclass(frozen=True)
class BlockForecast:
    """The forecast of a block's remaining legs, made at ``time_s``.

    Attributes
    ----------
    vehicle_id, block_id : str
        The bus and its block.
    time_s : float
        When the forecast was made (the SoC's sample time) [s].
    soc_now_pct : float
        SoC it starts from [%].
    reserve_pct : float
        The reserve [%].
    capacity_kwh : float
        Battery energy it converts with [kWh].
    legs : tuple of LegForecast
        Remaining legs in order.
    """

    vehicle_id: str
    block_id: str
    time_s: float
    soc_now_pct: float
    reserve_pct: float
    capacity_kwh: float
    legs: tuple[LegForecast, ...]

    @property
    def first_below(self) -> LegForecast | None:
        """The first leg whose end falls below the reserve; None when none does."""
        for leg in self.legs:
            if leg.below_reserve:
                return leg
        return None

    @property
    def min_soc_pct(self) -> float:
        """Lowest predicted SoC at a leg's end (NaN when unknown) [%]."""
        vals = [leg.soc_end_pct for leg in self.legs if math.isfinite(leg.soc_end_pct)]
        return min(vals) if vals else math.nan

    @property
    def end_soc_pct(self) -> float:
        """Predicted SoC at the block's end [%]."""
        return self.legs[-1].soc_end_pct if self.legs else self.soc_now_pct

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (the API's plan object)."""
        first = self.first_below
        return {
            "vehicle_id": self.vehicle_id,
            "block_id": self.block_id,
            "time": self.time_s,
            "soc_now_pct": self.soc_now_pct,
            "reserve_pct": self.reserve_pct,
            "capacity_kwh": self.capacity_kwh,
            "min_soc_pct": self.min_soc_pct,
            "end_soc_pct": self.end_soc_pct,
            "below_reserve": first is not None,
            "first_below_trip": first.trip_id if first is not None else None,
            "legs": [leg.to_dict() for leg in self.legs],
        }

    def rows(self) -> list[dict[str, Any]]:
        """One row per leg with :data:`PLAN_COLUMNS`."""
        head = {
            "vehicle_id": self.vehicle_id,
            "block_id": self.block_id,
            "time": self.time_s,
            "soc_now_pct": self.soc_now_pct,
        }
        return [{**head, **leg.to_dict()} for leg in self.legs]


def _leg_energy(
    leg: PlannedLeg,
    basis: RouteBasis | None,
    settings: PlanSettings,
    layover_s: float,
    deadhead: bool,
) -> tuple[float, float, float]:
    """Trip, deadhead and layover energy of a planned leg (NaN when unknown) [kWh]."""
    per_km = settings.deadhead_kwh_per_km
    aux_w = settings.layover_aux_w
    if basis is None and (per_km is None or aux_w is None or leg.is_trip):
        return math.nan, math.nan, math.nan
    if per_km is None:
        per_km = basis.kwh_per_km if basis is not None else math.nan
    if aux_w is None:
        aux_w = basis.aux_power_w if basis is not None else math.nan
    trip = basis.trip_kwh(leg.duration_s) if (leg.is_trip and basis is not None) else 0.0
    dead = leg.deadhead_km * per_km if deadhead and leg.deadhead_km > 0 else 0.0
    lay = aux_w * layover_s / 3.6e6 if layover_s > 0 else 0.0
    return trip, dead, lay


def forecast_block(
    block: Block,
    soc_now_pct: float,
    now_s: float,
    bases: Mapping[str, RouteBasis],
    settings: PlanSettings,
    start_index: int | None = None,
    running: RunningTrip | None = None,
    energy_factor: float = 1.0,
) -> BlockForecast:
    """SoC at the end of each remaining leg of ``block`` (see the module docstring).

    Parameters
    ----------
    block : Block
        The bus's block.
    soc_now_pct : float
        SoC now (from telemetry, or the planner's value) [%].
    now_s : float
        Time of that SoC [s].
    bases : mapping of route id to RouteBasis
        Profiles and spreads of the block's routes (a route missing here flags its legs
        ``no_profile``).
    settings : PlanSettings
        Capacity, reserve, deadhead and layover energy, band.
    start_index : int, optional
        The first remaining leg (the running one when ``running`` is given). Default: the
        leg ``running`` matches, else the first leg departing at or after ``now_s``.
    running : RunningTrip, optional
        The trip the bus is on.
    energy_factor : float
        Scales every planned leg's energy (trip, deadhead, layover): what the bus's trips
        today show against their normative energy (:func:`day_factor`) [1].

    Returns
    -------
    BlockForecast
        One :class:`LegForecast` per remaining leg.
    """
    if not (math.isfinite(energy_factor) and energy_factor > 0.0):
        raise InputError(f"energy_factor must be > 0, got {energy_factor}")
    if not (math.isfinite(soc_now_pct) and 0.0 <= soc_now_pct <= 100.0):
        raise InputError(f"SoC now must be in 0..100 %, got {soc_now_pct}; give --soc-pct")
    if start_index is None:
        located = None
        if running is not None:
            located = block.locate(running.route_id, running.start_time_s)
        start_index = located if located is not None else block.next_index(now_s)
    if not (0 <= start_index <= len(block.legs)):
        raise InputError(f"start_index {start_index} is outside the block's legs")
    cap = settings.capacity_kwh
    cum = cum_lo = cum_hi = 0.0
    legs: list[LegForecast] = []
    for i in range(start_index, len(block.legs)):
        leg = block.legs[i]
        basis = bases.get(leg.route_id) if leg.is_trip else None
        if not leg.is_trip:  # deadhead-only: the next (else previous) route's figures
            basis = next(
                (bases.get(x.route_id) for x in block.legs[i:] if x.is_trip), None
            ) or next((bases.get(x.route_id) for x in reversed(block.legs[:i]) if x.is_trip), None)
        spread = basis.spread if basis is not None else Spread(0.0, 0.0, 0)
        status = "planned"
        flags = ""
        if running is not None and i == start_index:
            status = "running"
            trip, dead, lay = running.remaining_kwh, 0.0, 0.0
            if running.remaining_low_kwh is not None and running.remaining_high_kwh is not None:
                lo_e, hi_e = running.remaining_low_kwh, running.remaining_high_kwh
            else:
                lo_e, hi_e = trip * (1 + spread.low), trip * (1 + spread.high)
        else:
            layover_s, deadhead = leg.layover_s, True
            if i == start_index and running is None:  # the bus may be in its layover now
                layover_s = min(leg.layover_s, max(0.0, leg.departure_s - now_s))
                deadhead = now_s <= leg.departure_s - leg.layover_s
            trip, dead, lay = (
                energy_factor * x for x in _leg_energy(leg, basis, settings, layover_s, deadhead)
            )
            lo_e = (trip + dead) * (1 + spread.low) + lay
            hi_e = (trip + dead) * (1 + spread.high) + lay
            if not math.isfinite(trip):
                flags = "no_profile"
        energy = trip + dead + lay
        cum += energy
        cum_lo += lo_e
        cum_hi += hi_e
        soc = soc_now_pct - 100.0 * cum / cap
        legs.append(
            LegForecast(
                index=i,
                trip_id=leg.trip_id,
                route_id=leg.route_id,
                status=status,
                departure_s=leg.departure_s,
                arrival_s=leg.arrival_s,
                trip_kwh=trip,
                deadhead_kwh=dead,
                layover_kwh=lay,
                energy_kwh=energy,
                soc_end_pct=soc,
                soc_end_low_pct=soc_now_pct - 100.0 * cum_hi / cap,
                soc_end_high_pct=soc_now_pct - 100.0 * cum_lo / cap,
                below_reserve=bool(math.isfinite(soc) and soc < settings.reserve_pct),
                flags=flags,
            )
        )
    return BlockForecast(
        vehicle_id=block.vehicle_id,
        block_id=block.block_id,
        time_s=now_s,
        soc_now_pct=soc_now_pct,
        reserve_pct=settings.reserve_pct,
        capacity_kwh=cap,
        legs=tuple(legs),
    )


def route_bases(
    profiles: Mapping[str, RouteProfile],
    masses_kg: Mapping[str, float],
    trips: Sequence[TripSummary],
    settings: PlanSettings,
) -> dict[str, RouteBasis]:
    """A :class:`RouteBasis` per route that has a profile and a mass."""
    return {
        rid: RouteBasis(prof, masses_kg[rid], trip_spread(trips, rid, settings))
        for rid, prof in profiles.items()
        if rid in masses_kg
    }


def bases_from_store(
    store: ProfileStore,
    routes: RouteSet,
    route_ids: Iterable[str],
    settings: PlanSettings,
) -> tuple[dict[str, RouteBasis], list[str]]:
    """The :class:`RouteBasis` of each route from a store: its active profile (updated,
    else base, else prior), its reference mass, the spread of the store's trips
    (``list_trips`` when the store has it). Also the problems of the routes left out."""
    bases: dict[str, RouteBasis] = {}
    problems: list[str] = []
    lister = getattr(store, "list_trips", None)
    for rid in sorted(set(route_ids)):
        try:
            routes.get(rid)  # an unknown route raises, naming the known ones
            choice, skipped = choose_profile(
                lambda kind, rid=rid: store.load_profile(rid, kind),  # type: ignore[misc]
                rid,
            )
            if choice is None:
                raise ProfileError(
                    f"route {rid!r} has no usable profile"
                    + (f" ({'; '.join(skipped)})" if skipped else "")
                    + "; build one with 'busenergy profile build'"
                )
            trips: list[TripSummary] = lister(rid) if lister is not None else []
            bases[rid] = RouteBasis(
                choice.profile, choice.profile.mass_kg, trip_spread(trips, rid, settings)
            )
        except BusEnergyError as exc:
            problems.append(str(exc))
    return bases, problems

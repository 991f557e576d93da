"""Building, averaging and judging route profiles from trips (SYSTEM.md 5 and 8).

Pure functions on arrays and immutable records:

- :class:`TripRecord`: one trip's cumulative signals since trip start.
- :func:`trip_profile`: one trip onto a uniform distance grid (kind ``trip``).
- :func:`average_profiles`: several profiles onto one grid, averaged, energy-conserving.
- :func:`rmse_curve`: how many trips are enough (SYSTEM.md 5.5).
- :func:`build_base_profile`: the offline base profile from historical trips.
- :func:`build_base_profile_streaming`: the same from :class:`TripFacts` (a few numbers
  per trip, first pass) and the trips handed over one at a time (second pass): running
  sums on the common grid, memory bounded by the grid, not by the trips.
- :func:`updated_profile`: the online "updated" profile from the last trips (1 m grid).

Grid conventions are those of :mod:`busenergy.profiles.profile`: ``rci_m_s2[i]`` applies
over (distance_m[i-1], distance_m[i]], ``rci_m_s2[0] == 0``; ``time_s[i]`` is when grid
point i is reached; ``aux_power_w[i]`` is the mean auxiliary power over
(time_s[i-1], time_s[i]] (``aux_power_w[0]`` repeats the first interval's value).
RCI is computed as the drive-energy increment per grid step divided by mass and step
(SYSTEM.md 3, our call): no division by a near-zero speed. The mass is the bus's real mass
(issue 12 point 1, SYSTEM.md 8): the routes file's unladen mass plus its mean load for the
trips of a base profile, the trip's estimated mass for a stored trip profile. RCI is
then a property of the route, and averaging profiles averages RCI as it is; a profile's
``mass_kg`` is its reference mass, the typical real mass of the trips it was learned from
(the mass its normative estimate is for).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from busenergy.errors import ProfileError
from busenergy.profiles.profile import RouteProfile
from busenergy.profiles.resample import first_reach, increments_on_grid, interp_state

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Bounds of the default base-profile grid step (mean sample spacing, SYSTEM.md 5.2) [m].
DEFAULT_STEP_BOUNDS_M = (1.0, 20.0)

#: Grid step of updated profiles (SYSTEM.md 5.2) [m].
UPDATED_GRID_STEP_M = 1.0

_J_PER_KWH = 3.6e6
_TRIP_ARRAYS = ("time_s", "distance_m", "drive_energy_j", "aux_energy_j", "battery_energy_j")


def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ProfileError(f"{name} must be finite and > 0, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class TripRecord:
    """One trip's signals since trip start, all shape (n_samples,), indexed by sample.

    Attributes
    ----------
    time_s : ndarray
        Time since trip start, from 0, non-decreasing [s].
    distance_m : ndarray
        Distance since trip start, from 0, non-decreasing (constant while standing) [m].
    drive_energy_j : ndarray
        Cumulative drive-train energy from 0; may decrease under regeneration [J].
    aux_energy_j : ndarray
        Cumulative auxiliary energy from 0 [J].
    battery_energy_j : ndarray
        Cumulative battery energy from 0 [J].
    route_id, vehicle_id, trip_id : str
        Route, bus and trip identifiers.
    mass_kg : float
        Real mass to compute RCI with (unladen mass plus the routes file's mean load for a
        base profile, the estimated mass for a stored trip profile), > 0 [kg].
    has_drivetrain : bool
        False when the bus reports no drive-train voltage/current: the record's builder then
        puts the battery energy into ``drive_energy_j`` and zeros into ``aux_energy_j``, so
        the RCI includes the auxiliaries. Recorded in the profile's provenance.
    start_time_s : float
        (issue 12 point 4) The trip's departure (anchor) time, epoch; NaN: not known [s].
    ambient_c : float
        (issue 12 point 4) Ambient temperature at departure (the last value the vehicle
        reported up to it); NaN: not known [degC].

    Notes
    -----
    ``__post_init__`` checks shapes, that the arrays start at 0 and that time and distance
    never decrease (NaN samples are left to :meth:`health`, which reports them).
    """

    time_s: FloatArray
    distance_m: FloatArray
    drive_energy_j: FloatArray
    aux_energy_j: FloatArray
    battery_energy_j: FloatArray
    route_id: str
    vehicle_id: str
    trip_id: str
    mass_kg: float
    has_drivetrain: bool = True
    start_time_s: float = math.nan
    ambient_c: float = math.nan

    def __post_init__(self) -> None:
        label = self.label
        for name in _TRIP_ARRAYS:
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.ndim != 1:
                raise ProfileError(f"{label}: {name} must be 1-D, got shape {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        n = self.time_s.shape
        for name in _TRIP_ARRAYS[1:]:
            if getattr(self, name).shape != n:
                raise ProfileError(
                    f"{label}: {name} has shape {getattr(self, name).shape}, expected {n} "
                    "like time_s"
                )
        for name in ("time_s", "distance_m"):
            if np.any(np.diff(getattr(self, name)) < 0):
                raise ProfileError(f"{label}: {name} decreases; it must be non-decreasing")
        if n[0]:
            for name in _TRIP_ARRAYS:
                first = float(getattr(self, name)[0])
                if math.isfinite(first) and abs(first) > 1e-6:
                    raise ProfileError(
                        f"{label}: {name} starts at {first!r}, not 0; build the record with "
                        "TripRecord.since_start(...)"
                    )
        for name in ("route_id", "vehicle_id", "trip_id"):
            if not isinstance(getattr(self, name), str):
                raise ProfileError(f"{label}: {name} must be a str, got {getattr(self, name)!r}")
        object.__setattr__(self, "mass_kg", _check_positive(f"{label}: mass_kg", self.mass_kg))
        object.__setattr__(self, "has_drivetrain", bool(self.has_drivetrain))

    @classmethod
    def since_start(
        cls,
        *,
        time_s: npt.ArrayLike,
        distance_m: npt.ArrayLike,
        drive_energy_j: npt.ArrayLike,
        aux_energy_j: npt.ArrayLike,
        battery_energy_j: npt.ArrayLike,
        route_id: str,
        vehicle_id: str,
        trip_id: str,
        mass_kg: float,
        has_drivetrain: bool = True,
    ) -> TripRecord:
        """A record from absolute signals, each shifted so that it starts at 0.

        Parameters are those of the class, with any starting values [s, m, J].
        """
        arrays: dict[str, FloatArray] = {}
        for name, raw in zip(
            _TRIP_ARRAYS,
            (time_s, distance_m, drive_energy_j, aux_energy_j, battery_energy_j),
            strict=True,
        ):
            arr = np.asarray(raw, dtype=np.float64)
            arrays[name] = arr - arr[0] if arr.ndim == 1 and arr.size else arr
        return cls(
            time_s=arrays["time_s"],
            distance_m=arrays["distance_m"],
            drive_energy_j=arrays["drive_energy_j"],
            aux_energy_j=arrays["aux_energy_j"],
            battery_energy_j=arrays["battery_energy_j"],
            route_id=route_id,
            vehicle_id=vehicle_id,
            trip_id=trip_id,
            mass_kg=mass_kg,
            has_drivetrain=has_drivetrain,
        )

    @property
    def label(self) -> str:
        """Human-readable name for messages: trip, vehicle and route."""
        return f"trip {self.trip_id!r} of vehicle {self.vehicle_id!r} on route {self.route_id!r}"

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.time_s.shape[0])

    @property
    def length_m(self) -> float:
        """Distance travelled during the trip [m]."""
        return float(self.distance_m[-1]) if self.n_samples else 0.0

    @property
    def duration_s(self) -> float:
        """Trip duration [s]."""
        return float(self.time_s[-1]) if self.n_samples else 0.0

    @property
    def measured_kwh(self) -> float:
        """Battery energy over the trip [kWh]."""
        return float(self.battery_energy_j[-1]) / _J_PER_KWH if self.n_samples else 0.0

    def health(self) -> list[str]:
        """Problems that make the trip unusable for a profile; empty when healthy.

        SYSTEM.md 8: no NaN, arrays non-empty, trip energy non-zero; also a trip must have
        moved and taken time.
        """
        if self.n_samples < 2:
            return [f"fewer than 2 samples ({self.n_samples})"]
        problems = [
            f"{name} has NaN or infinite values"
            for name in _TRIP_ARRAYS
            if not np.all(np.isfinite(getattr(self, name)))
        ]
        if problems:
            return problems
        if self.length_m <= 0.0:
            problems.append("travelled distance is zero")
        if self.duration_s <= 0.0:
            problems.append("duration is zero")
        if self.measured_kwh == 0.0:
            problems.append("measured trip energy (battery_energy_j[-1]) is zero")
        return problems


@dataclass(frozen=True)
class TripFacts:
    """What a profile build needs to know of a trip before it averages: a few numbers.

    The first pass of a streaming build (:func:`build_base_profile_streaming`) keeps one of
    these per trip instead of the trip's samples; they decide which trips are used, the
    grid step and the profile length.

    Attributes
    ----------
    route_id, vehicle_id, trip_id : str
        Route, bus and trip identifiers.
    length_m : float
        Distance travelled [m].
    n_samples : int
        Number of samples [1].
    mass_kg : float
        Mass of the record [kg].
    problems : tuple of str
        :meth:`TripRecord.health` of the record; empty when healthy.
    start_time_s, ambient_c : float
        (issue 12 point 4, the context fit of :mod:`busenergy.profiles.context`) The
        record's departure time and ambient temperature (NaN: not known) [s], [degC].
    duration_s : float
        Running time of the trip [s].
    aux_power_w : float
        Mean auxiliary power over the trip (NaN without drive-train data) [W].
    drive_kwh_kg : float
        Drive energy per kg of the record's mass (with the auxiliaries on battery power
        alone) [kWh/kg].
    """

    route_id: str
    vehicle_id: str
    trip_id: str
    length_m: float
    n_samples: int
    mass_kg: float
    problems: tuple[str, ...] = ()
    start_time_s: float = math.nan
    ambient_c: float = math.nan
    duration_s: float = math.nan
    aux_power_w: float = math.nan
    drive_kwh_kg: float = math.nan

    @classmethod
    def of(cls, record: TripRecord) -> TripFacts:
        """The facts of a record."""
        c = _context_facts(record)
        return cls(
            route_id=record.route_id,
            vehicle_id=record.vehicle_id,
            trip_id=record.trip_id,
            length_m=record.length_m,
            n_samples=record.n_samples,
            mass_kg=record.mass_kg,
            problems=tuple(record.health()),
            start_time_s=c["start_time_s"],
            ambient_c=c["ambient_c"],
            duration_s=c["duration_s"],
            aux_power_w=c["aux_power_w"],
            drive_kwh_kg=c["drive_kwh_kg"],
        )

    @property
    def key(self) -> tuple[str, str]:
        """(vehicle_id, trip_id): how the second pass recognises the trip."""
        return (self.vehicle_id, self.trip_id)


def _context_facts(record: TripRecord) -> dict[str, float]:
    """The per-trip features of the context fit (issue 12 point 4), NaN where not known."""
    n = record.n_samples
    duration = float(record.time_s[-1]) if n else math.nan
    aux = math.nan
    drive = math.nan
    if n and duration > 0.0:
        if record.has_drivetrain:
            aux = float(record.aux_energy_j[-1]) / duration
        drive = float(record.drive_energy_j[-1]) / _J_PER_KWH / record.mass_kg
    return {
        "start_time_s": float(record.start_time_s),
        "ambient_c": float(record.ambient_c),
        "duration_s": duration,
        "aux_power_w": aux,
        "drive_kwh_kg": drive,
    }


#: Fewest grid steps a base profile built with a given grid step may have [1].
MIN_GRID_STEPS = 10


def distance_grid(length_m: float, grid_step_m: float) -> tuple[FloatArray, float]:
    """Uniform grid 0..length_m whose last point is ``length_m`` exactly.

    Parameters
    ----------
    length_m : float
        Grid length, > 0 [m].
    grid_step_m : float
        Wanted step, > 0; adjusted to ``length_m / max(1, round(length_m / grid_step_m))``
        [m].

    Returns
    -------
    grid : ndarray
        ``np.arange(n_points) * step`` with the last point set to ``length_m``, shape
        (n_points,) [m].
    step : float
        The adjusted step [m].
    """
    length = _check_positive("length_m", length_m)
    wanted = _check_positive("grid_step_m", grid_step_m)
    n_steps = max(1, round(length / wanted))
    step = length / n_steps
    grid = np.arange(n_steps + 1, dtype=np.float64) * step
    grid[-1] = length
    return grid, step


def _interval_mean_power(
    time_s: FloatArray, energy_j: FloatArray, t_grid: FloatArray
) -> FloatArray:
    """Mean power over (t_grid[i-1], t_grid[i]], energy-conserving; see module docstring [W]."""
    de = increments_on_grid(time_s, energy_j, t_grid)
    dt = np.diff(t_grid, prepend=t_grid[0])
    valid = dt > 0.0
    valid[0] = False
    raw = np.zeros_like(de)
    raw[valid] = de[valid] / dt[valid]
    # zero-length intervals (and point 0) take the nearest earlier valid interval's power,
    # or the first valid one if none is earlier
    idx = np.where(valid, np.arange(de.size), 0)
    np.maximum.accumulate(idx, out=idx)
    first_valid = np.flatnonzero(valid)
    if first_valid.size == 0:
        raise ProfileError("no time passes between the grid points; cannot compute aux power")
    idx[idx == 0] = first_valid[0]
    out: FloatArray = raw[idx]
    return out


def trip_profile(
    record: TripRecord, grid_step_m: float, length_m: float | None = None
) -> RouteProfile:
    """One trip on a uniform distance grid (profile kind ``trip``).

    Parameters
    ----------
    record : TripRecord
        The trip; must be healthy (:meth:`TripRecord.health`).
    grid_step_m : float
        Wanted grid step, > 0; adjusted so the grid ends exactly at the length [m].
    length_m : float, optional
        Normalise the trip to this length: its distance axis is scaled by
        ``length_m / record.length_m``, so the trip ends at the grid end and its total
        drive energy is conserved. Default: the trip's own length [m].

    Returns
    -------
    RouteProfile
        ``rci_m_s2[i] = (E_drive(d_i) - E_drive(d_{i-1})) / (mass_kg * step)``;
        ``time_s[i]`` = first time grid point i is reached (the last point: the trip's end
        time, so the duration is the whole trip); ``aux_power_w[i]`` = mean aux power over
        (time_s[i-1], time_s[i]]; ``measured_kwh`` = battery energy of the trip [m/s^2, s, W,
        kWh].

    Raises
    ------
    ProfileError
        If the record is unhealthy (the message says why) or a parameter is not positive.
    """
    problems = record.health()
    if problems:
        raise ProfileError(f"{record.label} is unhealthy: " + "; ".join(problems))
    measured_length = record.length_m
    length = measured_length if length_m is None else _check_positive("length_m", length_m)
    grid, step = distance_grid(length, grid_step_m)
    x = record.distance_m / measured_length * length  # x[-1] == length exactly
    de = increments_on_grid(x, record.drive_energy_j, grid)
    rci = de / (record.mass_kg * step)
    rci[0] = 0.0
    t = first_reach(x, record.time_s, grid)
    t[-1] = record.duration_s
    aux_w = _interval_mean_power(record.time_s, record.aux_energy_j, t)
    return RouteProfile(
        route_id=record.route_id,
        kind="trip",
        distance_m=grid,
        rci_m_s2=rci,
        time_s=t,
        aux_power_w=aux_w,
        trip_count=1,
        mass_kg=record.mass_kg,
        measured_kwh=record.measured_kwh,
        provenance={
            "vehicle_id": record.vehicle_id,
            "trip_id": record.trip_id,
            "vehicle_ids": [record.vehicle_id],
            "trip_ids": [record.trip_id],
            "measured_length_m": measured_length,
            "distance_scale": length / measured_length,
            "n_samples": record.n_samples,
            "has_drivetrain": record.has_drivetrain,
            "drive_kwh": float(record.drive_energy_j[-1]) / _J_PER_KWH,
            "aux_kwh": float(record.aux_energy_j[-1]) / _J_PER_KWH,
        },
    )


def _check_inputs(profiles: Sequence[RouteProfile], what: str) -> None:
    if not profiles:
        raise ProfileError(f"{what}: no profiles given; need at least one")
    for i, p in enumerate(profiles):
        if p.n_points < 2 or not p.length_m > 0.0 or not p.mass_kg > 0.0:
            raise ProfileError(
                f"{what}: profile {i} ({p.kind!r} of route {p.route_id!r}) needs >= 2 grid "
                f"points, a positive length and a positive mass_kg; got {p.n_points} points, "
                f"{p.length_m} m, {p.mass_kg} kg"
            )


def _common_grid(
    profiles: Sequence[RouteProfile], length_m: float | None, grid_step_m: float | None
) -> tuple[FloatArray, float, float]:
    length = (
        float(np.mean([p.length_m for p in profiles]))
        if length_m is None
        else _check_positive("length_m", length_m)
    )
    wanted = (
        min(p.grid_step_m for p in profiles)
        if grid_step_m is None
        else _check_positive("grid_step_m", grid_step_m)
    )
    grid, step = distance_grid(length, wanted)
    return grid, step, length


def _on_grid(
    profile: RouteProfile, grid: FloatArray, step: float, length: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A profile's RCI, time and aux power on a common grid.

    RCI is drive energy per metre per kg of the bus's real mass (issue 12 point 1, SYSTEM.md
    8: a trip profile's RCI is computed with the trip's estimated mass), so it is resampled
    as it is, whatever mass each profile is for: averaging profiles averages the route, not
    the loads of the trips.
    """
    x = profile.distance_m / profile.length_m * length  # normalised; x[-1] == length
    rci = increments_on_grid(x, profile.drive_energy_per_kg_j_kg, grid) / step
    rci[0] = 0.0
    t = interp_state(x, profile.time_s, grid)
    aux = interp_state(x, profile.aux_power_w, grid)
    return rci, t, aux


def _ids(profiles: Iterable[RouteProfile], key: str) -> list[str]:
    out: list[str] = []
    for p in profiles:
        for item in p.provenance.get(key + "s", [p.provenance.get(key)]):
            if item is not None and item not in out:
                out.append(str(item))
    return out


def average_profiles(
    profiles: Sequence[RouteProfile],
    route_id: str,
    kind: str,
    mass_kg: float | None = None,
    length_m: float | None = None,
    grid_step_m: float | None = None,
    provenance: dict[str, Any] | None = None,
    weights: Sequence[float] | None = None,
) -> RouteProfile:
    """Average profiles on one common grid, conserving each profile's drive energy per kg.

    Parameters
    ----------
    profiles : sequence of RouteProfile
        Profiles to average (trip or reference profiles); each counts once.
    route_id : str
        Route of the result.
    kind : str
        Kind of the result: ``base``, ``updated``, ``prior`` or ``trip``.
    mass_kg : float, optional
        Reference mass of the result, > 0: the real mass its normative estimate is for
        (:meth:`RouteProfile.normative_kwh`). Every RCI is per kg of real mass (issue 12
        point 1), so it is averaged as it is and this mass only labels the result;
        default the weighted mean of the inputs' masses, the typical real mass of the
        trips averaged [kg].
    length_m : float, optional
        Grid length; default the mean input length. Each input's distance axis is scaled
        to it (energy-conserving) [m].
    grid_step_m : float, optional
        Wanted grid step; default the finest input step [m].
    provenance : dict, optional
        Extra provenance, merged over the collected ``trip_ids`` and ``vehicle_ids``.
    weights : sequence of float, optional
        Weight of each input, >= 0 with a positive sum; default 1 each [1].

    Returns
    -------
    RouteProfile
        Mean RCI, time and aux power over the inputs (time and aux power interpolated as
        states at the scaled distances); ``trip_count`` = sum of the inputs';
        ``measured_kwh`` = mean of the inputs' [m/s^2, s, W, kWh].

    Raises
    ------
    ProfileError
        If no profiles are given, one has fewer than 2 points, or a parameter is invalid.
    """
    _check_inputs(profiles, "average_profiles")
    w = np.ones(len(profiles)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(profiles),) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ProfileError(
            f"average_profiles: weights must be {len(profiles)} finite values >= 0 with a "
            f"positive sum, got {list(w)}"
        )
    mass = _check_positive(
        "mass_kg",
        float(np.sum(w * np.array([p.mass_kg for p in profiles])) / w.sum())
        if mass_kg is None
        else mass_kg,
    )
    if length_m is None and weights is not None:
        length_m = float(np.sum(w * np.array([p.length_m for p in profiles])) / w.sum())
    grid, step, length = _common_grid(profiles, length_m, grid_step_m)
    rci_sum = np.zeros_like(grid)
    t_sum = np.zeros_like(grid)
    aux_sum = np.zeros_like(grid)
    for p, wk in zip(profiles, w.tolist(), strict=True):
        if wk == 0.0:
            continue
        rci, t, aux = _on_grid(p, grid, step, length)
        rci_sum += wk * rci
        t_sum += wk * t
        aux_sum += wk * aux
    n = float(w.sum())
    prov: dict[str, Any] = {
        "trip_ids": _ids(profiles, "trip_id"),
        "vehicle_ids": _ids(profiles, "vehicle_id"),
        "averaged": [
            {
                "kind": p.kind,
                "trip_count": p.trip_count,
                "mass_kg": p.mass_kg,
                "length_m": p.length_m,
            }
            for p in profiles
        ],
    }
    prov.update(provenance or {})
    return RouteProfile(
        route_id=route_id,
        kind=kind,
        distance_m=grid,
        rci_m_s2=rci_sum / n,
        time_s=t_sum / n,
        aux_power_w=aux_sum / n,
        trip_count=sum(p.trip_count for p in profiles),
        mass_kg=mass,
        measured_kwh=float(np.sum(w * np.array([p.measured_kwh for p in profiles])) / n),
        provenance=prov,
    )


@dataclass(frozen=True, eq=False)
class RmseCurve:
    """RMSE between the running-average RCI of the first k trips and a baseline trip.

    Attributes
    ----------
    trip_count : ndarray
        k = 1..N, shape (n_trips,) [1].
    rmse_m_s2 : ndarray
        sqrt(mean over grid steps of (mean_{j<k} RCI_j - RCI_baseline)^2), shape (n_trips,),
        indexed like ``trip_count`` [m/s^2].
    """

    trip_count: IntArray
    rmse_m_s2: FloatArray

    def __post_init__(self) -> None:
        k = np.array(self.trip_count, dtype=np.int64)
        r = np.array(self.rmse_m_s2, dtype=np.float64)
        if k.ndim != 1 or r.shape != k.shape:
            raise ProfileError(
                f"RmseCurve: trip_count and rmse_m_s2 must be 1-D of equal shape, got "
                f"{k.shape} and {r.shape}"
            )
        k.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "trip_count", k)
        object.__setattr__(self, "rmse_m_s2", r)

    def to_rows(self) -> list[dict[str, float | int]]:
        """One ``{"trip_count": k, "rmse_m_s2": value}`` row per k, for CSV or display."""
        return [
            {"trip_count": int(k), "rmse_m_s2": float(r)}
            for k, r in zip(self.trip_count, self.rmse_m_s2, strict=True)
        ]

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (lists)."""
        return {"trip_count": self.trip_count.tolist(), "rmse_m_s2": self.rmse_m_s2.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RmseCurve:
        """Inverse of :meth:`to_dict`."""
        return cls(
            trip_count=np.asarray(data["trip_count"], dtype=np.int64),
            rmse_m_s2=np.asarray(data["rmse_m_s2"], dtype=np.float64),
        )


def rmse_curve(profiles: Sequence[RouteProfile], baseline_index: int = 0) -> RmseCurve:
    """How many trips are enough (SYSTEM.md 5.5).

    Parameters
    ----------
    profiles : sequence of RouteProfile
        Trip profiles in the order they are averaged.
    baseline_index : int
        Index of the baseline single-trip profile.

    Returns
    -------
    RmseCurve
        For k = 1..N, the RMSE between the mean RCI of ``profiles[:k]`` and the baseline's
        RCI, on a common grid (mean length, finest step; each profile's axis normalised to
        it; RCI is per kg of each trip's real mass, resampled as it is). Grid point 0
        (no step) is left out of the mean. With the baseline first, k = 1 gives 0, and for
        trips that differ by independent noise of spread sigma the curve rises as
        sigma * sqrt((k-1)/k): it levels off, and where it has levelled off more trips
        change little [m/s^2].

    Raises
    ------
    ProfileError
        If no profiles are given or ``baseline_index`` is out of range.
    """
    _check_inputs(profiles, "rmse_curve")
    if not -len(profiles) <= baseline_index < len(profiles):
        raise ProfileError(
            f"rmse_curve: baseline_index {baseline_index} out of range for {len(profiles)} profiles"
        )
    grid, step, length = _common_grid(profiles, None, None)
    rcis = np.array([_on_grid(p, grid, step, length)[0][1:] for p in profiles])
    k = np.arange(1, len(profiles) + 1, dtype=np.int64)
    running = np.cumsum(rcis, axis=0) / k[:, None]
    rmse = np.sqrt(np.mean((running - rcis[baseline_index]) ** 2, axis=1))
    return RmseCurve(trip_count=k, rmse_m_s2=rmse)


@dataclass(frozen=True, eq=False)
class BaseProfileResult:
    """Result of :func:`build_base_profile`.

    Attributes
    ----------
    profile : RouteProfile
        The averaged reference profile.
    trip_profiles : tuple of RouteProfile
        The healthy trips' own profiles, each on its own length, in input order; empty
        from a streaming build (:func:`build_base_profile_streaming` without
        ``keep_trip_profiles``), which holds one trip at a time.
    rmse : RmseCurve
        Running-average RMSE against the first healthy trip [m/s^2].
    grid_step_m : float
        Grid step used (the wanted step, adjusted so the grid ends at the length) [m].
    length_m : float
        Profile length: the mean length of the healthy trips [m].
    """

    profile: RouteProfile
    trip_profiles: tuple[RouteProfile, ...]
    rmse: RmseCurve
    grid_step_m: float
    length_m: float

    def __post_init__(self) -> None:
        _check_positive("grid_step_m", self.grid_step_m)
        _check_positive("length_m", self.length_m)
        object.__setattr__(self, "trip_profiles", tuple(self.trip_profiles))

    @property
    def skipped(self) -> list[dict[str, Any]]:
        """Trips left out, with their reasons (``profile.provenance["skipped"]``)."""
        return list(self.profile.provenance.get("skipped", []))


def default_grid_step_m(records: Sequence[TripRecord] | Sequence[TripFacts]) -> float:
    """Mean sample spacing of the trips, clipped to [1, 20] m (SYSTEM.md 5.2).

    Parameters
    ----------
    records : sequence of TripRecord or TripFacts
        Healthy trips (each with >= 2 samples), or their facts.

    Returns
    -------
    float
        mean over trips of ``length_m / (n_samples - 1)``, clipped [m].
    """
    if not records:
        raise ProfileError("default_grid_step_m: no trips given")
    spacing = float(np.mean([r.length_m / (r.n_samples - 1) for r in records]))
    lo, hi = DEFAULT_STEP_BOUNDS_M
    return min(max(spacing, lo), hi)


def build_base_profile(
    records: Sequence[TripRecord],
    route_id: str,
    unladen_mass_kg: float,
    grid_step_m: float | None = None,
    kind: str = "base",
    provenance: dict[str, Any] | None = None,
) -> BaseProfileResult:
    """The base reference profile of a route from its historical trips (SYSTEM.md 5).

    Parameters
    ----------
    records : sequence of TripRecord
        Trips of the route. Trips of another route or failing :meth:`TripRecord.health`
        are skipped and listed in ``profile.provenance["skipped"]`` with their reasons.
    route_id : str
        Route to build for.
    unladen_mass_kg : float
        Reference mass of the profile (m0 of the offline estimate), > 0: the real mass of
        the trips (the name is the source's; callers pass the route's
        :attr:`~busenergy.routes.Route.reference_mass_kg`, unladen mass plus mean load, and
        build the records with the same mass). Each record's RCI is per kg of its own
        ``mass_kg`` [kg].
    grid_step_m : float, optional
        Wanted grid step; default the mean sample spacing clipped to [1, 20] m [m].
    kind : str
        Profile kind of the result, ``base`` by default.
    provenance : dict, optional
        Extra provenance (source files, software version), merged into the profile's.

    Returns
    -------
    BaseProfileResult
        The averaged profile (length = mean trip length), the trip profiles, the RMSE
        curve, the grid step and length used [m].

    Raises
    ------
    ProfileError
        If there are no records, none is healthy (the message lists each trip and why),
        or the averaged profile is unhealthy.

    Notes
    -----
    The trips are in memory here; :func:`build_base_profile_streaming` gives the same
    result (to the last bit) from their facts and a second pass that hands them over one
    at a time.
    """
    return build_base_profile_streaming(
        [TripFacts.of(r) for r in records],
        records,
        route_id,
        unladen_mass_kg,
        grid_step_m=grid_step_m,
        kind=kind,
        provenance=provenance,
        keep_trip_profiles=True,
    )


def build_base_profile_streaming(
    facts: Sequence[TripFacts],
    records: Iterable[TripRecord],
    route_id: str,
    unladen_mass_kg: float,
    grid_step_m: float | None = None,
    kind: str = "base",
    provenance: dict[str, Any] | None = None,
    keep_trip_profiles: bool = False,
) -> BaseProfileResult:
    """The base profile in two passes, holding one trip at a time (issue 7 point 7).

    The first pass gave ``facts`` (:meth:`TripFacts.of` of every trip): they decide which
    trips are used (route, health), the grid step (mean sample spacing) and the length
    (mean trip length), hence the common grid. ``records`` (the second pass) then hands
    the trips over in the same order; each healthy one is put on its own grid
    (:func:`trip_profile`), resampled onto the common grid and added to running sums of
    RCI, time and aux power, and to the running RCI of the RMSE curve, then dropped. The
    profile is :func:`average_profiles` of the trip profiles and the curve
    :func:`rmse_curve` of them, computed in the same order with the same operations (so
    equal to the last bit), in memory of a few grid-sized arrays plus a few numbers per
    trip (ids, lengths, the curve itself).

    Parameters
    ----------
    facts : sequence of TripFacts
        Every trip of the input, in the order ``records`` yields them.
    records : iterable of TripRecord
        The trips again, in the order of ``facts``; records whose (vehicle, trip) is not
        a healthy trip of ``facts`` are passed over (e.g. a length outlier dropped
        between the passes).
    route_id, unladen_mass_kg, grid_step_m, kind, provenance :
        As :func:`build_base_profile` [kg, m].
    keep_trip_profiles : bool
        Keep every trip's own profile in the result's ``trip_profiles`` (memory grows
        with the trips); False leaves it empty.

    Returns
    -------
    BaseProfileResult
        As :func:`build_base_profile` [m].

    Raises
    ------
    ProfileError
        As :func:`build_base_profile`; also when the second pass does not give the
        healthy trips of the first, in order (the input changed in between: build again).
    """
    mass = _check_positive("unladen_mass_kg", unladen_mass_kg)
    if not facts:
        raise ProfileError(
            f"no trip records for route {route_id!r}: record some trips on the route first"
        )
    healthy: list[TripFacts] = []
    skipped: list[dict[str, Any]] = []
    for f in facts:
        reasons = [] if f.route_id == route_id else [f"belongs to route {f.route_id!r}"]
        reasons += list(f.problems)
        if reasons:
            skipped.append({"trip_id": f.trip_id, "vehicle_id": f.vehicle_id, "reasons": reasons})
        else:
            healthy.append(f)
    if not healthy:
        details = "; ".join(
            f"trip {s['trip_id']!r} of vehicle {s['vehicle_id']!r}: {', '.join(s['reasons'])}"
            for s in skipped
        )
        raise ProfileError(
            f"cannot build a profile for route {route_id!r}: none of the {len(facts)} "
            f"trips is usable ({details})"
        )
    wanted = (
        default_grid_step_m(healthy)
        if grid_step_m is None
        else _check_positive("grid_step_m", grid_step_m)
    )
    length = float(np.mean([f.length_m for f in healthy]))
    if grid_step_m is not None and wanted > length / MIN_GRID_STEPS:
        # a step of 1e9 m gave a profile of 2 points, one segment, without a word
        raise ProfileError(
            f"grid step {wanted:g} m gives fewer than {MIN_GRID_STEPS} steps over route "
            f"{route_id!r} ({length:.0f} m); give a grid step of at most "
            f"{length / MIN_GRID_STEPS:.4g} m, or none (the mean sample spacing, 1-20 m)"
        )
    # the profile's grid: average_profiles(trips, length_m=length, grid_step_m=wanted)
    grid, step = distance_grid(length, wanted)
    # the RMSE curve's grid: rmse_curve(trips), i.e. the mean length (the same: a trip
    # profile ends at its trip's length exactly) and the finest trip-profile step
    finest = min(_first_step(distance_grid(f.length_m, wanted)[0]) for f in healthy)
    rmse_grid, rmse_step = distance_grid(length, finest)
    sums = _RunningProfile(grid, step, length, mass, rmse_grid, rmse_step)
    expected = {f.key for f in healthy}
    kept: list[RouteProfile] = []
    for record in records:
        key = (record.vehicle_id, record.trip_id)
        if key not in expected:
            continue
        want = healthy[sums.count] if sums.count < len(healthy) else None
        if want is None or want.key != key:
            raise ProfileError(
                f"the second pass over the trips of route {route_id!r} gave {record.label} "
                + (
                    f"where the first pass had trip {want.trip_id!r} of vehicle "
                    f"{want.vehicle_id!r}"
                    if want is not None
                    else "after all healthy trips of the first pass"
                )
                + ": the input changed between the passes; build the profile again"
            )
        tp = trip_profile(record, wanted)
        sums.add(tp)
        if keep_trip_profiles:
            kept.append(tp)
    if sums.count != len(healthy):
        missing = healthy[sums.count]
        raise ProfileError(
            f"the second pass over the trips of route {route_id!r} ended after "
            f"{sums.count} of the first pass's {len(healthy)} healthy trips (next expected: "
            f"trip {missing.trip_id!r} of vehicle {missing.vehicle_id!r}): the input changed "
            "between the passes; build the profile again"
        )
    prov: dict[str, Any] = {"skipped": skipped, "unladen_mass_kg": mass}
    prov.update(provenance or {})
    profile = sums.profile(route_id, kind, prov)
    problems = profile.health()
    if problems:
        raise ProfileError(
            f"the averaged {kind!r} profile of route {route_id!r} is unhealthy: "
            + "; ".join(problems)
        )
    return BaseProfileResult(
        profile=profile,
        trip_profiles=tuple(kept),
        rmse=sums.rmse(),
        grid_step_m=profile.grid_step_m,
        length_m=length,
    )


def _first_step(grid: FloatArray) -> float:
    """``RouteProfile.grid_step_m`` of a profile on ``grid`` [m]."""
    return float(grid[1] - grid[0])


class _RunningProfile:
    """Running sums of trip profiles on a common grid, and the running RMSE curve.

    :meth:`add` does to one trip profile what :func:`average_profiles` (weights 1) and
    :func:`rmse_curve` (baseline: the first profile added) do to each of theirs, in the
    same order, so :meth:`profile` and :meth:`rmse` equal theirs. Holds 5 arrays of the
    grid's size and a few numbers per trip.
    """

    def __init__(
        self,
        grid: FloatArray,
        step: float,
        length: float,
        mass_kg: float,
        rmse_grid: FloatArray,
        rmse_step: float,
    ) -> None:
        self.grid, self.step, self.length, self.mass_kg = grid, step, length, mass_kg
        self.rmse_grid, self.rmse_step = rmse_grid, rmse_step
        self.rci_sum = np.zeros_like(grid)
        self.t_sum = np.zeros_like(grid)
        self.aux_sum = np.zeros_like(grid)
        self.count = 0
        self.trip_count = 0
        self.measured_kwh: list[float] = []
        self.trip_ids: dict[str, None] = {}  # ordered sets
        self.vehicle_ids: dict[str, None] = {}
        self.averaged: list[dict[str, Any]] = []
        self._rmse_sum = np.zeros(rmse_grid.size - 1)
        self._baseline: FloatArray | None = None
        self._rmse: list[float] = []

    def add(self, p: RouteProfile) -> None:
        """Add one profile (weight 1)."""
        _check_inputs([p], "running profile")
        rci, t, aux = _on_grid(p, self.grid, self.step, self.length)
        self.rci_sum += rci
        self.t_sum += t
        self.aux_sum += aux
        r = _on_grid(p, self.rmse_grid, self.rmse_step, self.length)[0][1:]
        if self._baseline is None:
            self._baseline = r
        self._rmse_sum += r
        self.count += 1
        running = self._rmse_sum / self.count
        self._rmse.append(float(np.sqrt(np.mean((running - self._baseline) ** 2))))
        self.trip_count += p.trip_count
        self.measured_kwh.append(p.measured_kwh)
        for ids, key in ((self.trip_ids, "trip_id"), (self.vehicle_ids, "vehicle_id")):
            ids.update(dict.fromkeys(_ids([p], key)))
        self.averaged.append(
            {"kind": p.kind, "trip_count": p.trip_count, "mass_kg": p.mass_kg,
             "length_m": p.length_m}
        )  # fmt: skip

    def profile(self, route_id: str, kind: str, provenance: dict[str, Any]) -> RouteProfile:
        """The average of the profiles added, as :func:`average_profiles` gives it."""
        if not self.count:
            raise ProfileError(f"no trip profile was added for route {route_id!r}")
        n = float(self.count)
        prov: dict[str, Any] = {
            "trip_ids": list(self.trip_ids),
            "vehicle_ids": list(self.vehicle_ids),
            "averaged": list(self.averaged),
        }
        prov.update(provenance)
        return RouteProfile(
            route_id=route_id,
            kind=kind,
            distance_m=self.grid,
            rci_m_s2=self.rci_sum / n,
            time_s=self.t_sum / n,
            aux_power_w=self.aux_sum / n,
            trip_count=self.trip_count,
            mass_kg=self.mass_kg,
            measured_kwh=float(np.sum(np.ones(self.count) * np.array(self.measured_kwh)) / n),
            provenance=prov,
        )

    def rmse(self) -> RmseCurve:
        """The RMSE curve of the profiles added, as :func:`rmse_curve` gives it [m/s^2]."""
        return RmseCurve(
            trip_count=np.arange(1, self.count + 1, dtype=np.int64),
            rmse_m_s2=np.array(self._rmse, dtype=np.float64),
        )


def updated_profile(
    trip_profiles: Sequence[RouteProfile],
    route_id: str,
    mass_kg: float | None = None,
    previous: RouteProfile | None = None,
    previous_weight: float = 0.0,
) -> RouteProfile:
    """The "updated" reference profile: the average of the given trip profiles on a 1 m grid.

    With ``previous`` (the profile in use) and ``previous_weight`` > 0 the new trips are
    blended into it, the previous profile counting as ``previous_weight`` trips: a
    moving average over about ``previous_weight + len(trip_profiles)`` trips instead of
    the source's average of two (which it found volatile, SYSTEM.md 8) (our call).

    Parameters
    ----------
    trip_profiles : sequence of RouteProfile
        The stored trip profiles (SYSTEM.md 8: the last two); all must be healthy.
    route_id : str
        Route of the result.
    mass_kg : float, optional
        Reference mass of the result (:func:`average_profiles`); default the weighted mean
        of the inputs' masses: the previous profile's counting ``previous_weight`` times and
        each trip's estimated mass once. The RCI is per kg of real mass whatever this is
        (issue 12 point 1), so an update changes the route's shape, not the scale of the
        masses [kg].
    previous : RouteProfile, optional
        The profile the route used so far (updated, base or prior); must be healthy.
    previous_weight : float
        How many trips the previous profile counts as, >= 0 [1].

    Returns
    -------
    RouteProfile
        Kind ``updated``, grid step 1 m (SYSTEM.md 5.2), length = mean input length [m].

    Raises
    ------
    ProfileError
        If no profiles are given or one is unhealthy (the message says which and why).
    """
    _check_inputs(trip_profiles, "updated_profile")
    for i, p in enumerate(trip_profiles):
        problems = p.health()
        if problems:
            trip = p.provenance.get("trip_id", i)
            raise ProfileError(
                f"updated_profile: trip profile {trip!r} of route {p.route_id!r} is "
                "unhealthy: " + "; ".join(problems)
            )
    if previous is None or previous_weight <= 0.0:
        return average_profiles(
            trip_profiles, route_id, "updated", mass_kg, grid_step_m=UPDATED_GRID_STEP_M
        )
    if previous.health():
        raise ProfileError(
            f"updated_profile: previous profile of route {previous.route_id!r} is unhealthy: "
            + "; ".join(previous.health())
        )
    new_ids = _ids(trip_profiles, "trip_id")
    prov = {
        "trip_ids": new_ids,
        "vehicle_ids": _ids(trip_profiles, "vehicle_id"),
        "previous": {
            "kind": previous.kind,
            "trip_count": previous.trip_count,
            "weight": previous_weight,
        },
    }
    blended = average_profiles(
        [previous, *trip_profiles],
        route_id,
        "updated",
        mass_kg,
        grid_step_m=UPDATED_GRID_STEP_M,
        provenance=prov,
        weights=[previous_weight] + [1.0] * len(trip_profiles),
    )
    return blended

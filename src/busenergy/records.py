"""The records every layer shares: a telemetry sample, a prediction, a trip, the store.

This module sits below the engine, the store, the wire format and the service: it
imports nothing of theirs. Field names are the outside contract's (CONTRACT.md):

- :class:`Sample`: one telemetry sample, the telemetry CSV's columns
  (:mod:`busenergy.telemetry.columns`), NaN for an empty value.
- :class:`Prediction`: one row of the predictions CSV, the contract's columns first,
  then the project's extras (:data:`PREDICTION_COLUMNS`).
- :class:`TripSummary`: one row of the trips CSV (:data:`TRIPS_COLUMNS`) plus extras.
- :class:`ProfileStore`: what the engine needs of a store, and
  :func:`choose_profile`, the one profile-selection policy (SYSTEM.md 8) that the engine's
  profile cache and the SQL store's ``active_profile`` both use.

``Sample`` and ``Prediction`` are named tuples: immutable, with named fields, and as cheap
to make on the per-sample path as a plain tuple (``make bench`` measures it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

if TYPE_CHECKING:  # the profile type is only named here, never needed at run time
    from busenergy.profiles.profile import RouteProfile

_NAN = math.nan


class Sample(NamedTuple):
    """One telemetry sample (CONTRACT.md "Telemetry CSV"); NaN marks an empty value.

    Attributes
    ----------
    time : float
        Sample time [s].
    vehicle_id, route_id : str
        The bus; the route it is scheduled on (``""`` = unknown).
    lat, lon : float
        WGS84 position [deg].
    heading : float
        Clockwise from north [deg].
    speed : float
        Vehicle speed [m/s].
    distance : float
        Odometer [m].
    battery_voltage, battery_current : float
        Battery terminal voltage [V] and current [A] (> 0 discharges).
    drive_voltage, drive_current : float
        Traction inverter voltage [V] and current [A] (< 0 regenerates).
    bellow_front, bellow_rear, bellow_middle : float
        Air-suspension pressures [kPa].
    ambient_temperature : float
        Ambient air temperature [degC].
    soc : float
        Battery state of charge [%].
    """

    time: float
    vehicle_id: str
    route_id: str = ""
    lat: float = _NAN
    lon: float = _NAN
    heading: float = _NAN
    speed: float = _NAN
    distance: float = _NAN
    battery_voltage: float = _NAN
    battery_current: float = _NAN
    drive_voltage: float = _NAN
    drive_current: float = _NAN
    bellow_front: float = _NAN
    bellow_rear: float = _NAN
    bellow_middle: float = _NAN
    ambient_temperature: float = _NAN
    soc: float = _NAN


#: Sample fields in contract order (the telemetry CSV's columns).
SAMPLE_FIELDS: tuple[str, ...] = Sample._fields


@dataclass(frozen=True)
class TelemetryBatch:
    """What a bus sends at a time: one vehicle, about one second of samples, in time order.

    Attributes
    ----------
    vehicle_id : str
        The bus; every sample carries the same id.
    boot_id : str
        New each time the sender starts; ``seq`` counts within one boot.
    seq : int
        Per-vehicle sequence number of the batch within the boot (0, 1, 2, ...).
    samples : tuple of Sample
        The samples, in time order.
    columns : frozenset of str
        The telemetry columns the sender's feed has (a missing optional column is absent,
        an empty value in a present column is NaN); decides e.g. battery-only estimation.
    """

    vehicle_id: str
    boot_id: str
    seq: int
    samples: tuple[Sample, ...]
    columns: frozenset[str] = frozenset(SAMPLE_FIELDS)

    def __post_init__(self) -> None:
        if not self.vehicle_id:
            raise ValueError("a telemetry batch needs a vehicle_id")
        if self.seq < 0:
            raise ValueError(f"seq must be >= 0, got {self.seq}")

    @property
    def has_drivetrain(self) -> bool:
        """Whether the feed has the traction inverter's voltage and current."""
        return "drive_voltage" in self.columns and "drive_current" in self.columns


class Prediction(NamedTuple):
    """One prediction: a row of the predictions CSV (CONTRACT.md), then extras.

    Attributes
    ----------
    time : float
        The input sample's time [s].
    vehicle_id, route_id, trip : str
        Bus, route, trip identifier (unique within the store).
    distance : float
        Distance travelled since the trip started [m].
    progress : float
        Distance over the reference route length [1].
    normative_kwh : float
        Offline estimate of the whole trip, fixed during the trip [kWh].
    projected_kwh : float
        Current online estimate of the whole trip's energy [kWh].
    measured_kwh : float
        Battery energy measured since the trip started [kWh].
    estimated_kwh : float
        The model's estimate of the energy since the trip started [kWh].
    reliability : float
        SYSTEM.md 7's reliability [%].
    mass_kg : float
        Current mass estimate [kg].
    aux_gain : float
        Current auxiliary gain estimate [1].
    error_pct : float
        (estimated - measured) / measured [%].
    deviation_pct : float
        (projected - normative) / normative [%].
    remainder_kwh, source_kwh : float
        Both projection forms: measured so far plus predicted remainder, and the source's
        mass times the whole reference integral [kWh].
    drive_measured_kwh, aux_measured_kwh : float
        Measured drive-train and auxiliary energy since the trip started [kWh].
    checks : int
        Bit mask of the system checks (``busenergy.engine.checks.CHECKS``).
    bridged_kwh : float
        Part of ``measured_kwh`` that is the model's estimate over gaps in the data, not a
        measurement; the reliability counts it as possible error [kWh].
    projected_low_kwh, projected_high_kwh : float
        The contract's optional 90 % interval of ``projected_kwh`` (issue 12 point 6:
        past trips' error quantiles at this progress plus the filters' variance,
        :mod:`busenergy.engine.interval`); NaN where none is given [kWh].
    """

    time: float
    vehicle_id: str
    route_id: str
    trip: str
    distance: float
    progress: float
    normative_kwh: float
    projected_kwh: float
    measured_kwh: float
    estimated_kwh: float
    reliability: float
    mass_kg: float
    aux_gain: float
    error_pct: float
    deviation_pct: float
    remainder_kwh: float
    source_kwh: float
    drive_measured_kwh: float
    aux_measured_kwh: float
    checks: int
    bridged_kwh: float = 0.0
    projected_low_kwh: float = _NAN
    projected_high_kwh: float = _NAN

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (JSON-ready but for NaN), in column order."""
        return self._asdict()


#: Columns of a prediction, in order: the contract's first, then extras, then the
#: contract's optional interval columns (added last so that positional records stay valid).
PREDICTION_COLUMNS: tuple[str, ...] = Prediction._fields

#: Order in which reference-profile kinds are tried for a trip (SYSTEM.md 8: updated if
#: healthy, else base; a prior when the route has no history).
PROFILE_PREFERENCE: tuple[str, ...] = ("updated", "base", "prior")

#: Columns of the trips CSV (CONTRACT.md), in order; extra columns follow them.
TRIPS_COLUMNS: tuple[str, ...] = (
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


@dataclass(frozen=True)
class TripSummary:
    """One trip as the engine saw it (a row of the trips CSV, plus extra fields).

    Attributes
    ----------
    vehicle_id, route_id, trip : str
        Bus, route, trip identifier (unique within the store).
    start_time, end_time : float
        Departure from the start zone, arrival in the stop zone (or abandonment) [s].
    distance_m : float
        Distance travelled during the trip [m].
    measured_kwh : float
        Battery energy measured over the trip [kWh].
    normative_kwh : float
        Offline estimate for the trip [kWh].
    final_projected_kwh : float
        Last online projection of the trip energy [kWh].
    profile : str
        Reference profile used: ``base``, ``updated`` or ``prior``.
    status : str
        ``complete`` or ``abandoned``.
    drive_kwh, aux_kwh : float
        Measured drive-train and auxiliary energy [kWh] (NaN without drive-train data).
    mass_kg : float
        Final mass estimate [kg].
    aux_gain : float
        Final auxiliary gain estimate [1].
    flags : str
        Semicolon-separated flags raised during the trip (e.g. ``gap_bridged``).
    n_samples : int
        Samples used during the trip.
    bridged_s : float
        Time of the trip spent in gaps of the data, bridged with the model [s].
    bridged_kwh : float
        Part of ``measured_kwh`` that is the model's estimate over those gaps [kWh].
    """

    vehicle_id: str
    route_id: str
    trip: str
    start_time: float
    end_time: float
    distance_m: float
    measured_kwh: float
    normative_kwh: float
    final_projected_kwh: float
    profile: str
    status: str
    drive_kwh: float = _NAN
    aux_kwh: float = _NAN
    mass_kg: float = _NAN
    aux_gain: float = _NAN
    flags: str = ""
    n_samples: int = 0
    bridged_s: float = 0.0
    bridged_kwh: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, contract columns first."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TripSummary:
        """Inverse of :meth:`to_dict` (unknown keys are ignored)."""
        names = cls.__dataclass_fields__.keys()
        return cls(**{k: v for k, v in data.items() if k in names})


class ProfileStore(Protocol):
    """What the engine needs of a store. Every write is one transaction.

    - ``load_profile(route_id, kind)``: the newest profile of that kind, or None; raises
      :class:`~busenergy.errors.ProfileError` when the stored one is corrupt.
    - ``save_profile(profile)``: store a base/prior/updated profile as the newest of its kind.
    - ``new_trip_id(vehicle_id, route_id, start_time)``: an id unique within the store.
    - ``save_trip(summary, trip_profile)``: the trip summary and (when healthy) its trip
      profile, which then counts as pending for the next post-processing; False, storing
      nothing, when a trip of that vehicle and departure time is already stored (unless
      the new one :func:`supersedes` it).
    - ``pending_trip_profiles(route_id)``: stored trip profiles not yet averaged, oldest
      first, as (trip id, profile).
    - ``save_updated_profile(profile, consumed_trips)``: store an updated profile and mark
      those trip profiles consumed, atomically.
    - ``consume_trip_profiles(route_id, consumed_trips)``: mark trip profiles consumed
      without storing a profile (when their average was unhealthy).
    """

    def load_profile(self, route_id: str, kind: str) -> RouteProfile | None: ...

    def save_profile(self, profile: RouteProfile) -> None: ...

    def new_trip_id(self, vehicle_id: str, route_id: str, start_time: float) -> str: ...

    def save_trip(self, summary: TripSummary, trip_profile: RouteProfile | None) -> bool: ...

    def pending_trip_profiles(self, route_id: str) -> list[tuple[str, RouteProfile]]: ...

    def save_updated_profile(self, profile: RouteProfile, consumed_trips: list[str]) -> None: ...

    def consume_trip_profiles(self, route_id: str, consumed_trips: list[str]) -> None: ...


@dataclass(frozen=True)
class ProfileChoice:
    """The profile a new trip of a route uses, and what was passed over on the way.

    Attributes
    ----------
    kind : str
        ``updated``, ``base`` or ``prior``.
    profile : RouteProfile
        The chosen, healthy profile.
    skipped : tuple of str
        One line per profile passed over (corrupt or unhealthy), saying why.
    """

    kind: str
    profile: RouteProfile
    skipped: tuple[str, ...] = ()


def supersedes(new: TripSummary, stored_status: str, stored_flags: str) -> bool:
    """True when ``new`` replaces the stored trip of the same vehicle and departure time.

    A trip is its vehicle and departure time, stored once; the one exception is a trip cut
    off by the end of its data (``abandoned``, flag ``stream_ended``) that a later run over
    more data (overlapping files, the rest of the day) sees ``complete``.
    """
    return (
        new.status == "complete"
        and stored_status == "abandoned"
        and "stream_ended" in stored_flags.split(";")
    )


def choose_profile(
    load: Callable[[str], RouteProfile | None],
    route_id: str,
    use_updated: bool = True,
) -> tuple[ProfileChoice | None, tuple[str, ...]]:
    """The one profile-selection policy (SYSTEM.md 8): updated if healthy, else base, else prior.

    Parameters
    ----------
    load : callable
        ``load(kind)`` returns the route's newest profile of that kind, or None, and
        raises :class:`~busenergy.errors.ProfileError` for a corrupt one.
    route_id : str
        The route (named in the reasons).
    use_updated : bool
        False stays on the base profile (the source's scenario 1).

    Returns
    -------
    (choice, skipped)
        The choice (None when no usable profile exists) and the reasons for every profile
        passed over.
    """
    from busenergy.errors import ProfileError

    skipped: list[str] = []
    for kind in PROFILE_PREFERENCE:
        if kind == "updated" and not use_updated:
            continue
        try:
            profile = load(kind)
        except ProfileError as exc:
            skipped.append(str(exc))
            continue
        if profile is None:
            continue
        problems = profile.health()
        if problems:
            skipped.append(
                f"{kind} profile of route {route_id} is unhealthy: " + "; ".join(problems)
            )
            continue
        return ProfileChoice(kind, profile, tuple(skipped)), tuple(skipped)
    return None, tuple(skipped)


__all__ = [
    "PREDICTION_COLUMNS",
    "PROFILE_PREFERENCE",
    "SAMPLE_FIELDS",
    "TRIPS_COLUMNS",
    "Prediction",
    "ProfileChoice",
    "ProfileStore",
    "Sample",
    "TelemetryBatch",
    "TripSummary",
    "choose_profile",
    "supersedes",
]

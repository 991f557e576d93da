"""The vehicles' positions as a GTFS-Realtime feed, with busenergy's extension.

:func:`vehicle_positions_feed` builds the ``FeedMessage`` behind the service's
``GET /gtfs-rt/vehicle-positions`` (CONTRACT.md "Live service"): GTFS-Realtime 2.0,
``FULL_DATASET``, one ``FeedEntity`` per vehicle with a ``VehiclePosition``:

- ``vehicle.id`` = our vehicle id; ``position`` latitude, longitude, bearing (our heading)
  and speed [m/s] (GTFS-Realtime's unit too), left out when latitude or longitude is NaN;
  ``timestamp`` = the sample time in whole POSIX seconds;
- ``trip.route_id`` = our route id while the bus is on a trip (we set no ``trip_id``: ours
  are not GTFS schedule trips);
- the extension ``busenergy.v1.bus_energy`` (field 9401, GTFS-Realtime's private-use range
  9000-9999; ``proto/busenergy/v1/gtfs_rt_ext.proto``): state of charge, the trip's
  normative, projected (with its 90 % interval), measured energy, progress, reliability,
  our trip id and route id. Unknown (NaN, ``""``) values are left unset.

Feeds parse with the ``gtfs-realtime-bindings`` (``google.transit.gtfs_realtime_pb2``); the
extension is read with ``vehicle.Extensions[gtfs_rt_ext_pb2.bus_energy]`` once
``busenergy.wire`` (which registers it in the same descriptor pool) is imported, or with
:func:`vehicle_positions_from_feed`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any, Final

from google.protobuf.message import DecodeError
from google.transit import gtfs_realtime_pb2

from busenergy.wire._pb import gtfs_rt_ext_pb2
from busenergy.wire.errors import WireError

#: The extension's field number on ``transit_realtime.VehiclePosition`` (private-use range).
EXTENSION_FIELD_NUMBER: Final = 9401

#: GTFS-Realtime version written in the feed header.
GTFS_REALTIME_VERSION: Final = "2.0"

_NAN = math.nan

# VehiclePositionInput field -> BusEnergyVehicle field, for the numbers
_EXTENSION_NUMBERS: Final = (
    ("soc", "state_of_charge_pct"),
    ("normative_kwh", "normative_kwh"),
    ("projected_kwh", "projected_kwh"),
    ("projected_low_kwh", "projected_low_kwh"),
    ("projected_high_kwh", "projected_high_kwh"),
    ("measured_kwh", "measured_kwh"),
    ("progress", "progress"),
    ("reliability", "reliability_pct"),
)


@dataclass(frozen=True)
class VehiclePositionInput:
    """One vehicle's latest state, as the GTFS-Realtime feed shows it. NaN = unknown.

    Attributes
    ----------
    vehicle_id : str
        The bus (non-empty).
    route_id : str
        Its route (``""`` = unknown).
    trip : str
        Our trip id while on a trip, ``""`` when idle.
    lat, lon : float
        WGS84 position [deg].
    heading : float
        Clockwise from north, 0..360 [deg].
    speed : float
        Vehicle speed [m/s].
    time : float
        Time of the sample [s].
    soc : float
        Battery state of charge [%].
    normative_kwh, projected_kwh : float
        The trip's offline estimate and current online projection [kWh].
    projected_low_kwh, projected_high_kwh : float
        The projection's 90 % interval [kWh].
    measured_kwh : float
        Battery energy since the trip started [kWh].
    progress : float
        Distance over the reference route length [0..1].
    reliability : float
        Reliability of the projection [%].
    """

    vehicle_id: str
    route_id: str = ""
    trip: str = ""
    lat: float = _NAN
    lon: float = _NAN
    heading: float = _NAN
    speed: float = _NAN
    time: float = _NAN
    soc: float = _NAN
    normative_kwh: float = _NAN
    projected_kwh: float = _NAN
    projected_low_kwh: float = _NAN
    projected_high_kwh: float = _NAN
    measured_kwh: float = _NAN
    progress: float = _NAN
    reliability: float = _NAN

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle_id, str) or not self.vehicle_id:
            raise WireError("a vehicle position needs a non-empty vehicle_id")
        for name in ("route_id", "trip"):
            if not isinstance(getattr(self, name), str):
                raise WireError(f"{name} must be a string ('' = none)")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (NaN kept)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VehiclePositionInput:
        """Inverse of :meth:`to_dict` (unknown keys are ignored)."""
        names = cls.__dataclass_fields__.keys()
        return cls(**{k: v for k, v in data.items() if k in names})


def vehicle_positions_feed(vehicles: Iterable[VehiclePositionInput], timestamp_s: float) -> bytes:
    """A serialized GTFS-Realtime ``FeedMessage`` of the vehicles' positions.

    Parameters
    ----------
    vehicles : iterable of VehiclePositionInput
        One entry per vehicle (vehicle ids must be unique: they are the entity ids).
    timestamp_s : float
        The feed's time (POSIX; written as whole seconds) [s].

    Returns
    -------
    bytes
        The serialized ``transit_realtime.FeedMessage``.

    Raises
    ------
    WireError
        For a negative or non-finite ``timestamp_s`` or a vehicle id given twice.
    """
    if not math.isfinite(timestamp_s) or timestamp_s < 0:
        raise WireError(f"feed timestamp must be finite POSIX seconds >= 0, got {timestamp_s!r}")
    feed = gtfs_realtime_pb2.FeedMessage()
    feed.header.gtfs_realtime_version = GTFS_REALTIME_VERSION
    feed.header.incrementality = gtfs_realtime_pb2.FeedHeader.FULL_DATASET
    feed.header.timestamp = int(timestamp_s)
    seen: set[str] = set()
    for v in vehicles:
        if v.vehicle_id in seen:
            raise WireError(
                f"vehicle {v.vehicle_id!r} appears twice; a feed has one entity per vehicle"
            )
        seen.add(v.vehicle_id)
        entity = feed.entity.add()
        entity.id = v.vehicle_id
        _fill_vehicle(entity.vehicle, v)
    out: bytes = feed.SerializeToString()
    return out


def vehicle_positions_from_feed(data: bytes) -> tuple[VehiclePositionInput, ...]:
    """The vehicles of a feed made by :func:`vehicle_positions_feed` (for clients and tests).

    Parameters
    ----------
    data : bytes
        A serialized GTFS-Realtime ``FeedMessage``.

    Returns
    -------
    tuple of VehiclePositionInput
        One per entity with a vehicle position; positions come back as GTFS-Realtime's
        32-bit floats, the time in whole seconds, NaN for what is not set.

    Raises
    ------
    WireError
        For bytes that are not a GTFS-Realtime feed.
    """
    feed = gtfs_realtime_pb2.FeedMessage()
    try:
        feed.ParseFromString(bytes(data))
    except (DecodeError, TypeError) as exc:
        raise WireError(f"not a GTFS-Realtime FeedMessage ({exc})") from exc
    out = []
    for entity in feed.entity:
        if not entity.HasField("vehicle"):
            continue
        vp = entity.vehicle
        ext = vp.Extensions[gtfs_rt_ext_pb2.bus_energy]
        pos = vp.position if vp.HasField("position") else None
        numbers = {
            ours: getattr(ext, theirs) if ext.HasField(theirs) else _NAN
            for ours, theirs in _EXTENSION_NUMBERS
        }
        out.append(
            VehiclePositionInput(
                vehicle_id=vp.vehicle.id or entity.id,
                route_id=ext.route_id or vp.trip.route_id,
                trip=ext.trip,
                lat=pos.latitude if pos is not None else _NAN,
                lon=pos.longitude if pos is not None else _NAN,
                heading=pos.bearing if pos is not None and pos.HasField("bearing") else _NAN,
                speed=pos.speed if pos is not None and pos.HasField("speed") else _NAN,
                time=float(vp.timestamp) if vp.HasField("timestamp") else _NAN,
                **numbers,
            )
        )
    return tuple(out)


def _fill_vehicle(vp: Any, v: VehiclePositionInput) -> None:
    """Fill one ``VehiclePosition`` (and its extension) from a vehicle's state."""
    vp.vehicle.id = v.vehicle_id
    if math.isfinite(v.lat) and math.isfinite(v.lon):
        vp.position.latitude = v.lat
        vp.position.longitude = v.lon
        if math.isfinite(v.heading):
            vp.position.bearing = v.heading
        if math.isfinite(v.speed):
            vp.position.speed = v.speed
    if math.isfinite(v.time) and v.time >= 0:
        vp.timestamp = int(v.time)
    if v.trip and v.route_id:
        vp.trip.route_id = v.route_id
    ext = vp.Extensions[gtfs_rt_ext_pb2.bus_energy]
    ext.SetInParent()
    for ours, theirs in _EXTENSION_NUMBERS:
        value = getattr(v, ours)
        if math.isfinite(value):
            setattr(ext, theirs, value)
    if v.trip:
        ext.trip = v.trip
    if v.route_id:
        ext.route_id = v.route_id


__all__ = [
    "EXTENSION_FIELD_NUMBER",
    "GTFS_REALTIME_VERSION",
    "VehiclePositionInput",
    "vehicle_positions_feed",
    "vehicle_positions_from_feed",
]

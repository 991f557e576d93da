"""The GTFS-Realtime VehiclePositions feed of the fleet (``GET /gtfs-rt/vehicle-positions``).

The service's vehicle states become :class:`~busenergy.wire.VehiclePositionInput` and the
wire format builds the ``FeedMessage`` (:func:`busenergy.wire.vehicle_positions_feed`:
position, bearing, speed, the sample's timestamp, and busenergy's extension 9401 with state
of charge and the predicted trip energy). Every vehicle the service has seen is in the
feed; a consumer judges freshness by each position's ``timestamp``. ``?format=json`` shows
the same message through protobuf's JSON mapping (extension included) for debugging.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from busenergy.service.core import VehicleStatus


def position_input(status: VehicleStatus) -> Any:
    """One vehicle's :class:`~busenergy.wire.VehiclePositionInput`."""
    from busenergy.wire import VehiclePositionInput

    s, p = status.sample, status.prediction
    nan = math.nan
    return VehiclePositionInput(
        vehicle_id=status.vehicle_id,
        route_id=status.route_id,
        trip=status.trip,
        lat=s.lat if s else nan,
        lon=s.lon if s else nan,
        heading=s.heading if s else nan,
        speed=s.speed if s else nan,
        time=s.time if s else nan,
        soc=s.soc if s else nan,
        normative_kwh=p.normative_kwh if p else nan,
        projected_kwh=p.projected_kwh if p else nan,
        measured_kwh=p.measured_kwh if p else nan,
        progress=p.progress if p else nan,
        reliability=p.reliability if p else nan,
    )


def feed_bytes(vehicles: Iterable[VehicleStatus], timestamp_s: float) -> bytes:
    """The serialized ``FeedMessage`` of ``vehicles`` at ``timestamp_s`` (POSIX) [s]."""
    from busenergy.wire import vehicle_positions_feed

    return vehicle_positions_feed([position_input(v) for v in vehicles], timestamp_s)


def feed_json(vehicles: Iterable[VehicleStatus], timestamp_s: float) -> dict[str, Any]:
    """The same feed through protobuf's JSON mapping (field names as in the .proto)."""
    from google.protobuf.json_format import MessageToDict
    from google.transit import gtfs_realtime_pb2

    msg = gtfs_realtime_pb2.FeedMessage()
    msg.ParseFromString(feed_bytes(vehicles, timestamp_s))
    out: dict[str, Any] = MessageToDict(msg, preserving_proto_field_name=True)
    return out


__all__ = ["feed_bytes", "feed_json", "position_input"]

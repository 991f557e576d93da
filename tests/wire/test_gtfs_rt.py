"""The GTFS-Realtime vehicle-positions feed parses with the bindings, extension included."""

from __future__ import annotations

import math

import numpy as np
import pytest
from google.transit import gtfs_realtime_pb2

from busenergy.wire import (
    VehiclePositionInput,
    WireError,
    vehicle_positions_feed,
    vehicle_positions_from_feed,
)
from busenergy.wire._pb import gtfs_rt_ext_pb2
from busenergy.wire.gtfs_rt import EXTENSION_FIELD_NUMBER

ON_TRIP = VehiclePositionInput(
    vehicle_id="bus-000",
    route_id="401-A",
    trip="401-A/bus-000/3",
    lat=51.4442,
    lon=5.4788,
    heading=278.5,
    speed=8.25,
    time=1_768_194_000.7,
    soc=81.5,
    normative_kwh=24.0,
    projected_kwh=25.5,
    projected_low_kwh=23.0,
    projected_high_kwh=28.0,
    measured_kwh=10.25,
    progress=0.375,
    reliability=87.5,
)
IDLE_NO_FIX = VehiclePositionInput(vehicle_id="bus-001", route_id="401-B", soc=60.0)


def parse(data: bytes) -> gtfs_realtime_pb2.FeedMessage:
    feed = gtfs_realtime_pb2.FeedMessage()
    feed.ParseFromString(data)
    return feed


def test_feed_parses_with_the_bindings() -> None:
    feed = parse(vehicle_positions_feed([ON_TRIP, IDLE_NO_FIX], 1_768_194_001.9))
    assert feed.header.gtfs_realtime_version == "2.0"
    assert feed.header.incrementality == gtfs_realtime_pb2.FeedHeader.FULL_DATASET
    assert feed.header.timestamp == 1_768_194_001
    assert [e.id for e in feed.entity] == ["bus-000", "bus-001"]
    vp = feed.entity[0].vehicle
    assert vp.vehicle.id == "bus-000" and vp.timestamp == 1_768_194_000
    assert vp.trip.route_id == "401-A" and not vp.trip.trip_id  # ours is not a GTFS trip
    # position is float32 in GTFS-Realtime: compare at its resolution
    np.testing.assert_allclose(
        [vp.position.latitude, vp.position.longitude, vp.position.bearing, vp.position.speed],
        [51.4442, 5.4788, 278.5, 8.25],
        rtol=1e-7,
    )
    idle = feed.entity[1].vehicle
    assert not idle.HasField("position") and not idle.HasField("trip")
    assert not idle.HasField("timestamp")


def test_extension_reads_back() -> None:
    feed = parse(vehicle_positions_feed([ON_TRIP, IDLE_NO_FIX], 0))
    ext = feed.entity[0].vehicle.Extensions[gtfs_rt_ext_pb2.bus_energy]
    assert (ext.state_of_charge_pct, ext.projected_kwh, ext.reliability_pct) == (81.5, 25.5, 87.5)
    assert (ext.projected_low_kwh, ext.projected_high_kwh, ext.progress) == (23.0, 28.0, 0.375)
    assert (ext.trip, ext.route_id, ext.measured_kwh) == ("401-A/bus-000/3", "401-A", 10.25)
    idle = feed.entity[1].vehicle.Extensions[gtfs_rt_ext_pb2.bus_energy]
    assert idle.state_of_charge_pct == 60.0
    assert not idle.HasField("projected_kwh") and not idle.HasField("trip")


def test_feed_round_trips_through_the_reader() -> None:
    back = vehicle_positions_from_feed(vehicle_positions_feed([ON_TRIP, IDLE_NO_FIX], 5))
    a, b = back
    assert (a.vehicle_id, a.route_id, a.trip, a.time) == (
        "bus-000",
        "401-A",
        ON_TRIP.trip,
        1.768194e9,
    )
    assert math.isclose(a.lat, ON_TRIP.lat, rel_tol=1e-7) and a.projected_kwh == 25.5
    assert b.vehicle_id == "bus-001" and math.isnan(b.lat) and math.isnan(b.projected_kwh)
    assert b.soc == 60.0 and b.trip == ""


def test_extension_lives_in_the_bindings_pool_at_a_private_number() -> None:
    ext = gtfs_rt_ext_pb2.bus_energy
    vp = gtfs_realtime_pb2.VehiclePosition.DESCRIPTOR
    assert ext.containing_type is vp  # the same descriptor, not a copy
    assert gtfs_rt_ext_pb2.DESCRIPTOR.dependencies[0] is gtfs_realtime_pb2.DESCRIPTOR
    assert gtfs_realtime_pb2.DESCRIPTOR.name == "gtfs-realtime.proto"
    assert ext.number == EXTENSION_FIELD_NUMBER == 9401
    assert 9000 <= ext.number <= 9999  # GTFS-Realtime's private-use range
    assert any(lo <= ext.number < hi for lo, hi in vp.extension_ranges)


def test_empty_feed_and_bad_input() -> None:
    assert len(parse(vehicle_positions_feed([], 10)).entity) == 0
    with pytest.raises(WireError, match="feed timestamp must be finite"):
        vehicle_positions_feed([], math.nan)
    with pytest.raises(WireError, match="appears twice"):
        vehicle_positions_feed([IDLE_NO_FIX, IDLE_NO_FIX], 0)
    with pytest.raises(WireError, match="non-empty vehicle_id"):
        VehiclePositionInput(vehicle_id="")
    with pytest.raises(WireError, match="not a GTFS-Realtime FeedMessage"):
        vehicle_positions_from_feed(b"\xff\xff")


def test_input_to_dict_round_trips() -> None:
    assert VehiclePositionInput.from_dict(ON_TRIP.to_dict()) == ON_TRIP

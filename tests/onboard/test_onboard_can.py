"""CAN decoding with fms.dbc: PGNs, round trips through recorded logs, staleness, live bus."""

from __future__ import annotations

import asyncio
import math
import time

import can
import numpy as np
import pytest
from numpy.testing import assert_allclose

from busenergy.onboard import (
    CONTRACT_SIGNALS,
    AssemblerSettings,
    CanBusSource,
    CanDecoder,
    CanLogSource,
    OnboardError,
    SampleAssembler,
    encode_samples_to_can,
    load_fms_database,
)
from busenergy.onboard.canbus import j1939_pgn, max_valid_raw, resolution
from busenergy.records import Sample

# J1939-71 / FMS-Standard PGNs (decimal) of the messages the DBC must describe.
EXPECTED_PGNS = {
    "CCVS1": 65265,
    "VDHR": 65217,
    "AMB": 65269,
    "ASC4": 65112,
    "HVESSD1": 61584,
    "HVESSD2": 61585,
    "VP": 65267,
    "VDS": 65256,
}


def collect(source) -> list[Sample]:
    async def run() -> list[Sample]:
        return [s async for s in source.samples()]

    return asyncio.run(run())


def test_dbc_has_the_documented_pgns_and_every_contract_signal():
    db = load_fms_database()
    pgns = {m.name: j1939_pgn(m.frame_id) for m in db.messages}
    for name, pgn in EXPECTED_PGNS.items():
        assert pgns[name] == pgn, name
    names = {s.name for m in db.messages for s in m.signals}
    for cs in CONTRACT_SIGNALS:
        assert set(cs.signals) <= names, cs.column
    assert all(m.is_extended_frame for m in db.messages)
    # SPN 84: 1/256 km/h per bit; SPN 917: 5 m per bit; SPN 171: 0.03125 degC, -273
    assert db.get_message_by_name("CCVS1").get_signal_by_name(
        "WheelBasedVehicleSpeed"
    ).scale == pytest.approx(1 / 256)
    vdhr = db.get_message_by_name("VDHR").get_signal_by_name("HighResolutionTotalVehicleDistance")
    assert vdhr.scale == 5
    amb = db.get_message_by_name("AMB").get_signal_by_name("AmbientAirTemperature")
    assert (amb.scale, amb.offset) == (0.03125, -273)


def test_pgn_ignores_priority_and_source_address():
    assert j1939_pgn(0x18FEF100) == 65265
    assert j1939_pgn(0x0CFEF1EE) == 65265  # priority 3, SA 0xEE
    # PDU1: the PS byte is a destination address, not part of the PGN (Request, 59904)
    assert j1939_pgn(0x18EA00F9) == 59904
    assert j1939_pgn(0x18EAFFF9) == 59904


def test_valid_range_is_j1939s():
    assert max_valid_raw(8) == 0xFA
    assert max_valid_raw(16) == 0xFAFF
    assert max_valid_raw(32) == 0xFAFFFFFF
    assert max_valid_raw(2) == 3


def test_decoder_matches_on_pgn_and_counts_what_it_cannot_use():
    dec = CanDecoder()
    speed_raw = round(36.0 * 256)  # 36 km/h
    data = bytes([0xFF]) + speed_raw.to_bytes(2, "little") + bytes([0xFF] * 5)
    # another source address and priority: same PGN 65265
    assert dec.feed(can.Message(timestamp=1.0, arbitration_id=0x0CFEF127, data=data))
    assert dec.value("WheelBasedVehicleSpeed", 1.0, 1.0) == pytest.approx(36.0)
    assert not dec.feed(can.Message(arbitration_id=0x123, is_extended_id=False, data=data))
    assert not dec.feed(can.Message(arbitration_id=0x18FEEE00, data=data))  # ET1: not in DBC
    assert not dec.feed(can.Message(arbitration_id=0x18FEF100, data=b"\x00\x01"))
    c = dec.counters
    assert (c.frames, c.decoded, c.standard_id, c.unknown, c.bad_length) == (4, 1, 1, 1, 1)


def test_not_available_and_error_values_are_nan():
    dec = CanDecoder()
    data = bytes([0xFF, 0xFF, 0xFF, 0xFE, 0x00, 0x00, 0x00, 0x00])  # speed raw 0xFEFF: error
    dec.feed(can.Message(timestamp=0.0, arbitration_id=0x18FEF100, data=data))
    assert math.isnan(dec.value("WheelBasedVehicleSpeed", 0.0, 1.0))
    assert dec.counters.not_available >= 1


def round_trip(samples: list[Sample], tmp_path, suffix: str) -> list[Sample]:
    frames = encode_samples_to_can(samples)
    path = tmp_path / f"bus{suffix}"
    with can.Logger(str(path)) as logger:
        for f in frames:
            logger.on_message_received(f)
    return collect(CanLogSource(path, samples[0].vehicle_id))


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_log_round_trip_within_dbc_resolution(short_samples, tmp_path, suffix):
    samples = short_samples[:3000]  # 5 minutes of 10 Hz
    got = round_trip(samples, tmp_path, suffix)
    assert len(got) == len(samples)
    assert_allclose([g.time for g in got], [s.time for s in samples], atol=1e-6)
    db = load_fms_database()
    for cs in CONTRACT_SIGNALS:
        col = cs.column
        want = np.array([getattr(s, col) for s in samples])
        have = np.array([getattr(g, col) for g in got])
        assert np.array_equal(np.isnan(want), np.isnan(have)), col
        ok = ~np.isnan(want)
        # half the resolution, plus the log format's float rounding of the timestamp
        half = resolution(col, db) / 2
        assert_allclose(have[ok], want[ok], rtol=0, atol=half * 1.0001 + 1e-9, err_msg=col)
    # the round trip is not a no-op: speeds are quantised to 1/256 km/h
    speeds = np.array([g.speed for g in got])
    assert np.all(np.abs(speeds * 3.6 * 256 - np.round(speeds * 3.6 * 256)) < 1e-6)


def test_negative_current_and_nan_travel(tmp_path):
    s = [
        Sample(100.0 + k / 10, "bus9", battery_voltage=640.0, battery_current=-120.5, speed=3.0)
        for k in range(20)
    ]
    got = round_trip(s, tmp_path, ".asc")
    assert got[5].battery_current == pytest.approx(-120.5, abs=0.025)
    assert math.isnan(got[5].drive_current)  # not sent: J1939 "not available"
    assert math.isnan(got[5].lat)


def test_opposite_current_sign_is_configurable():
    s = [Sample(10.0, "b", battery_current=50.0)]
    frames = encode_samples_to_can(s, battery_current_sign=-1.0)
    plain, flipped = CanDecoder(), CanDecoder(battery_current_sign=-1.0)
    for f in frames:
        plain.feed(f)
        flipped.feed(f)
    assert plain.value("HVESSCurrent", 10.0, 1.0) == pytest.approx(-50.0)
    assert flipped.value("HVESSCurrent", 10.0, 1.0) == pytest.approx(50.0)


def test_stale_values_become_nan_by_their_message_rate():
    dec = CanDecoder()
    for f in encode_samples_to_can([Sample(0.0, "b", speed=10.0, distance=1000.0)]):
        dec.feed(f)
    asm = SampleAssembler("b", dec, settings=AssemblerSettings(stale_s=1.0))
    assert asm.tick(0.5).speed == pytest.approx(10.0, abs=0.001)
    assert math.isnan(asm.tick(1.5).speed)  # CCVS1, 100 ms: stale after 1 s
    assert asm.tick(2.0).distance == pytest.approx(1000.0)  # VDHR, 1 s: lives 2.5 s
    assert math.isnan(asm.tick(3.0).distance)
    assert asm.counters.missing["speed"] == 3  # ticks at 1.5, 2.0 and 3.0 s
    assert "speed" in asm.columns()


def test_assembler_rate_and_gap(short_samples):
    samples = short_samples[:600]  # 60 s at 10 Hz
    late = [s._replace(time=s.time + 3600.0) for s in samples[:100]]  # an hour later
    frames = encode_samples_to_can(samples + late)
    got10 = collect(CanLogSource(frames, "bus1"))
    assert len(got10) == 700  # no samples for the silent hour
    dt = np.diff([g.time for g in got10[:600]])
    assert_allclose(dt, 0.1, atol=1e-6)
    got5 = collect(CanLogSource(frames, "bus1", settings=AssemblerSettings(rate_hz=5.0)))
    assert 345 <= len(got5) <= 352
    assert_allclose(np.diff([g.time for g in got5[:250]]), 0.2, atol=1e-6)


def test_replay_speed_paces_the_log(short_samples):
    frames = encode_samples_to_can(short_samples[:21])  # 2 s of log
    t0 = time.perf_counter()
    got = collect(CanLogSource(frames, "bus1", speed=10.0))
    elapsed = time.perf_counter() - t0
    assert len(got) == 21
    assert elapsed >= 0.18  # 2 s of log at 10x is 0.2 s of wall time


def test_bad_log_path_is_a_clear_error(tmp_path):
    with pytest.raises(OnboardError, match="does not exist"):
        collect(CanLogSource(tmp_path / "missing.asc", "bus1"))


async def test_live_virtual_bus():
    channel = f"busenergy-test-{time.monotonic_ns()}"
    rx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    tx = can.Bus(interface="virtual", channel=channel)
    source = CanBusSource(rx, "bus7", own_bus=True)
    got: list[Sample] = []

    async def send() -> None:
        for k in range(15):
            sample = Sample(time.time(), "bus7", speed=8.0 + k * 0.01, battery_voltage=650.0)
            for f in encode_samples_to_can([sample]):
                tx.send(f)
            await asyncio.sleep(0.02)

    sender = asyncio.create_task(send())
    async for s in source.samples():
        got.append(s)
        if len(got) == 5:
            source.stop()
    await sender
    tx.shutdown()
    assert len(got) >= 5
    last = got[-1]
    assert last.vehicle_id == "bus7"
    assert last.battery_voltage == pytest.approx(650.0, abs=0.025)
    assert 8.0 <= last.speed <= 8.2
    assert source.decoder.counters.decoded > 0

"""NMEA 0183 through pynmea2: fixes, no-fix, bad lines counted and survived, GPS + CAN."""

from __future__ import annotations

import asyncio
import calendar
import io
import math

import pytest
from numpy.testing import assert_allclose

from busenergy.onboard import (
    CanLogSource,
    GpsTracker,
    NmeaParser,
    encode_samples_to_can,
    format_gga,
    format_rmc,
)
from busenergy.onboard.gps import KNOT_M_S, parse_nmea, read_nmea_lines

# The RMC/GGA examples of the NMEA 0183 references (e.g. gpsd's "NMEA Revealed"):
# 12:35:19 UTC on 23 March 1994, 48 07.038' N 11 31.000' E, 22.4 knots, course 84.4.
RMC = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A"
GGA = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"


def test_reference_sentences():
    p = NmeaParser()
    rmc = p.parse(RMC)
    gga = p.parse(GGA)
    assert rmc is not None and gga is not None
    t = calendar.timegm((1994, 3, 23, 12, 35, 19))
    assert rmc.time_s == t and gga.time_s == t  # GGA takes the date of the last RMC
    assert rmc.valid and gga.valid and gga.quality == 1
    assert rmc.lat == pytest.approx(48 + 7.038 / 60)
    assert rmc.lon == pytest.approx(11 + 31.0 / 60)
    assert rmc.speed_m_s == pytest.approx(22.4 * 1852 / 3600)
    assert rmc.course_deg == pytest.approx(84.4)


def test_no_fix_and_bad_lines_are_counted_not_fatal():
    lines = [
        RMC,
        "$GPRMC,123520,V,,,,,,,230394,,,N*" + "00",  # wrong checksum
        format_rmc(764426120.0, math.nan, math.nan, 0.0, 0.0),  # status V: no fix
        RMC[:-2] + "00",  # bad checksum
        "$GPRMC,123519,A,4807.038,N",  # no checksum at all
        "not nmea at all",
        "",
        "$GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1*39",  # other sentence type
        format_gga(764426121.0, math.nan, math.nan, 0),  # GGA quality 0
        GGA,
    ]
    p = NmeaParser()
    updates = list(parse_nmea(lines, p))
    c = p.counters
    assert c.lines == len(lines)
    assert (c.rmc, c.gga, c.no_fix) == (2, 2, 2)
    assert c.bad_checksum == 3
    assert c.parse_errors == 2
    assert c.ignored == 1
    tracker = GpsTracker()
    for u in updates[:2]:  # a fix, then RMC status V
        tracker.apply(u, received_s=0.0)
    assert math.isnan(tracker.position(0.0)[0])
    tracker.apply(updates[-1], received_s=1.0)  # GGA with a fix again
    assert tracker.position(1.0)[0] == pytest.approx(48 + 7.038 / 60)


def test_fix_goes_stale():
    t = GpsTracker(max_age_s=2.5)
    u = NmeaParser().parse(RMC)
    assert u is not None
    t.apply(u, received_s=100.0)
    assert t.fresh(102.0)
    assert not t.fresh(103.0)
    assert all(math.isnan(v) for v in t.position(103.0))


def test_written_sentences_parse_back():
    p = NmeaParser()
    for lat, lon in [(51.4442, 5.4788), (-33.8688, 151.2093), (40.7128, -74.0060)]:
        u = p.parse(format_rmc(1_700_000_000.5, lat, lon, 11.0, 278.25))
        assert u is not None and u.valid
        assert_allclose([u.lat, u.lon], [lat, lon], atol=2e-7)
        assert u.speed_m_s == pytest.approx(11.0, abs=0.005 * KNOT_M_S)
        assert u.course_deg == pytest.approx(278.25)
        assert u.time_s == pytest.approx(1_700_000_000.5)


def test_lines_from_a_file_and_from_streams(tmp_path):
    path = tmp_path / "gps.nmea"
    path.write_text(RMC + "\r\n" + GGA + "\r\n", encoding="ascii")
    assert list(read_nmea_lines(path)) == [RMC, GGA]
    assert list(read_nmea_lines(io.StringIO(RMC + "\n" + GGA + "\n"))) == [RMC, GGA]
    raw = io.BytesIO((RMC + "\r\n").encode() + b"\xff\xfe garbage\r\n")
    lines = list(read_nmea_lines(raw))
    assert lines[0] == RMC
    p = NmeaParser()
    assert p.parse(lines[1]) is None and p.counters.parse_errors == 1


def test_gps_position_overrides_can_and_falls_back_without_a_fix(short_samples):
    samples = short_samples[:400]  # 40 s
    frames = encode_samples_to_can(samples)
    # a 1 Hz receiver 0.001 deg north of the CAN position, with no fix between 10 and 20 s
    lines = []
    for s in samples[::10]:
        rel = s.time - samples[0].time
        lat = s.lat + 0.001 if not (10.0 <= rel < 20.0) else math.nan
        lines.append(format_rmc(s.time, lat, s.lon, s.speed, s.heading))
        lines.append(format_gga(s.time, lat, s.lon, 1 if lat == lat else 0))
    source = CanLogSource(frames, "bus1", gps=lines)

    async def run():
        return [x async for x in source.samples()]

    got = asyncio.run(run())
    assert len(got) == 400
    t0 = samples[0].time
    for i, (g, s) in enumerate(zip(got, samples, strict=True)):
        rel = round(g.time - t0, 3)
        held = samples[i // 10 * 10]  # the fix of the last whole second
        if 1.0 <= rel < 10.0 or 21.0 <= rel < 39.0:
            assert g.lat == pytest.approx(held.lat + 0.001, abs=2e-7), rel  # NMEA's
        elif 10.0 < rel < 20.0:
            assert g.lat == pytest.approx(s.lat, abs=1e-7), rel  # CAN Vehicle Position
    assert source.assembler.counters.gps_fallback >= 90
    assert source.nmea.counters.no_fix == 20

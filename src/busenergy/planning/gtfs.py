"""Blocks from a GTFS feed: ``trips.txt`` ``block_id`` and the times of ``stop_times.txt``.

A GTFS block is the sequence of trips one vehicle drives. Each trip becomes a planned leg:
departure at its first stop's ``departure_time``, arrival at its last stop's
``arrival_time`` (seconds after midnight of the service day, past 24:00 as GTFS allows),
route from a map of GTFS ``route_id`` (optionally ``route_id:direction_id``) to the routes
file's ids. Layovers are the gaps between a block's trips; GTFS carries no deadhead, so
none is counted. Trips of routes the map does not name keep the GTFS id (flagged
``no_profile`` by the forecast). Read with the standard library (no GTFS package needed).
"""

from __future__ import annotations

import csv
import io
import zipfile
from collections.abc import Mapping
from pathlib import Path

from busenergy.errors import ScheduleError
from busenergy.planning.schedule import Block, PlannedLeg, parse_time_s


def _table(z: zipfile.ZipFile, name: str, source: str) -> list[dict[str, str]]:
    try:
        raw = z.read(name)
    except KeyError:
        raise ScheduleError(f"GTFS feed {source} has no {name}") from None
    text = raw.decode("utf-8-sig")
    return [
        {k.strip(): (v or "").strip() for k, v in r.items()}
        for r in csv.DictReader(io.StringIO(text))
    ]


def blocks_from_gtfs(
    feed: str | Path,
    route_map: Mapping[str, str],
    service_id: str | None = None,
) -> list[Block]:
    """The blocks of a GTFS feed (a ``.zip``), one per ``block_id``.

    Parameters
    ----------
    feed : path
        The GTFS zip file.
    route_map : mapping
        GTFS ``route_id`` or ``route_id:direction_id`` to the routes file's route id.
    service_id : str, optional
        Only trips of this ``service_id`` (a feed's weekday, say); default: all.

    Returns
    -------
    list of Block
        Block ids as in the feed, no vehicle assigned (the schedule CSV assigns buses).
    """
    p = Path(feed)
    try:
        z = zipfile.ZipFile(p)
    except (OSError, zipfile.BadZipFile) as exc:
        raise ScheduleError(f"cannot read GTFS feed {p}: {exc}") from None
    with z:
        trips = _table(z, "trips.txt", str(p))
        times = _table(z, "stop_times.txt", str(p))
    if service_id is not None:
        trips = [t for t in trips if t.get("service_id") == service_id]
    blocked = [t for t in trips if t.get("block_id")]
    if not blocked:
        raise ScheduleError(
            f"GTFS feed {p}: no trip"
            + (f" of service {service_id!r}" if service_id else "")
            + " has a block_id; give the blocks as a schedule CSV (--schedule) instead"
        )
    span: dict[str, tuple[float, float]] = {}
    wanted = {t["trip_id"] for t in blocked}
    for st in times:
        tid = st.get("trip_id", "")
        if tid not in wanted:
            continue
        where = f"GTFS {p} stop_times.txt trip {tid}"
        dep = st.get("departure_time") or st.get("arrival_time") or ""
        arr = st.get("arrival_time") or st.get("departure_time") or ""
        if not dep:
            continue  # a timepoint without times (interpolated stops)
        d, a = parse_time_s(dep, where), parse_time_s(arr, where)
        lo, hi = span.get(tid, (d, a))
        span[tid] = (min(lo, d), max(hi, a))
    by_block: dict[str, list[PlannedLeg]] = {}
    for t in blocked:
        tid = t["trip_id"]
        if tid not in span:
            raise ScheduleError(f"GTFS feed {p}: trip {tid} has no times in stop_times.txt")
        gid = t.get("route_id", "")
        key = f"{gid}:{t.get('direction_id') or '0'}"
        rid = route_map.get(key) or route_map.get(gid) or gid
        t0, t1 = span[tid]
        by_block.setdefault(t["block_id"], []).append(PlannedLeg(tid, rid, t0, t1))
    blocks = []
    for bid, legs in by_block.items():
        legs.sort(key=lambda leg: leg.departure_s)
        filled = [legs[0]]
        for prev, leg in zip(legs, legs[1:], strict=False):
            gap = max(0.0, leg.departure_s - prev.arrival_s)
            filled.append(
                PlannedLeg(leg.trip_id, leg.route_id, leg.departure_s, leg.arrival_s, layover_s=gap)
            )
        blocks.append(Block(bid, "", tuple(filled)))
    return blocks

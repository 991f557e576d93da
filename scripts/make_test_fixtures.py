#!/usr/bin/env python
"""Cut the small public-data extracts the tests read (``tests/fixtures/public``).

    python scripts/make_test_fixtures.py [--public-data DIR] [--out DIR]

From the public data folder (as ``scripts/build_builtin_routes.py`` finds it) this writes a
folder with the same layout, small enough for the repository:

- ``osm/north-bayreuth.osm.gz``: every way with a ``highway`` tag that has a node within
  :data:`CORRIDOR_M` of the BT route (built from the whole extract), all nodes of those
  ways, and the tagged nodes (bus stops, signals) in the corridor; OSM XML, gzip without
  a timestamp.
- ``srtm/N49E011.hgt.zip``, ``srtm/N50E011.hgt.zip``: the two tiles with every cell
  outside :data:`SRTM_KEEP` (the extract's bounds plus a margin) set to 0; inside, the
  original heights (so the tiles compress to a few kB and still read as SRTM3).
- ``gtfs/cairns_gtfs.zip``: the feed with ``routes``, ``trips``, ``agency`` and the
  calendars whole, and ``stop_times``, ``shapes`` and ``stops`` cut to route 130's trips.
- ``bus_cycles/``: byte copies of the ADVISOR bus cycles and their licence.

Building BT and CNS-130 from this folder gives exactly the packaged routes (the test
``tests/sim/geo/test_geo_archive.py`` checks it). Origin and licences: ``ORIGIN.md``
there, kept by hand.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import shutil
import sys
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

REPO = Path(__file__).resolve().parents[1]

CORRIDOR_M = 300.0
"""Half-width of the OSM corridor around the BT route [m]."""

SRTM_KEEP = (49.95, 50.07, 11.46, 11.63)
"""Cells kept in the SRTM fixtures: lat_min, lat_max, lon_min, lon_max [deg]."""

_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def _zip_member(zf: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    zf.writestr(info, data, compresslevel=9)


def cut_osm(src: Path, dst: Path) -> None:
    import osmium
    from scipy.spatial import cKDTree

    from busenergy.sim.geo.builtin import build_bayreuth_routes
    from busenergy.sim.geo.geodesy import enu_from_latlon

    routes = build_bayreuth_routes(src.parents[1])
    lat = np.concatenate([g.lat_deg for g in routes.values()])
    lon = np.concatenate([g.lon_deg for g in routes.values()])
    lat0, lon0 = float(lat[0]), float(lon[0])
    tree = cKDTree(np.column_stack(enu_from_latlon(lat, lon, lat0, lon0)))

    nodes: dict[int, tuple[float, float, dict[str, str]]] = {}
    ways: list[tuple[int, list[int], dict[str, str]]] = []
    for obj in osmium.FileProcessor(str(src)):
        if isinstance(obj, osmium.osm.Node) and obj.location.valid():
            nodes[obj.id] = (obj.location.lat, obj.location.lon, dict(obj.tags))
        elif isinstance(obj, osmium.osm.Way) and "highway" in obj.tags:
            ways.append((obj.id, [nd.ref for nd in obj.nodes], dict(obj.tags)))
    ids = np.array(sorted(nodes), dtype=np.int64)
    nlat = np.array([nodes[i][0] for i in ids])
    nlon = np.array([nodes[i][1] for i in ids])
    dist, _ = tree.query(np.column_stack(enu_from_latlon(nlat, nlon, lat0, lon0)))
    near = {int(i) for i in ids[dist <= CORRIDOR_M]}
    kept_ways = [w for w in ways if near.intersection(w[1])]
    keep = {ref for _, refs, _ in kept_ways for ref in refs if ref in nodes}
    keep |= {i for i in near if nodes[i][2]}

    def tags_xml(tags: dict[str, str]) -> str:
        return "".join(
            f"\n  <tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in sorted(tags.items())
        )

    out = io.StringIO()
    out.write("<?xml version='1.0' encoding='UTF-8'?>\n")
    out.write('<osm version="0.6" generator="busenergy scripts/make_test_fixtures.py">\n')
    for i in sorted(keep):
        la, lo, tags = nodes[i]
        attrs = f'id="{i}" version="1" lat="{la:.7f}" lon="{lo:.7f}"'
        if tags:
            out.write(f" <node {attrs}>{tags_xml(tags)}\n </node>\n")
        else:
            out.write(f" <node {attrs}/>\n")
    for wid, refs, tags in sorted(kept_ways):
        nds = "".join(f'\n  <nd ref="{r}"/>' for r in refs if r in nodes)
        out.write(f' <way id="{wid}" version="1">{nds}{tags_xml(tags)}\n </way>\n')
    out.write("</osm>\n")
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "wb") as fh, gzip.GzipFile(fileobj=fh, mode="wb", mtime=0, filename="") as gz:
        gz.write(out.getvalue().encode("utf-8"))
    print(f"{dst}: {len(keep)} nodes, {len(kept_ways)} ways, {dst.stat().st_size:,} bytes")


def cut_srtm(src_dir: Path, dst_dir: Path) -> None:
    la0, la1, lo0, lo1 = SRTM_KEEP
    dst_dir.mkdir(parents=True, exist_ok=True)
    for name in ("N49E011", "N50E011"):
        with zipfile.ZipFile(src_dir / f"{name}.hgt.zip") as zf:
            raw = zf.read(f"{name}.hgt")
        n = 1201
        grid = np.frombuffer(raw, dtype=">i2").reshape(n, n).copy()
        lat_sw, lon_sw = int(name[1:3]), int(name[4:7])
        lat = lat_sw + 1 - np.arange(n) / (n - 1)
        lon = lon_sw + np.arange(n) / (n - 1)
        rows = (lat >= la0) & (lat <= la1)
        cols = (lon >= lo0) & (lon <= lo1)
        grid[~rows, :] = 0
        grid[:, ~cols] = 0
        dst = dst_dir / f"{name}.hgt.zip"
        with zipfile.ZipFile(dst, "w") as zf:
            _zip_member(zf, f"{name}.hgt", grid.astype(">i2").tobytes())
        print(f"{dst}: {rows.sum()} x {cols.sum()} cells kept, {dst.stat().st_size:,} bytes")


def cut_gtfs(src: Path, dst: Path, route_id: str = "130-423") -> None:
    with zipfile.ZipFile(src) as zf:
        tables = {n: zf.read(n).decode("utf-8-sig") for n in zf.namelist()}

    def rows(name: str) -> tuple[list[str], list[dict[str, str]]]:
        reader = csv.DictReader(io.StringIO(tables[name]))
        return list(reader.fieldnames or []), list(reader)

    def text(fields: list[str], items: list[dict[str, str]]) -> bytes:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        w.writerows(items)
        return buf.getvalue().encode("utf-8")

    _, trips = rows("trips.txt")
    mine = [t for t in trips if t["route_id"] == route_id]
    trip_ids = {t["trip_id"] for t in mine}
    shape_ids = {t["shape_id"] for t in mine}
    st_fields, st = rows("stop_times.txt")
    st = [r for r in st if r["trip_id"] in trip_ids]
    stop_ids = {r["stop_id"] for r in st}
    sh_fields, shapes = rows("shapes.txt")
    stops_fields, stops = rows("stops.txt")
    cut = {
        "stop_times.txt": text(st_fields, st),
        "shapes.txt": text(sh_fields, [r for r in shapes if r["shape_id"] in shape_ids]),
        "stops.txt": text(stops_fields, [r for r in stops if r["stop_id"] in stop_ids]),
    }
    dst.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(dst, "w") as zf:
        for name in sorted(tables):
            _zip_member(zf, name, cut.get(name, tables[name].encode("utf-8")))
    print(
        f"{dst}: {len(trip_ids)} trips, {len(st)} stop times, {len(stop_ids)} stops, "
        f"{len(shape_ids)} shapes, {dst.stat().st_size:,} bytes"
    )


def main(argv: list[str] | None = None) -> int:
    from busenergy.sim.geo.builtin import public_data_dir

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--public-data", type=Path, default=None, help="public data folder")
    ap.add_argument("--out", type=Path, default=REPO / "tests" / "fixtures" / "public")
    args = ap.parse_args(argv)
    root = public_data_dir(args.public_data)
    cut_osm(root / "osm" / "north-bayreuth.osm.gz", args.out / "osm" / "north-bayreuth.osm.gz")
    cut_srtm(root / "srtm", args.out / "srtm")
    cut_gtfs(root / "gtfs" / "cairns_gtfs.zip", args.out / "gtfs" / "cairns_gtfs.zip")
    cycles = args.out / "bus_cycles"
    cycles.mkdir(parents=True, exist_ok=True)
    for p in sorted((root / "bus_cycles").iterdir()):
        shutil.copyfile(p, cycles / p.name)
        print(f"{cycles / p.name}: copied, {p.stat().st_size:,} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())

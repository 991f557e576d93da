#!/usr/bin/env python
"""Regenerate the packaged geometry of the built-in routes BT and CNS-130.

    python scripts/build_builtin_routes.py [--public-data DIR] [--out DIR] [--check]

Builds BT-A/BT-B from the OpenStreetMap extract north of Bayreuth and the SRTM tiles, and
CNS-130-A/B from the Cairns GTFS feed, found in the public data folder (``--public-data``,
else ``$BUSENERGY_PUBLIC_DATA``, else ``../shared/data/public`` beside the repository; the
layout is ``osm/north-bayreuth.osm.gz``, ``srtm/N49E011.hgt.zip``, ``srtm/N50E011.hgt.zip``,
``gtfs/cairns_gtfs.zip``), and writes ``routes_BT.npz`` and ``routes_CNS-130.npz`` into
``src/busenergy/data`` (``--out``). Line 401 needs nothing here: its hand-drawn source,
``route_401.json``, is itself the package data.

The archives store every RouteGeometry array as float64 (exact), and their bytes are
deterministic: running this again on the same inputs leaves them unchanged. ``--check``
writes nothing and exits 1 when the packaged routes differ from the ones built now.

The extracts in ``tests/fixtures/public`` (``scripts/make_test_fixtures.py``) build the
same routes; ``tests/sim/geo/test_geo_archive.py`` checks that against the package.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: Files of the public data folder each pair is built from.
INPUTS: dict[str, tuple[str, ...]] = {
    "BT": ("osm/north-bayreuth.osm.gz", "srtm/N49E011.hgt.zip", "srtm/N50E011.hgt.zip"),
    "CNS-130": ("gtfs/cairns_gtfs.zip",),
}


def main(argv: list[str] | None = None) -> int:
    from busenergy.sim.geo.archive import (
        geometries_equal,
        packaged_geometry,
        write_geometry_archive,
    )
    from busenergy.sim.geo.builtin import (
        build_bayreuth_routes,
        build_cairns_routes,
        public_data_dir,
    )

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--public-data", type=Path, default=None, help="public data folder")
    ap.add_argument("--out", type=Path, default=REPO / "src" / "busenergy" / "data")
    ap.add_argument("--check", action="store_true", help="compare with the package only")
    args = ap.parse_args(argv)

    root = public_data_dir(args.public_data)
    builders = {"BT": build_bayreuth_routes, "CNS-130": build_cairns_routes}
    status = 0
    for pair, build in builders.items():
        geoms = build(root)
        if args.check:
            packaged = packaged_geometry(pair)
            same = list(packaged) == list(geoms) and all(
                geometries_equal(packaged[k], geoms[k]) for k in geoms
            )
            print(f"{pair}: {'same as' if same else 'DIFFERS from'} the packaged routes")
            status |= 0 if same else 1
            continue
        source = {
            "script": "scripts/build_builtin_routes.py",
            "inputs": {
                name: hashlib.sha256((root / name).read_bytes()).hexdigest()
                for name in INPUTS[pair]
            },
            "licences": "busenergy/data/LICENSES.md",
        }
        path = write_geometry_archive(args.out / f"routes_{pair}.npz", geoms.values(), source)
        lengths = ", ".join(f"{g.route_id} {g.length_m:,.0f} m" for g in geoms.values())
        print(f"{path}: {path.stat().st_size:,} bytes ({lengths})")
    return status


if __name__ == "__main__":
    sys.exit(main())

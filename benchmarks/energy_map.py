"""The energy map (issue 12 point 9): where along a route the energy goes, drawn.

    python benchmarks/energy_map.py [--route 401] [--direction A] [--seed 3] [--buses 2]
                                    [--days 2] [--start-date 2026-01-12]
                                    [--work out/energy_map] [--plot docs/energy-map.png]
    python benchmarks/energy_map.py --geojson 401-A.geojson --plot map.png

Simulates ``--days`` service days of ``--buses`` buses on a built-in route pair (``busenergy
simulate``, seed ``--seed``) and one more day after them (seed + 1000, other weather and
buses: held out), learns the base profile of route ``<route>-<direction>`` from the first
ones (``busenergy profile build``) and writes its energy map (``busenergy profile map``,
200 m segments, at the profile's reference mass). Prints the map's total energy against the
mean measured battery energy of the training and of the held-out trips of that route (the
simulator's ``truth.csv``) and the three segments with the most kWh/km. ``--plot`` draws the
map: the route coloured by kWh per km on longitude/latitude, and drive-train and
heating/air-conditioning kWh per km along the distance. With ``--geojson`` an existing
``profile map`` file is drawn and nothing is simulated.

Uses the ``busenergy`` command of the same environment.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

BIN = str(Path(sys.executable).with_name("busenergy"))


def run(*args: str) -> None:
    subprocess.run([BIN, *args], check=True, stdout=subprocess.DEVNULL)


def simulate(out: Path, route: str, buses: int, days: int, seed: int, start: str) -> None:
    if not (out / "truth.csv").exists():
        run(
            "simulate", "--out", str(out), "--route", route, "--buses", str(buses),
            "--days", str(days), "--seed", str(seed), "--start-date", start,
            "--format", "parquet",
        )  # fmt: skip


def segments(doc: dict[str, Any]) -> pd.DataFrame:
    """One row per GeoJSON feature: its properties and its coordinates ([lon, lat] pairs)."""
    rows = []
    for f in doc["features"]:
        rows.append({**f["properties"], "coords": f["geometry"]["coordinates"]})
    return pd.DataFrame(rows)


def plot_map(doc: dict[str, Any], out: Path, title: str = "") -> None:
    """The route coloured by kWh/km and the kWh/km along the distance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    seg = segments(doc)
    props = doc["properties"]
    per_km = seg["total_kwh_per_km"].to_numpy(dtype=float)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8.0, 6.6), height_ratios=(1.2, 1.0))
    lines = [np.asarray(c, dtype=float) for c in seg["coords"]]
    norm = matplotlib.colors.Normalize(vmin=float(np.min(per_km)), vmax=float(np.max(per_km)))
    lc = LineCollection(lines, cmap="plasma", norm=norm, linewidths=5, capstyle="round")
    lc.set_array(per_km)
    ax.add_collection(lc)
    allpts = np.vstack(lines)
    ax.plot(*allpts[0], "o", color="k", ms=6)
    ax.annotate("start", allpts[0], xytext=(6, 6), textcoords="offset points", fontsize=8)
    ax.plot(*allpts[-1], "s", color="k", ms=6)
    ax.annotate("end", allpts[-1], xytext=(6, 6), textcoords="offset points", fontsize=8)
    pad = 0.05 * np.ptp(allpts, axis=0).max()
    ax.set_xlim(allpts[:, 0].min() - pad, allpts[:, 0].max() + pad)
    ax.set_ylim(allpts[:, 1].min() - pad, allpts[:, 1].max() + pad)
    ax.set_aspect(1.0 / math.cos(math.radians(float(allpts[:, 1].mean()))))
    ax.set_xlabel("longitude [°]")
    ax.set_ylabel("latitude [°]")
    ax.tick_params(labelsize=7)
    bar = fig.colorbar(lc, ax=ax, shrink=0.8, pad=0.02)
    bar.set_label("kWh per km", fontsize=9)
    ax.set_title(
        title
        or f"route {seg['route_id'].iloc[0]}: {props['total_kwh']:.1f} kWh per trip at "
        f"{props['mass_kg'] / 1000:.1f} t, mean {props['mean_kwh_per_km']:.2f} kWh/km",
        fontsize=9,
    )
    start_km = seg["start_distance_m"].to_numpy(dtype=float) / 1000.0
    width_km = seg["length_m"].to_numpy(dtype=float) / 1000.0
    drive = seg["drive_kwh_per_km"].to_numpy(dtype=float)
    aux = seg["aux_kwh_per_km"].to_numpy(dtype=float)
    bx.bar(start_km, drive, width_km, align="edge", color="tab:blue",
           label="drive train (below 0: braking energy recovered)")  # fmt: skip
    # heating on top of the drive train's use; regeneration (negative drive) below zero
    bx.bar(start_km, aux, width_km, bottom=np.maximum(drive, 0.0), align="edge",
           color="tab:orange", label="heating / air-conditioning")  # fmt: skip
    bx.plot(start_km + width_km / 2, per_km, "_", color="k", ms=7, mew=1.5,
            label="net: drive + heating")  # fmt: skip
    bx.axhline(props["mean_kwh_per_km"], color="k", lw=0.8, ls="--", label="route mean")
    bx.set_xlabel("distance from the start [km]")
    bx.set_ylabel("kWh per km")
    bx.set_xlim(0.0, float(start_km[-1] + width_km[-1]))
    bx.grid(axis="y", alpha=0.3)
    bx.legend(fontsize=7, loc="lower left", ncol=2)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    print(f"plot: {out}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--route", default="401")
    ap.add_argument("--direction", default="A")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--buses", type=int, default=2)
    ap.add_argument("--days", type=int, default=2)
    ap.add_argument("--start-date", default="2026-01-12")
    ap.add_argument("--work", type=Path, default=Path("out/energy_map"))
    ap.add_argument("--geojson", type=Path, default=None, help="draw this file, simulate nothing")
    ap.add_argument("--plot", type=Path, default=None, help="PNG to draw")
    a = ap.parse_args(argv)
    if a.geojson is not None:
        doc = json.loads(a.geojson.read_text(encoding="utf-8"))
        if a.plot:
            plot_map(doc, a.plot)
        return
    w = a.work
    w.mkdir(parents=True, exist_ok=True)
    held_date = (dt.date.fromisoformat(a.start_date) + dt.timedelta(days=a.days)).isoformat()
    simulate(w / "train", a.route, a.buses, a.days, a.seed, a.start_date)
    simulate(w / "held", a.route, a.buses, 1, a.seed + 1000, held_date)
    rid = f"{a.route}-{a.direction}"
    routes = w / "train" / "routes.toml"
    store = w / "store.sqlite"
    geojson = w / f"{rid}.geojson"
    if not geojson.exists():
        store.unlink(missing_ok=True)
        run("profile", "build", "--routes", str(routes), "--route", rid, "--store", str(store),
            "--report", str(w), str(w / "train" / "telemetry.parquet"))  # fmt: skip
        run("profile", "map", "--routes", str(routes), "--store", str(store), "--route", rid,
            "--out", str(geojson))  # fmt: skip
    doc = json.loads(geojson.read_text(encoding="utf-8"))
    seg = segments(doc)
    total = float(seg["total_kwh"].sum())
    print(f"route {rid}: {len(seg)} segments, {seg['length_m'].sum() / 1000:.2f} km, map total "
          f"{total:.2f} kWh (drive {seg['drive_kwh'].sum():.2f}, aux {seg['aux_kwh'].sum():.2f})"
          f" at {doc['properties']['mass_kg']:.0f} kg")  # fmt: skip
    for part in ("train", "held"):
        truth = pd.read_csv(w / part / "truth.csv")
        t = truth[truth["route_id"] == rid]
        mean = float(t["battery_kwh"].mean())
        print(f"  {part:5s} trips: {len(t):3d}, measured mean {mean:.2f} kWh "
              f"(sd {t['battery_kwh'].std():.2f}), map total - mean = {total - mean:+.2f} kWh "
              f"({100 * (total - mean) / mean:+.1f} %)")  # fmt: skip
    top = seg.nlargest(3, "total_kwh_per_km")
    for r in top.itertuples():
        print(f"  {r.start_distance_m / 1000:5.2f}-{r.end_distance_m / 1000:5.2f} km: "
              f"{r.total_kwh_per_km:.2f} kWh/km (drive {r.drive_kwh_per_km:.2f})")  # fmt: skip
    if a.plot:
        plot_map(doc, a.plot)


if __name__ == "__main__":
    main()

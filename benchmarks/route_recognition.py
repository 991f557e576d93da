"""Route recognition and diversions (issue 12 point 8): what path matching does.

Simulates one built-in route pair three times with the same seed - as scheduled, with no
route ids and one detour per bus day (the bus leaves the route for roadworks and comes
back), and with every trip naming the other route - and replays each through the
per-sample engine with path matching on and off (``EngineSettings.path_matching``). A
fourth routes file adds a decoy route that shares the first stretch of route A (same start
zone, same path for ``--branch-m``, then it turns off), listed first, so that the engine
must tell the two apart from the track.

Prints, per case: trips in the truth, trips found, share with the right route, the
distance into the trip where the route was certain (the ``route_ok`` check bit set on the
right route), and for the detour trips the mean end-of-trip forecast error at 10/25/50/75/
90 % of the distance, next to the same trips of the day without detours.

    .venv/bin/python benchmarks/route_recognition.py --route 401 --seed 3 --buses 2 --days 2

``--plot PATH`` draws the first detour trip the path matching found on the right route: its
GPS track on a map with the route's reference path (the samples off the path in red) and its
``progress`` over time, with path matching and without.

Uses the ``busenergy`` command of the same environment (simulate, replay).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import tomli_w

from busenergy.engine.checks import ON_PATH_OK, ROUTE_OK
from busenergy.evaluate.metrics import forecast_errors_pct

AT = (0.1, 0.25, 0.5, 0.75, 0.9)
BIN = str(Path(sys.executable).with_name("busenergy"))


def run(*args: str) -> None:
    subprocess.run([BIN, *args], check=True, stdout=subprocess.DEVNULL)


def simulate(out: Path, a: argparse.Namespace, faults: str) -> None:
    if not (out / "truth.csv").exists():
        run(
            "simulate", "--out", str(out), "--route", a.route, "--buses", str(a.buses),
            "--days", str(a.days), "--seed", str(a.seed), "--format", "csv",
            "--start-date", a.start_date, "--faults", faults,
        )  # fmt: skip


def replay(work: Path, name: str, routes: Path, data: Path, path_matching: bool) -> None:
    store = work / f"{name}.sqlite"
    store.unlink(missing_ok=True)
    flag = "--path-matching" if path_matching else "--no-path-matching"
    run(
        "replay", "--routes", str(routes), "--store", str(store), "--out",
        str(work / f"{name}.csv"), "--trips", str(work / f"{name}_trips.csv"),
        "--engine", "sample", flag, str(data / "telemetry.csv"),
    )  # fmt: skip


def branch_routes(src: Path, dst: Path, branch_m: float) -> None:
    """The routes file with a decoy first: route A's start zone and path for branch_m,
    then 2 km at right angles (to the left) to its own stop zone."""
    doc = tomllib.loads(src.read_text())
    a = doc["routes"][0]
    line = np.asarray(a["polyline"], dtype=float)
    lat0 = math.radians(float(line[0, 0]))
    ky = 111_195.0
    kx = ky * math.cos(lat0)
    xy = np.column_stack(((line[:, 1] - line[0, 1]) * kx, (line[:, 0] - line[0, 0]) * ky))
    s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))))
    keep = line[s <= branch_m]
    k = len(keep)
    d = xy[k] - xy[k - 1]
    d = d / np.hypot(*d)
    left = np.array([-d[1], d[0]])
    tail = [xy[k - 1] + left * t for t in np.arange(25.0, 2001.0, 25.0)]
    pts = [list(p) for p in keep] + [
        [float(line[0, 0] + p[1] / ky), float(line[0, 1] + p[0] / kx)] for p in tail
    ]
    end = pts[-1]
    heading = math.degrees(math.atan2(left[0], left[1])) % 360.0
    decoy = dict(a)
    decoy.update(
        id=f"{a['id']}-branch",
        name="decoy branch sharing the first stretch",
        polyline=[[round(p[0], 6), round(p[1], 6)] for p in pts],
        stop={"lat": end[0], "lon": end[1], "heading": round(heading, 1)},
        length_m=round(branch_m + 2000.0, 1),
    )
    doc["routes"] = [decoy, *doc["routes"]]
    dst.write_text(tomli_w.dumps(doc))


def match(truth: pd.DataFrame, trips: pd.DataFrame) -> pd.DataFrame:
    """The found trip of each truth trip (same vehicle, departure within 60 s)."""
    rows = []
    for t in truth.itertuples():
        c = trips[
            (trips.vehicle_id == t.vehicle_id) & ((trips.start_time - t.start_time).abs() < 60)
        ]
        rows.append(c.iloc[0] if len(c) else None)
    found = [r for r in rows if r is not None]
    out = truth.copy()
    out["found"] = [r is not None for r in rows]
    out["found_route"] = [r.route_id if r is not None else "" for r in rows]
    out["trip"] = [r.trip if r is not None else "" for r in rows]
    out["measured"] = [r.measured_kwh if r is not None else math.nan for r in rows]
    out["flags"] = [str(r["flags"]) if r is not None else "" for r in rows]
    out["status"] = [r.status if r is not None else "" for r in rows]
    del found
    return out


def summary(name: str, truth: pd.DataFrame, work: Path, sel: pd.Series | None = None) -> dict:
    trips = pd.read_csv(work / f"{name}_trips.csv")
    pred = pd.read_csv(work / f"{name}.csv")
    m = match(truth, trips)
    right = m.found & (m.found_route == m.route_id)
    decided = []
    for t in m[right].itertuples():
        p = pred[pred.trip == t.trip]
        ok = p[(p.route_id == t.route_id) & ((p.checks & ROUTE_OK) != 0)]
        decided.append(float(ok.distance.iloc[0]) if len(ok) else math.nan)
    out = {
        "case": name,
        "trips": len(truth),
        "found": int(m.found.sum()),
        "right_route_pct": 100.0 * right.mean(),
        "decided_m_mean": float(np.nanmean(decided)) if decided else math.nan,
        "decided_m_max": float(np.nanmax(decided)) if decided else math.nan,
        "off_path_rows": int(((pred.checks & ON_PATH_OK) == 0).sum()),
    }
    if sel is not None:
        errs: dict[float, list[float]] = {f: [] for f in AT}
        flagged = 0
        for t in m[sel & m.found].itertuples():
            p = pred[pred.trip == t.trip]
            flagged += "diverted" in t.flags
            if not len(p) or t.status != "complete":
                for f in AT:
                    errs[f].append(math.nan)
                continue
            e = forecast_errors_pct(p.progress.to_numpy(), p.projected_kwh.to_numpy(), t.measured)
            for f in AT:
                errs[f].append(e[f])
        out["sel_trips"] = int(sel.sum())
        out["sel_diverted_flag"] = flagged
        for f in AT:
            v = np.asarray(errs[f])
            out[f"err{int(f * 100)}_pct"] = (
                float(np.nanmean(v)) if np.isfinite(v).any() else math.nan
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--route", default="401")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--buses", type=int, default=2)
    ap.add_argument("--days", type=int, default=2)
    ap.add_argument("--start-date", default="2026-01-12")
    ap.add_argument("--branch-m", type=float, default=1500.0)
    ap.add_argument("--work", type=Path, default=Path("out/route_recognition"))
    ap.add_argument(
        "--only", default="", help="Comma-separated cases to replay again (others reused)."
    )
    ap.add_argument("--plot", type=Path, default=None, help="PNG of one detour trip (see above)")
    a = ap.parse_args()
    w = a.work
    w.mkdir(parents=True, exist_ok=True)
    simulate(w / "base", a, "")
    simulate(w / "detour", a, "detour,no_route_id")
    simulate(w / "wrong", a, "wrong_route_id")
    branch_routes(w / "base" / "routes.toml", w / "branch.toml", a.branch_m)
    routes = w / "base" / "routes.toml"
    cases = [
        ("base_off", routes, w / "base", False),
        ("detour_off", routes, w / "detour", False),
        ("detour_on", routes, w / "detour", True),
        ("wrong_off", routes, w / "wrong", False),
        ("wrong_on", routes, w / "wrong", True),
        ("branch_detour_on", w / "branch.toml", w / "detour", True),
    ]
    only = {c for c in a.only.split(",") if c}
    for name, r, data, on in cases:
        if (w / f"{name}_trips.csv").exists() and only and name not in only:
            continue
        print(f"replay {name} ...", file=sys.stderr, flush=True)
        replay(w, name, r, data, on)
    truth_base = pd.read_csv(w / "base" / "truth.csv")
    truth_det = pd.read_csv(w / "detour" / "truth.csv")
    truth_wrong = pd.read_csv(w / "wrong" / "truth.csv")
    det = truth_det.detour_m.notna()
    # the same trips on the day without detours (same vehicle, date and trip number)
    key = ["vehicle_id", "date", "trip_index"]
    same = truth_base.set_index(key).index.isin(truth_det[det].set_index(key).index)
    rows = [
        summary("base_off", truth_base, w, pd.Series(same, index=truth_base.index)),
        summary("detour_off", truth_det, w, det),
        summary("detour_on", truth_det, w, det),
        summary("wrong_off", truth_wrong, w),
        summary("wrong_on", truth_wrong, w),
        summary("branch_detour_on", truth_det, w, det),
    ]
    df = pd.DataFrame(rows)
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 30)
    print(df.round(2).to_string(index=False))
    if a.plot:
        plot_detour(w, truth_det, a.plot)


def _trip_track(w: Path, name: str, truth_row: pd.Series, tel: pd.DataFrame) -> pd.DataFrame:
    """The found trip's predictions (time, progress, checks) with the bus's lat/lon."""
    trips = pd.read_csv(w / f"{name}_trips.csv")
    c = trips[
        (trips.vehicle_id == truth_row.vehicle_id)
        & ((trips.start_time - truth_row.start_time).abs() < 60)
    ]
    if not len(c):
        return pd.DataFrame()
    cols = ["time", "trip", "route_id", "progress", "checks"]
    pred = pd.read_csv(w / f"{name}.csv", usecols=cols)
    p = pred[pred.trip == c.trip.iloc[0]].sort_values("time")
    g = tel[tel.vehicle_id == truth_row.vehicle_id][["time", "lat", "lon"]].sort_values("time")
    return pd.merge_asof(p, g, on="time", direction="nearest")


def plot_detour(w: Path, truth: pd.DataFrame, out: Path) -> None:
    """Map and progress of the first detour trip found on its right route (see --plot)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tel = pd.read_csv(w / "detour" / "telemetry.csv", usecols=["time", "vehicle_id", "lat", "lon"])
    tel = tel.assign(vehicle_id=tel.vehicle_id.astype(str))
    on = pd.DataFrame()
    row = None
    for _, r in truth[truth.detour_m.notna()].iterrows():
        on = _trip_track(w, "detour_on", r, tel)
        if len(on) and on.route_id.iloc[-1] == r.route_id and ((on.checks & ON_PATH_OK) == 0).any():
            row = r
            break
    if row is None:
        print("plot: no detour trip found on its route with path matching; nothing drawn")
        return
    off = _trip_track(w, "detour_off", row, tel)
    routes = tomllib.loads((w / "detour" / "routes.toml").read_text())["routes"]
    line = np.asarray(next(r["polyline"] for r in routes if r["id"] == row.route_id), float)
    away = (on.checks & ON_PATH_OK) == 0
    minutes = (on.time - on.time.iloc[0]) / 60.0
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8.0, 6.4), height_ratios=(1.0, 1.0))
    ax.plot(line[:, 1], line[:, 0], "-", color="0.6", lw=5, label="the route's path")
    ax.plot(on.lon[~away], on.lat[~away], ".", ms=1.5, color="tab:blue", label="GPS, on the path")
    ax.plot(on.lon[away], on.lat[away], ".", ms=3, color="tab:red",
            label="GPS, off the path (diverted)")  # fmt: skip
    ax.set_aspect(1.0 / math.cos(math.radians(float(line[:, 0].mean()))))
    ax.set_xlabel("longitude [°]")
    ax.set_ylabel("latitude [°]")
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=8, loc="lower right", markerscale=4)
    ax.set_title(f"{row.vehicle_id} on route {row.route_id}, no route id in the telemetry: "
                 f"roadworks detour from {row.detour_m / 1000:.1f} km", fontsize=9)  # fmt: skip
    if len(off):
        bx.plot((off.time - on.time.iloc[0]) / 60.0, 100.0 * off.progress, "--", color="0.5",
                label="without path matching")  # fmt: skip
    bx.plot(minutes, 100.0 * on.progress, "-", color="tab:blue", lw=1.2,
            label="with path matching")  # fmt: skip
    bx.plot(minutes[away], 100.0 * on.progress[away], ".", ms=2.5, color="tab:red",
            label="off the path: progress held")  # fmt: skip
    bx.set_xlabel("minutes since departure")
    bx.set_ylabel("progress along the route [%]")
    bx.set_title("how far along the route the engine thinks the bus is", fontsize=9)
    bx.grid(alpha=0.3)
    bx.legend(fontsize=8, loc="upper left", markerscale=3)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    print(f"plot: {out} (trip of {row.vehicle_id} at {row.start_time:.0f})")


if __name__ == "__main__":
    main()

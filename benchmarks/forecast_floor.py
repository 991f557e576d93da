"""Issue 12: how much of the error at 25/50/90 % can any forecast remove? (the floor)

    python benchmarks/forecast_floor.py [--cases NAME,...] [--cache DIR] [--plot PNG]
                                        [--lambdas TEL,ORACLE,QUAD] [--hidden NAME,...]
                                        [--previous-trip] [--reuse-records]

Per case: simulate training days and held-out days with :func:`busenergy.sim.simulate_fleet`
(telemetry and the simulator's per-trip truth, cached under ``--cache``), build the base
profiles from the training days, replay them with learning on (the batch engine, main's
defaults), then replay the held-out days on the store the training left, as ``busenergy
evaluate --compare`` does for ours. For every complete held-out trip and each point p of
:data:`POINTS` (the first prediction at or past p of the distance) the remaining energy
R = final - measured so far is predicted in several ways; the table gives mean |R - forecast|
in % of the trip's final energy, per case and point:

- **ours**: the engine's projection (measured so far + its remainder);
- **telemetry**: the best linear predictor of R from what the engine sees at p
  (:data:`TELEMETRY_FEATURES`: ours' remainder, drive and auxiliary energy so far, time so
  far, the mass filter, the aux gain, the ambient temperature, the departure hour, the
  mean positive acceleration so far while moving, :func:`accel_sums`: the driver's style;
  ``--previous-trip`` adds how far ours was off at the same point on the bus's previous
  trip that day, :func:`add_previous_trip`: measured, it made both fits slightly worse),
  fitted leave-one-trip-out on the case's other held-out trips of the same direction;
- **oracle**: the same, also told the hidden persistent factors the simulator drew for the
  trip (:data:`ORACLE_FEATURES`: the driver's aggressiveness of that bus-day, the trip's
  mean passenger count, its departure mass, its mean ambient temperature, its demand
  factor). What no such predictor explains is the trip's own signals, queues, dwell times,
  boarding and compressor cycles still ahead: draws of the simulator no telemetry can know.

Further columns: **bias** (ours plus the other trips' mean residual: is ours simply off on
these days?), **tel_days** (the telemetry fit leaving out the trip's whole service day, so
that it learns from other days only, as an engine learning from past trips would),
**in_sample** (the oracle fitted with the trip itself included: optimistic, so the floor
of this oracle lies between it and the oracle column), **oracle_quad** (the oracle on all
products of its features as well, :func:`quadratic`: does a fit that bends go lower?) and
**spread** (mean |R - mean R|: the forecast that knows only the direction's mean
remainder).

Both fits are ridge regressions (:func:`fit_loo`) of ours' residual R - R_ours on the
standardised features, so that a fit with nothing to learn falls back to ours; their
penalty is chosen on the training cases only (:data:`TRAINING`, the grid printed first)
and then used unchanged on the held-out cases (:data:`HELD_OUT`: the seeds, routes and
seasons of the README's held-out table, with the training cases' dates; nothing is tuned
on them). The oracle's error is a floor for linear forecasts from these factors (the
oracle_quad column checks one that bends; a predictor from telemetry cannot know the
factors at all): where ours is near it, no better estimator of the same kind can gain
much. The telemetry column says how much a
better estimator from the same inputs could still gain over ours.

Cases ``route:seed:train_start:eval_start[:train_buses:train_days:eval_buses:eval_days:
eval_seed]`` (default 2 x 3 training and 3 x 6 held-out bus-days, eval seed = seed + 1000).
``--plot`` draws the held-out means per point (docs/forecast-floor.png).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.routes import load_routes
from busenergy.sim import simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries
from busenergy.sim.vehicles import get_bus_type
from busenergy.store import open_store
from busenergy.telemetry import table_from_frame

POINTS = (0.0, 0.25, 0.5, 0.9)
#: Training cases (bench_accuracy.py's, with the ridge penalty chosen on them).
CASES: dict[str, str] = {
    "401s3-jan": "401:3:2026-01-19:2026-01-22",
    "401s7-jul": "401:7:2026-01-19:2026-07-15",
    "401s7-apr": "401:7:2026-01-19:2026-04-15",
    "BTs8-apr": "BT:8:2026-01-19:2026-04-15",
    "CNSs7-jan": "CNS-130:7:2026-01-19:2026-01-22",
    # held out: the README's held-out seeds, routes and seasons (nothing chosen on them)
    "BTs61-jul": "BT:61:2026-01-19:2026-07-15:2:3:3:6:62",
    "401s5-apr": "401:5:2026-01-19:2026-04-15:2:3:3:6:6",
    "CNSs71-jan": "CNS-130:71:2026-01-19:2026-01-22:2:3:3:6:72",
}
TRAINING = ("401s3-jan", "401s7-jul", "401s7-apr", "BTs8-apr", "CNSs7-jan")
HELD_OUT = ("BTs61-jul", "401s5-apr", "CNSs71-jan")
#: What the engine sees at the point (columns of :func:`point_records`).
TELEMETRY_FEATURES = ("r_ours", "drive_so_far", "aux_so_far", "elapsed_s", "mass_kg",
                      "aux_gain", "ambient_c", "hour", "accel_m_s2")  # fmt: skip
#: ... and what the simulator drew for the trip and the engine cannot see.
ORACLE_FEATURES = TELEMETRY_FEATURES + (
    "aggressiveness", "passengers", "departure_mass_kg", "trip_ambient_c", "load_factor",
)  # fmt: skip
#: Ridge penalties tried on the training cases [1].
LAMBDAS = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
#: Columns of the table [%]: ours; ours plus the other trips' mean residual; the fit from
#: telemetry (leave one trip out, and leave the trip's whole day out); the oracle (leave one
#: trip out, and in-sample); the spread of R about its mean.
_COLS = ("ours", "bias", "telemetry", "tel_days", "oracle", "in_sample", "oracle_quad",
         "spread")  # fmt: skip
_PRED = ("time", "progress", "projected_kwh", "measured_kwh", "drive_measured_kwh",
         "aux_measured_kwh", "mass_kg", "aux_gain")  # fmt: skip


def simulate(
    route: str, start: str, days: int, buses: int, seed: int, cache: Path
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(telemetry, truth) of a fleet on ``route``'s pair, cached as parquet in ``cache``."""
    stem = cache / f"{route}-{start}-{days}d-{buses}b-s{seed}"
    tel_p, tru_p = stem.with_suffix(".telemetry.parquet"), stem.with_suffix(".truth.parquet")
    if tel_p.exists() and tru_p.exists():
        return pd.read_parquet(tel_p), pd.read_parquet(tru_p)
    cfg = ROUTE_PAIRS[route].fleet_config(
        seed, n_buses=buses, n_days=days, start_date=start, vehicle_prefix=f"bus{seed}-"
    )
    res = simulate_fleet(cfg)
    tel = res.telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    cache.mkdir(parents=True, exist_ok=True)
    tel.to_parquet(tel_p)
    res.truth.to_parquet(tru_p)
    return tel, res.truth


class PointRows:
    """``on_rows`` collector: per trip, the first prediction at or past each of
    :data:`POINTS` (the columns of ``_PRED`` and the vehicle)."""

    def __init__(self) -> None:
        self.got: dict[tuple[str, float], dict[str, Any]] = {}

    def rows(self, batch: Any) -> None:
        frame = batch.to_pandas() if hasattr(batch, "to_pandas") else pd.DataFrame(batch)
        if frame.empty:
            return
        for p in POINTS:
            hit = frame[frame["progress"] >= p]
            if hit.empty:
                continue
            first = hit.groupby("trip", sort=False).head(1)
            for rec in first.to_dict("records"):
                key = (str(rec["trip"]), p)
                if key not in self.got:
                    self.got[key] = {k: rec[k] for k in (*_PRED, "vehicle_id")}


def match_truth(trips: pd.DataFrame, truth: pd.DataFrame, tol_s: float = 120.0) -> pd.Series:
    """Index into ``truth`` of each engine trip (same vehicle, start within ``tol_s``), -1
    where none is [1]."""
    out = np.full(len(trips), -1, dtype=np.int64)
    for k, (vid, t0) in enumerate(zip(trips["vehicle_id"], trips["start_time"], strict=True)):
        cand = truth.index[truth["vehicle_id"].astype(str) == str(vid)]
        if len(cand) == 0:
            continue
        dt = np.abs(truth.loc[cand, "start_time"].to_numpy() - float(t0))
        i = int(np.argmin(dt))
        if dt[i] <= tol_s:
            out[k] = int(cand[i])
    return pd.Series(out, index=trips.index)


def point_records(
    trips: pd.DataFrame, points: dict[tuple[str, float], dict[str, Any]],
    truth: pd.DataFrame, telemetry: pd.DataFrame, utc_offset_h: float = 0.0,
) -> pd.DataFrame:  # fmt: skip
    """One row per scored held-out trip and point: the target R, ours and the features.

    Scored: complete, not fed by a charger, final energy at least half the normative one
    (as bench_accuracy.py's score), and matched to a truth row.
    """
    ok = (trips["status"] == "complete") & ~trips["flags"].fillna("").str.contains("charging")
    ok &= trips["measured_kwh"].abs() >= 0.5 * trips["normative_kwh"].abs()
    trips = trips[ok].copy()
    trips["truth"] = match_truth(trips, truth)
    trips = trips[trips["truth"] >= 0]
    cols = ["vehicle_id", "time", "ambient_temperature", "speed"]
    amb = {str(v): g for v, g in telemetry[cols].groupby("vehicle_id")}
    acc = {v: accel_sums(g["time"].to_numpy(), g["speed"].to_numpy()) for v, g in amb.items()}
    recs = []
    for t in trips.itertuples():
        tr = truth.loc[int(t.truth)]
        final = float(t.measured_kwh)
        for p in POINTS:
            r = points.get((str(t.trip), p))
            if r is None:
                continue
            g = amb[str(r["vehicle_id"])]
            tt, aa = g["time"].to_numpy(), g["ambient_temperature"].to_numpy()
            i = min(int(np.searchsorted(tt, float(r["time"]))), len(tt) - 1)
            i0 = min(int(np.searchsorted(tt, float(t.start_time))), len(tt) - 1)
            cs_a, cs_n = acc[str(r["vehicle_id"])]
            n_mov = cs_n[i] - cs_n[i0]
            accel = (cs_a[i] - cs_a[i0]) / n_mov if n_mov > 0 else 0.0
            local_h = (float(t.start_time) / 3600.0 + utc_offset_h) % 24.0
            recs.append(
                {
                    "route_id": t.route_id,
                    "trip": t.trip,
                    "vehicle_id": str(t.vehicle_id),
                    "start_time": float(t.start_time),
                    "date": str(tr["date"]),
                    "point": p,
                    "final_kwh": final,
                    "r_kwh": final - float(r["measured_kwh"]),
                    "r_ours": float(r["projected_kwh"]) - float(r["measured_kwh"]),
                    "drive_so_far": float(r["drive_measured_kwh"]),
                    "aux_so_far": float(r["aux_measured_kwh"]),
                    "elapsed_s": float(r["time"]) - float(t.start_time),
                    "mass_kg": float(r["mass_kg"]),
                    "aux_gain": float(r["aux_gain"]),
                    "ambient_c": float(aa[i]),
                    "hour": local_h,
                    "accel_m_s2": float(accel),
                    "aggressiveness": float(tr["driver_aggressiveness"]),
                    "passengers": float(tr["mean_passengers"]),
                    "departure_mass_kg": float(tr["departure_mass_kg"]),
                    "trip_ambient_c": float(tr["mean_ambient_c"]),
                    "load_factor": float(tr["load_factor"]),
                }
            )
    return add_previous_trip(pd.DataFrame(recs))


def accel_sums(time_s: np.ndarray, speed_m_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative sums for the mean positive acceleration while moving (a drive-style
    measure from the speed column): (sum of max(dv/dt, 0) [m/s^2], count [1]) over the
    samples up to and including each index, counting samples at over 1 m/s; both shape
    (n_samples,), indexed by sample."""
    dt = np.diff(time_s, prepend=time_s[:1])
    dv = np.diff(speed_m_s, prepend=speed_m_s[:1])
    moving = (speed_m_s > 1.0) & (dt > 0.0)
    a = np.where(moving, np.maximum(dv, 0.0) / np.where(dt > 0.0, dt, 1.0), 0.0)
    return np.cumsum(a), np.cumsum(moving.astype(np.float64))


def add_previous_trip(recs: pd.DataFrame) -> pd.DataFrame:
    """Column ``prev_resid``: at the same point, ours' residual (R - R_ours) / final of the
    same bus's previous scored trip that day (known once that trip ended; 0, the mean, for
    the bus's first trip of the day) [1]."""
    if recs.empty:
        return recs.assign(prev_resid=pd.Series(dtype=float))
    recs = recs.sort_values(["vehicle_id", "date", "point", "start_time"]).copy()
    resid = (recs["r_kwh"] - recs["r_ours"]) / recs["final_kwh"].abs()
    prev = resid.groupby([recs["vehicle_id"], recs["date"], recs["point"]]).shift(1)
    recs["prev_resid"] = prev.fillna(0.0)
    return recs.sort_index()


def fit_loo(
    x: np.ndarray, y: np.ndarray, lam: float, loo: bool = True, groups: np.ndarray | None = None
) -> np.ndarray:
    """Leave-one-out predictions of ``y`` by ridge regression on ``x``.

    For each i: standardise the columns of x over the other rows (a column constant there
    is dropped), fit y = b0 + X b minimising sum (y - b0 - X b)^2 + lam |b|^2 (the
    intercept not penalised) on the other rows, predict row i. With lam -> inf every
    prediction is the other rows' mean of y.

    Parameters
    ----------
    x : ndarray
        Features, shape (n_rows, n_features), indexed by row then feature.
    y : ndarray
        Target, shape (n_rows,).
    lam : float
        Ridge penalty on the standardised coefficients [1].
    loo : bool
        False: fit on all rows, row i included (in-sample: optimistic, its residuals are
        a lower bound of what the same model does on new trips).
    groups : ndarray, optional
        Shape (n_rows,): a label per row (the trip's service day); row i is then predicted
        from the rows of the other labels only (leave one group out).

    Returns
    -------
    ndarray
        Shape (n_rows,): the prediction of each row from the others.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = len(y)
    out = np.full(n, math.nan)
    if n < 3:
        return out
    for i in range(n):
        if not loo:
            keep = np.ones(n, dtype=bool)
        elif groups is not None:
            keep = groups != groups[i]
        else:
            keep = np.arange(n) != i
        if keep.sum() < 2:
            continue
        xk, yk = x[keep], y[keep]
        mu = xk.mean(axis=0)
        sd = xk.std(axis=0)
        use = sd > 1e-12 * np.maximum(1.0, np.abs(mu))
        z = (xk[:, use] - mu[use]) / sd[use]
        ym = yk.mean()
        k = int(use.sum())
        beta = np.linalg.solve(z.T @ z + lam * np.eye(k), z.T @ (yk - ym)) if k else np.zeros(0)
        out[i] = ym + ((x[i, use] - mu[use]) / sd[use]) @ beta
    return out


def quadratic(x: np.ndarray) -> np.ndarray:
    """The columns of x, then every product x_i x_j (i <= j): a surface that bends.

    Parameters
    ----------
    x : ndarray
        Shape (n_rows, n_features).

    Returns
    -------
    ndarray
        Shape (n_rows, n_features + n_features (n_features + 1) / 2).
    """
    x = np.asarray(x, dtype=np.float64)
    i, j = np.triu_indices(x.shape[1])
    return np.column_stack([x, x[:, i] * x[:, j]])


def floor_table(
    recs: pd.DataFrame, lam_tel: float, lam_orc: float,
    tel_features: Sequence[str] = TELEMETRY_FEATURES,
    orc_features: Sequence[str] = ORACLE_FEATURES,
    lam_quad: float | None = None,
) -> pd.DataFrame:  # fmt: skip
    """Per direction and point: trips and mean |R - forecast| / final [%] for ours, the
    best linear forecast from telemetry and the oracle (fitted by :func:`fit_loo` on ours'
    residual, per direction and point); with ``lam_quad`` also the oracle on
    :func:`quadratic` features (column ``oracle_quad``)."""
    rows = []
    for (route_id, p), g in recs.groupby(["route_id", "point"]):
        if len(g) < 6:
            continue
        y = (g["r_kwh"] - g["r_ours"]).to_numpy()
        f = g["final_kwh"].abs().to_numpy()
        e_ours = np.abs(y)
        xt = g[list(tel_features)].to_numpy()
        e_tel = np.abs(y - fit_loo(xt, y, lam_tel))
        e_day = np.abs(y - fit_loo(xt, y, lam_tel, groups=g["date"].to_numpy()))
        e_bias = np.abs(y - fit_loo(xt, y, 1e12))
        xo = g[list(orc_features)].to_numpy()
        e_orc = np.abs(y - fit_loo(xo, y, lam_orc))
        e_in = np.abs(y - fit_loo(xo, y, lam_orc, loo=False))
        e_quad = (
            np.abs(y - fit_loo(quadratic(xo), y, lam_quad)) if lam_quad is not None else y * np.nan
        )
        rows.append(
            {
                "route": route_id,
                "point": p,
                "trips": len(g),
                "ours": float(np.mean(e_ours / f) * 100.0),
                "bias": float(np.mean(e_bias / f) * 100.0),
                "telemetry": float(np.mean(e_tel / f) * 100.0),
                "tel_days": float(np.mean(e_day / f) * 100.0),
                "oracle": float(np.mean(e_orc / f) * 100.0),
                "in_sample": float(np.mean(e_in / f) * 100.0),
                "oracle_quad": float(np.mean(e_quad / f) * 100.0),
                "spread": float(np.mean(np.abs(g["r_kwh"] - g["r_kwh"].mean()) / f) * 100.0),
            }
        )
    return pd.DataFrame(rows)


def case_means(table: pd.DataFrame) -> pd.DataFrame:
    """Trip-weighted means of a :func:`floor_table` over its directions, per point [%]."""
    cols = list(_COLS)
    w = table.assign(**{c: table[c] * table["trips"] for c in cols})
    s = w.groupby("point")[["trips", *cols]].sum()
    return s[cols].div(s["trips"], axis=0).assign(trips=s["trips"]).reset_index()


def run_case(spec: str, cache: Path, reuse: bool = False) -> pd.DataFrame:
    """The :func:`point_records` of one case (simulation cached; the replays run afresh
    and their records are written to ``cache`` too, read back instead with ``reuse``)."""
    rec_p = cache / ("records-" + spec.replace(":", "_") + ".parquet")
    if reuse and rec_p.exists():
        return pd.read_parquet(rec_p)
    parts = spec.split(":")
    route, seed, start, eval_start = parts[0], int(parts[1]), parts[2], parts[3]
    tb, td, eb, ed = (int(x) for x in (parts[4:8] if len(parts) > 4 else (2, 3, 3, 6)))
    eseed = int(parts[8]) if len(parts) > 8 else seed + 1000
    train, _ = simulate(route, start, td, tb, seed, cache)
    valid, truth = simulate(route, eval_start, ed, eb, eseed, cache)
    geoms = ROUTE_PAIRS[route].geometries()
    s = EngineSettings(learning=True)
    with tempfile.TemporaryDirectory() as tmp:
        routes_path = Path(tmp) / "routes.toml"
        routes_for_geometries(
            list(geoms.values()), routes_path, get_bus_type("18m").chassis.unladen_mass_kg, "18m"
        )
        route_set = load_routes(routes_path)
        train_t = table_from_frame(train, label="train")
        valid_t = table_from_frame(valid, label="held out")
        with open_store(f"{tmp}/s.sqlite") as store:
            for rid in geoms:
                build_profile(train_t, route_set, rid, store)
            replay(train_t, route_set, store, s, keep_predictions=False, engine="batch")
            col = PointRows()
            res = replay(
                valid_t, route_set, store, s, on_rows=col.rows, keep_predictions=False,
                engine="batch",
            )  # fmt: skip
    recs = point_records(res.trips, col.got, truth, valid, ROUTE_PAIRS[route].utc_offset_h)
    recs.to_parquet(rec_p)
    return recs


def choose_lambda(
    recs: Sequence[pd.DataFrame], features: Sequence[str], bend: bool = False
) -> pd.Series:
    """Mean LOO error [% of final] over the training cases' directions and points, per
    penalty of :data:`LAMBDAS` (``bend``: on :func:`quadratic` features)."""
    out = {}
    for lam in LAMBDAS:
        errs = []
        for r in recs:
            for _, g in r.groupby(["route_id", "point"]):
                if len(g) < 6:
                    continue
                y = (g["r_kwh"] - g["r_ours"]).to_numpy()
                x = g[list(features)].to_numpy()
                e = np.abs(y - fit_loo(quadratic(x) if bend else x, y, lam))
                errs.append(float(np.mean(e / g["final_kwh"].abs().to_numpy()) * 100.0))
        out[lam] = float(np.mean(errs))
    return pd.Series(out)


def plot_floor(summary: pd.DataFrame, path: Path) -> None:
    """Bars per point: ours, best from telemetry, oracle (held-out means) and the aims."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    aims = {0.0: 6.0, 0.25: 3.0, 0.5: 2.0, 0.9: 0.7}
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=100)
    xs = np.arange(len(summary))
    wid = 0.26
    for k, (col, label, color) in enumerate(
        (
            ("ours", "ours (the engine)", "#1f77b4"),
            ("telemetry", "best linear forecast from telemetry (other trips)", "#ff7f0e"),
            ("oracle", "oracle: also told driver, load, weather", "#7f7f7f"),
        )
    ):
        ax.bar(xs + (k - 1) * wid, summary[col], wid, label=label, color=color)
    for i, p in enumerate(summary["point"]):
        ax.hlines(aims[float(p)], i - 1.6 * wid, i + 1.6 * wid, colors="k", linestyles="--")
    ax.plot([], [], "k--", label="issue 12 aim")
    ax.set_xticks(xs, ["departure" if p == 0 else f"at {100 * p:.0f} %" for p in summary["point"]])
    ax.set_xlabel("point of the trip (share of the route's distance)")
    ax.set_ylabel("mean |forecast - final| [% of trip]")
    ax.set_title("Held-out trips (BT Jul, 401 Apr, CNS-130 Jan): error of the trip-end forecast",
                 fontsize=9)  # fmt: skip
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", default=",".join(TRAINING + HELD_OUT))
    ap.add_argument("--cache", default="/tmp/floor")
    ap.add_argument("--plot", default=None, help="PNG path (e.g. docs/forecast-floor.png)")
    ap.add_argument("--lambdas", default=None, help="TEL,ORACLE,QUAD: skip choosing them")
    ap.add_argument(
        "--reuse-records",
        action="store_true",
        help="read the replays' point records from --cache (same engine only)",
    )
    ap.add_argument(
        "--previous-trip",
        action="store_true",
        help="both fits also see the bus's previous trip's residual that day",
    )
    ap.add_argument(
        "--hidden",
        default=None,
        help="the oracle is told only these of the hidden factors (comma-separated)",
    )
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    names = args.cases.split(",")
    recs: dict[str, pd.DataFrame] = {}
    for name in names:
        t0 = time.perf_counter()
        recs[name] = run_case(CASES.get(name, name), cache, args.reuse_records)
        n = recs[name]["trip"].nunique() if len(recs[name]) else 0
        print(f"case {name}: {n} scored held-out trips ({time.perf_counter() - t0:.0f} s)")
    extra = ("prev_resid",) if args.previous_trip else ()
    hidden = ORACLE_FEATURES[len(TELEMETRY_FEATURES) :]
    if args.hidden:
        wrong = sorted(set(args.hidden.split(",")) - set(hidden))
        if wrong:
            raise SystemExit(f"unknown --hidden {wrong}; known: {', '.join(hidden)}")
        hidden = tuple(args.hidden.split(","))
    tel_f, orc_f = TELEMETRY_FEATURES + extra, TELEMETRY_FEATURES + hidden + extra
    if args.lambdas:
        lam_tel, lam_orc, lam_quad = (float(v) for v in args.lambdas.split(","))
    else:
        train = [recs[n] for n in names if n in TRAINING]
        if not train:
            raise SystemExit("no training case among --cases: give --lambdas TEL,ORACLE,QUAD")
        g_tel = choose_lambda(train, tel_f)
        g_orc = choose_lambda(train, orc_f)
        g_quad = choose_lambda(train, orc_f, bend=True)
        print("\nridge penalty on the training cases (mean LOO error, % of final):")
        grid = pd.DataFrame({"telemetry": g_tel, "oracle": g_orc, "oracle_quad": g_quad})
        print(grid.round(3).to_string())
        lam_tel, lam_orc = float(g_tel.idxmin()), float(g_orc.idxmin())
        lam_quad = float(g_quad.idxmin())
    print(f"penalties used: telemetry {lam_tel:g}, oracle {lam_orc:g}, quadratic {lam_quad:g}")
    groups = {"training": [n for n in names if n in TRAINING],
              "held out": [n for n in names if n not in TRAINING]}  # fmt: skip
    summaries: dict[str, pd.DataFrame] = {}
    for label, members in groups.items():
        if not members:
            continue
        print(f"\n{label} cases: mean |R - forecast| [% of the trip's final energy]")
        print(f"  {'case':>11s} {'direction':>10s} {'point':>5s} {'trips':>5s} "
              + " ".join(f"{c:>9s}" for c in _COLS))  # fmt: skip
        per_case = []
        for name in members:
            tab = floor_table(recs[name], lam_tel, lam_orc, tel_f, orc_f, lam_quad)
            for r in tab.to_dict("records"):
                print(f"  {name:>11s} {r['route']:>10s} {r['point']:5.2f} {r['trips']:5d} "
                      + " ".join(f"{r[c]:9.2f}" for c in _COLS))  # fmt: skip
            per_case.append(case_means(tab).assign(case=name))
        allm = pd.concat(per_case)
        summ = allm.groupby("point")[list(_COLS)].mean().reset_index()
        summaries[label] = summ
        print(f"\n  {label}: per case (trip-weighted over directions), then the mean of cases")
        for r in allm.to_dict("records"):
            print(f"  {r['case']:>11s} {'':>10s} {r['point']:5.2f} {r['trips']:5.0f} "
                  + " ".join(f"{r[c]:9.2f}" for c in _COLS))  # fmt: skip
        for r in summ.to_dict("records"):
            print(f"  {'mean':>11s} {'':>10s} {r['point']:5.2f} {'':>5s} "
                  + " ".join(f"{r[c]:9.2f}" for c in _COLS))  # fmt: skip
    if args.plot and "held out" in summaries:
        plot_floor(summaries["held out"], Path(args.plot))
        print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()

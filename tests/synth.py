"""Small, realistic synthetic bus telemetry for the engine tests (no simulator needed).

A straight route of ``length_m`` heading west (direction A) from (51.44, 5.47), stops every
``stop_spacing_m``; the bus stands at the terminal for ``layover_s``, drives with
accelerate/cruise/brake between stops, dwells at stops, and arrives at the far terminal;
then it drives back (direction B). Powers follow a simple longitudinal model, so the
energies are known exactly: drive energy = integral of P_drive dt, aux = P_aux dt.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from busenergy.routes import Route, RouteSet, Zone

LAT0, LON0 = 51.44, 5.47
M_PER_DEG_LAT = 111_195.0
M_PER_DEG_LON = M_PER_DEG_LAT * math.cos(math.radians(LAT0))


def route_set(
    length_m: float = 3000.0,
    unladen_mass_kg: float = 19000.0,
    mean_load_kg: float | None = None,
) -> RouteSet:
    """Routes T-A (west) and T-B (east) with zones at both terminals (``mean_load_kg``:
    the routes file's optional key, default the package's)."""
    lon1 = LON0 - length_m / M_PER_DEG_LON
    extra = {} if mean_load_kg is None else {"mean_load_kg": mean_load_kg}
    a = Route(
        "T-A", "test west", unladen_mass_kg, Zone(LAT0, LON0, 270.0), Zone(LAT0, lon1, 270.0),
        extra=dict(extra),
    )
    b = Route(
        "T-B", "test east", unladen_mass_kg, Zone(LAT0, lon1, 90.0), Zone(LAT0, LON0, 90.0),
        extra=dict(extra),
    )
    return RouteSet((a, b))


def _speed_trace(
    length_m: float, stop_spacing_m: float, v_max: float, accel: float, dwell_s: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Speed and distance arrays over one trip from standstill to standstill."""
    speeds: list[np.ndarray] = []
    n_seg = max(1, round(length_m / stop_spacing_m))
    seg = length_m / n_seg
    for k in range(n_seg):
        # trapezoid speed profile over seg metres
        v_top = min(v_max, math.sqrt(accel * seg))
        t_acc = v_top / accel
        d_acc = 0.5 * accel * t_acc**2
        t_cruise = max(0.0, (seg - 2 * d_acc) / v_top)
        total = 2 * t_acc + t_cruise
        t = np.arange(0.0, total, dt)
        v = np.minimum.reduce([accel * t, np.full_like(t, v_top), accel * (total - t)])
        v = np.clip(v, 0.0, None)
        speeds.append(v)
        if k < n_seg - 1:
            speeds.append(np.zeros(int(dwell_s / dt)))
    v = np.concatenate(speeds + [np.zeros(1)])
    d = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)))
    d *= length_m / d[-1]  # land exactly on the terminal
    return v, d


def make_day(
    vehicle_id: str = "bus1",
    n_trips: int = 4,
    t0: float = 1_700_000_000.0,
    length_m: float = 3000.0,
    seed: int = 1,
    dt: float = 0.1,
    layover_s: float = 120.0,
    mass_kg: tuple[float, ...] | None = None,
    aux_w: float = 8000.0,
    unladen_mass_kg: float = 19000.0,
    stop_spacing_m: float = 500.0,
) -> pd.DataFrame:
    """One vehicle's continuous log with ``n_trips`` alternating A/B trips.

    Returns a contract telemetry frame; ``frame.attrs["truth"]`` lists per trip the true
    departure and arrival times and the true battery energy between them (kWh).
    """
    rng = np.random.default_rng(seed)
    frames = []
    truth = []
    t_cursor = t0
    odo = 0.0
    for k in range(n_trips):
        m = mass_kg[k % len(mass_kg)] if mass_kg else unladen_mass_kg + rng.uniform(500, 4000)
        v, d = _speed_trace(length_m, stop_spacing_m, 12.0 + rng.uniform(-1, 1), 1.0, 15.0, dt)
        stand = np.zeros(int(layover_s / dt))
        v_all = np.concatenate((stand, v))
        d_all = np.concatenate((np.zeros(len(stand)), d))
        n = len(v_all)
        t = t_cursor + np.arange(n) * dt
        a = np.gradient(v_all, dt)
        grade = 0.01 * np.sin(d_all / 400.0)
        f = m * 1.05 * a + m * 9.81 * (0.008 + grade) + 0.5 * 1.2 * 7.5 * v_all**2
        f = np.where(v_all > 0.05, f, 0.0)
        p_wheel = f * v_all
        p_drive = np.where(p_wheel > 0, p_wheel / 0.9, p_wheel * 0.7)
        p_aux = aux_w * (1 + 0.1 * rng.standard_normal(n)) * (1 + 0.2 * math.sin(k))
        p_bat = p_drive + p_aux
        vb = 650.0 - 0.02 * (p_bat / 650.0)
        ib = p_bat / vb
        vdrv = vb - 1.0
        idrv = p_drive / vdrv
        forward = k % 2 == 0
        x = d_all if forward else length_m - d_all
        lon = LON0 - x / M_PER_DEG_LON
        lat = np.full(n, LAT0) + rng.normal(0, 2e-6, n)
        heading = np.full(n, 270.0 if forward else 90.0) + rng.normal(0, 2.0, n)
        rid = "T-A" if forward else "T-B"
        frames.append(
            pd.DataFrame(
                {
                    "time": t,
                    "vehicle_id": vehicle_id,
                    "route_id": rid,
                    "lat": lat,
                    "lon": lon,
                    "heading": heading % 360.0,
                    "speed": v_all,
                    "distance": odo + d_all,
                    "battery_voltage": vb,
                    "battery_current": ib,
                    "drive_voltage": vdrv,
                    "drive_current": idrv,
                    "ambient_temperature": 10.0,
                    "soc": 80.0,
                }
            )
        )
        dep = len(stand) - 1  # last standstill sample before moving
        e_bat = np.concatenate(([0.0], np.cumsum(0.5 * (p_bat[1:] + p_bat[:-1]) * dt)))
        truth.append(
            {
                "vehicle_id": vehicle_id,
                "route_id": rid,
                "trip_index": k,
                "start_time": t[dep],
                "end_time": t[-1],
                "battery_kwh": (e_bat[-1] - e_bat[dep]) / 3.6e6,
                "mass_kg": m,
            }
        )
        odo += d_all[-1]
        t_cursor = t[-1] + dt
    frame = pd.concat(frames, ignore_index=True)
    frame.attrs["truth"] = truth
    return frame


# ---------------------------------------------------------------- paths (issue 12 point 8)
def _west_line(length_m: float, step_m: float = 50.0) -> list[list[float]]:
    x = np.append(np.arange(0.0, length_m, step_m), length_m)
    return [[LAT0, LON0 - float(v) / M_PER_DEG_LON] for v in x]


def path_route_set(
    length_m: float = 3000.0,
    unladen_mass_kg: float = 19000.0,
    branch_at_m: float | None = None,
    branch_first: bool = True,
) -> RouteSet:
    """:func:`route_set` with each route's ``polyline`` (the straight line it drives).

    With ``branch_at_m``, a decoy route ``T-X`` shares T-A's start zone and its path up to
    ``branch_at_m``, then turns north for 1500 m to its own stop zone; listed before T-A
    when ``branch_first``.
    """
    base = route_set(length_m, unladen_mass_kg)
    a, b = base.routes
    line = _west_line(length_m)
    a = Route(a.id, a.name, a.unladen_mass_kg, a.start, a.stop, {"polyline": line})
    b = Route(b.id, b.name, b.unladen_mass_kg, b.start, b.stop, {"polyline": line[::-1]})
    routes = [a, b]
    if branch_at_m is not None:
        shared = _west_line(branch_at_m)
        lon_b = shared[-1][1]
        north = [
            [LAT0 + float(y) / M_PER_DEG_LAT, lon_b] for y in np.arange(50.0, 1501.0, 50.0)
        ]
        x = Route(
            "T-X",
            "decoy branch",
            unladen_mass_kg,
            a.start,
            Zone(north[-1][0], lon_b, 0.0),
            {"polyline": shared + north},
        )
        routes = [x, a, b] if branch_first else [a, b, x]
    return RouteSet(tuple(routes))


def add_detour(
    frame: pd.DataFrame,
    trip_index: int,
    from_m: float,
    to_m: float,
    offset_m: float = 250.0,
    ramp_m: float = 80.0,
    rejoin: bool = True,
) -> pd.DataFrame:
    """The frame with trip ``trip_index`` (a T-A trip) moved ``offset_m`` north between
    route distances ``from_m`` and ``to_m`` (ramps of ``ramp_m``): a detour on a road
    parallel to the route, same length; ``rejoin=False`` stays off to the trip's end."""
    truth = frame.attrs["truth"][trip_index]
    out = frame.copy()
    inside = (out["time"] >= truth["start_time"]) & (out["time"] <= truth["end_time"])
    x = (LON0 - out.loc[inside, "lon"]) * M_PER_DEG_LON
    up = np.clip((x - from_m) / ramp_m, 0.0, 1.0)
    down = np.clip((to_m - x) / ramp_m, 0.0, 1.0) if rejoin else np.ones(len(x))
    share = np.minimum(up, down)
    out.loc[inside, "lat"] = out.loc[inside, "lat"] + offset_m * share / M_PER_DEG_LAT
    out.attrs["truth"] = frame.attrs["truth"]
    return out

"""The per-vehicle sample loop of the batch path: the reference in Python, run in C.

This module holds the loop as plain Python over scalars and numpy arrays (the readable
reference, and the fallback when the package was built without a C compiler), the state
layout (the ``F_*``/``S_*``/``P_*`` indices) and :data:`kernel_run`, the loop the batch
path calls: the C translation in ``_ckernel.c`` (built at install by ``setup.py``, as the
mypyc modules are), or :func:`run` below when the extension is not there.

Why C (issue 7 point 6 allows numba, Cython or C via cffi), measured on this project:

- **numba** (the first batch kernel) compiles this very Python with LLVM, but every
  process pays its start-up: ``import numba`` and loading the cached machine code of each
  function cost about 0.9-1.0 s of CPU, a quarter of the per-sample ``busenergy replay``
  of a 16 h service day, before any sample is read (and the first run on a machine
  compiled for ~10 s). The aim (the whole command 4x faster than the per-sample engine)
  cannot be met with it. It also adds numba + llvmlite (~100 MB) to every install.
- **mypyc** (the per-sample hot path) keeps CPython objects per sample: ~0.3 M samples/s.
- **Cython** would give the loop, but adds a build dependency and a third language
  dialect for ~700 lines of scalar arithmetic.
- **C** through a CPython extension: a C compiler is required at install already (mypyc),
  the loop is scalar arithmetic over float64/int64 arrays that translates line for line,
  the extension takes numpy arrays through the buffer protocol (no numpy headers, no
  cffi at run time), loads in about a millisecond and runs the loop faster than numba.
  The price is that the logic lives twice (here and in ``_ckernel.c``): the parity tests
  compare the C loop with the per-sample engine, and ``tests/engine/test_kernel.py``
  compares it with this reference and checks the layout constants on both sides.
  Compiled with ``-ffp-contract=off`` and without ``-ffast-math``, every operation rounds
  as CPython's float does (IEEE float64; ``%`` as Python's), so the numbers are the same.

The loop mirrors ``telemetry/cleaning.py`` (SampleCleaner.push), ``routes/detector.py``
(TripDetector.update) and ``engine/vehicle.py`` (VehicleEngine.step, _estimate,
_bridge_gap, the trip recorder) statement by statement. All state lives in arrays carried
between calls (``fs`` floats, ``st`` integers, named by the ``F_*``/``S_*`` indices below),
so a call can stop at any sample and the next call resumes there. It returns to Python
(:mod:`busenergy.engine.batch.fleet`) at the events that touch shared state - a trip start
(the route's profile from the shared cache, the trip id from the store) and a trip end
(summary, store write, profile update) - when the recorder buffer is full, and at the end
of its input. Reliability and the check bits are in two small functions of their own
(:func:`reliability` and :func:`check_bits`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

# ---------------------------------------------------------------------------- constants
J_PER_KWH = 3.6e6
INV_J_PER_KWH = 1.0 / 3.6e6
MAX_DT_SCALE = 600.0
RATE_WINDOW = 64

# detector states and events (routes/detector.py)
IDLE, ARMED, RUNNING, ARRIVING = 0, 1, 2, 3
EV_NONE, ARM, ANCHOR, DEPART, END_HERE, END_BEFORE, ABANDON, RESTART, DISARM = range(9)

# check bits (engine/checks.py)
CAN_OK = 1 << 0
PREPROCESS_OK = 1 << 1
ESTIMATION_ACTIVE = 1 << 2
DRIVE_OK = 1 << 3
AUX_OK = 1 << 4
TOTAL_OK = 1 << 5
RELIABILITY_OK = 1 << 6
OUTPUT_OK = 1 << 8
ERRORS_OK = DRIVE_OK | AUX_OK | TOTAL_OK

# trip flags as bits (the Python side turns them back into names: FLAG_NAMES)
FL_RESTARTED = 1 << 0
FL_LEFT_ROUTE = 1 << 1
FL_TOO_LONG = 1 << 2
FL_GAP_BRIDGED = 1 << 3
FL_GAP_TOO_LONG = 1 << 4
FL_BATTERY_ONLY = 1 << 5
FL_NO_PROFILE = 1 << 6
FL_STREAM_ENDED = 1 << 7
FLAG_NAMES = (
    (FL_RESTARTED, "restarted"),
    (FL_LEFT_ROUTE, "left_route"),
    (FL_TOO_LONG, "too_long"),
    (FL_GAP_BRIDGED, "gap_bridged"),
    (FL_GAP_TOO_LONG, "gap_too_long"),
    (FL_BATTERY_ONLY, "battery_only"),
    (FL_NO_PROFILE, "no_profile"),
    (FL_STREAM_ENDED, "stream_ended"),
)

# what a call returns
RET_DONE = 0  # the input is used up
RET_START = 1  # a trip starts at sample S_NEXT: Python fills in the profile, then resumes
RET_END = 2  # a trip ended (at sample S_NEXT - 1): Python stores it, then resumes
RET_GROW = 3  # the recorder buffer is full: Python enlarges it, then resumes at S_NEXT

STATUS_COMPLETE = 1
STATUS_ABANDONED = 2

# integer state st[...]
S_STARTED = 0
S_N_DT = 1
S_REPAIRED = 2
S_POWER_OK = 3
S_DSTATE = 4
S_ROUTE = 5
S_STOP_HITS = 6
S_LEFT_START = 7
S_ABANDON_TOO_LONG = 8
S_SCHED = 9
S_UNKNOWN = 10
S_TRIP = 11
S_N = 12
S_FLAGS = 13
S_CHECKS = 14
S_HAS_LOOKUP = 15
S_LAST_I = 16
S_AUX_LAST_I = 17
S_PENDING = 18
S_NEXT = 19
S_OUT_N = 20
S_REC_N = 21
S_END_STATUS = 22
S_NCAND = 23
S_TRIPNO = 24
S_EV_I = 25
S_COUNTERS = 26  # 14 cleaning counters follow, in CleaningCounters order
N_COUNTERS = 14
S_SIZE = S_COUNTERS + N_COUNTERS
(
    C_ACCEPTED,
    C_BAD_TIME,
    C_DUPLICATE,
    C_TIME_BACKWARDS,
    C_GPS_HELD,
    C_HEADING_HELD,
    C_SPEED_HELD,
    C_ODOMETER_BACKWARDS,
    C_ODOMETER_RESETS,
    C_DISTANCE_INTEGRATED,
    C_POWER_MISSING,
    C_DRIVE_POWER_MISSING,
    C_GAPS,
    C_HIGH_RATE,
) = range(S_COUNTERS, S_COUNTERS + N_COUNTERS)

# float state fs[...]
(
    F_TIME,
    F_LAT,
    F_LON,
    F_HDG,
    F_SPEED,
    F_DIST,
    F_EBAT,
    F_EDRV,
    F_EAUX,
    F_PBAT,
    F_PDRV,
    F_DT,
    F_GAP_S,
    F_GAP_D,
    F_ODO_OFF,
    F_T_POW,
    F_D_POW,
    F_GAP_BAT,
    F_GAP_DRV,
    F_TYP_DT,
    F_MOV_HDG,
    F_MAX_D,
    F_MAX_T,
    F_START_T,
    F_START_D,
    F_ANCHOR,  # 5 values: time, distance, e_bat, e_drive, e_aux
) = range(26)
F_PREV = F_ANCHOR + 5  # 5 values
F_END = F_PREV + 5  # 5 values: the trip's end snapshot
(
    F_T0,
    F_D0,
    F_EB0,
    F_ED0,
    F_NORM,
    F_MASS,
    F_MASS_P,
    F_GAIN,
    F_GAIN_P,
    F_LAST_PROJ,
    F_NEXT_REC_D,
    F_NEXT_REC_T,
    F_TIME_TOT,
    F_INV_STEP,
    F_PSI_TOT,
    F_AUX_TOT,
    F_INV_LEN,
    F_INV_AUX_STEP,
    F_BR_S,
    F_BR_J,
    F_MASS0,
    F_PSI_SEEN,
    F_STEP_M,
    F_AUX_STEP_S,
    F_AUX_MEAN_W,
    F_GAIN0,  # the trip's prior aux gain (F_MASS0: its prior mass), set by Python
    # battery only (issue 8, busenergy.engine.split): battery energy and time over the
    # standstill intervals, the reference aux energy over them, the previous sample's
    # battery energy and reference aux energy (_Trip.stand_e_j ... prev_psi_a_kwh)
    F_STAND_E_J,
    F_STAND_S,
    F_STAND_REF_KWH,
    F_PREV_EB_J,
    F_PREV_PSI_A_KWH,
    # charging while standing (issue 8): energy fed in, previous sample standing (1.0)
    F_CHARGED_J,
    F_PREV_STAND,
    # (issue 12 point 1, mass is mass) the trip's reference mass (_Trip.mass_ref_kg), set
    # and read by Python only
    F_MASS_REF,
    # context at departure (issue 12 points 4-5): the pace of the remaining running time,
    # set by Python at the trip start (_Trip.pace0)
    F_PACE0,
) = range(F_END + 5, F_END + 40)
#: Points of the interval tables (EngineSettings.INTERVAL_POINTS) [1].
INT_POINTS = 11
# (issue 12 point 6, learned interval) the trip's interval tables (set by Python at the
# trip's start: the route's learned tables or the settings'), the projection recorded at
# each table point (engine/interval.record_points) and the next point to record
F_INT_LO = F_END + 40  # INT_POINTS values [%]
F_INT_HI = F_INT_LO + INT_POINTS  # INT_POINTS values [%]
F_INT_PTS = F_INT_HI + INT_POINTS  # INT_POINTS values [kWh]
F_INT_NEXT = F_INT_PTS + INT_POINTS  # index of the next point (as a float)
F_SIZE = F_INT_NEXT + 1

# parameters pf[...] (floats) and pi[...] (integers), from EngineSettings
(
    P_GAP_LIMIT,
    P_GAP_FACTOR,
    P_FAST_DT,
    P_ODO_RESET,
    P_STAND,
    P_MOVE,
    P_INV_DT,
    P_REC_STEP,
    P_REC_EVERY,
    P_MASS_AFTER,
    P_MASS_HALF,
    P_BATTERY_HALF,
    P_AUX_HALF,
    P_LIMIT_PCT,
    P_LIMIT_FRAC,
    P_REL_LIMIT,
    P_MAX_GAP,
    P_DRIVE_P0,
    P_AUX_P0,
    P_D1,
    P_D2,
    P_D3,
    P_A1,
    P_A2,
    P_A3,
    P_REL_FLOOR,
    P_MASS_RAMP_FROM,
    P_MASS_RAMP_TO,
    P_AUX_RAMP_FROM,
    P_AUX_RAMP_TO,
    P_INT_Z,
    P_INT_LO,  # INT_POINTS values: interval_low_pct (the trips use F_INT_LO/HI)
) = range(32)
P_INT_HI = P_INT_LO + INT_POINTS  # INT_POINTS values: interval_high_pct
PF_SIZE = P_INT_HI + INT_POINTS
(
    PI_DRIVETRAIN,
    PI_INTERVAL_MEAN,
    PI_REMAINDER,
    PI_CHECK_AFTER,
    PI_EST_KIND,  # 0 kalman, 1 rls, 2 gradient
    PI_D_NORMALISED,
    PI_A_NORMALISED,
    PI_BATTERY_SPLIT,  # battery only and EngineSettings.battery_only_split
) = range(8)
PI_SIZE = 8
EST_KALMAN, EST_RLS, EST_GRADIENT = 0, 1, 2

# route table columns rt[route, ...]: start zone, stop zone, unladen mass
(
    R_S_LAT,
    R_S_LON,
    R_S_HDG,
    R_S_LATR,
    R_S_LONR,
    R_S_HDGR,
    R_E_LAT,
    R_E_LON,
    R_E_HDG,
    R_E_LATR,
    R_E_LONR,
    R_E_HDGR,
    R_MASS,
) = range(13)
R_SIZE = 13

# prediction output columns out[k, row] (floats) and outi[k, row] (integers)
OUT_COLUMNS = (
    "time",
    "distance",
    "progress",
    "normative_kwh",
    "projected_kwh",
    "measured_kwh",
    "estimated_kwh",
    "reliability",
    "mass_kg",
    "aux_gain",
    "error_pct",
    "deviation_pct",
    "remainder_kwh",
    "source_kwh",
    "drive_measured_kwh",
    "aux_measured_kwh",
    "bridged_kwh",
    "projected_low_kwh",
    "projected_high_kwh",
)
OI_CHECKS, OI_TRIPNO, OI_ROW = 0, 1, 2


def _jit(f: Callable[..., Any]) -> Callable[..., Any]:
    """Marks the loop's functions (they were numba's ``njit``; _ckernel.c mirrors them)."""
    return f


# ---------------------------------------------------------------------------- helpers
@_jit
def _hdiff(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return 360.0 - d if d > 180.0 else d


@_jit
def _in_start_box(rt, j, lat, lon):  # type: ignore[no-untyped-def]
    return abs(lat - rt[j, R_S_LAT]) < rt[j, R_S_LATR] and abs(lon - rt[j, R_S_LON]) < rt[
        j, R_S_LONR
    ]


@_jit
def _start_contains(rt, j, lat, lon, hdg):  # type: ignore[no-untyped-def]
    return (
        abs(lat - rt[j, R_S_LAT]) < rt[j, R_S_LATR]
        and abs(lon - rt[j, R_S_LON]) < rt[j, R_S_LONR]
        and _hdiff(hdg, rt[j, R_S_HDG]) < rt[j, R_S_HDGR]
    )


@_jit
def _stop_contains(rt, j, lat, lon, hdg):  # type: ignore[no-untyped-def]
    return (
        abs(lat - rt[j, R_E_LAT]) < rt[j, R_E_LATR]
        and abs(lon - rt[j, R_E_LON]) < rt[j, R_E_LONR]
        and _hdiff(hdg, rt[j, R_E_HDG]) < rt[j, R_E_HDGR]
    )


@_jit
def _estimator_step(kind, a1, a2, a3, normalised, theta, p, psi, y, dt_scale):  # type: ignore[no-untyped-def]
    """The estimators' fast steppers (estimators/*.make_stepper), operation for operation."""
    if kind == EST_KALMAN:
        r1 = a1
        r2 = a2
        denom = r2 + psi * p * psi
        k = (p / denom) * psi
        return theta + k * (y - psi * theta), p * (r2 / denom) + r1 * dt_scale
    if kind == EST_RLS:
        lam1 = a1
        p_min = a2
        p_max = a3
        lam = lam1 if dt_scale == 1.0 else lam1**dt_scale
        q = p / (lam + psi * p * psi)
        return (
            theta + (q * psi) * (y - psi * theta),
            p_max if q > p_max else (p_min if q < p_min else q),
        )
    gamma = a1
    bias = a2
    if normalised:
        k = gamma / (psi * psi + bias) * dt_scale * psi
    else:
        k = gamma * dt_scale * psi
    return theta + k * (y - psi * theta), p


@_jit
def reliability(a_rel: float) -> float:
    """SYSTEM.md 7's reliability from |error| plus the bridged share (NaN -> 0) [%]."""
    return 0.0 if not a_rel <= 20.0 else (100.0 if a_rel < 1.0 else 100.0 - 5.0 * a_rel)


@_jit
def check_bits(  # type: ignore[no-untyped-def]
    base, projected, est, meas, m, n, power_ok, n_s, dt, typ, repaired, check_after,
    a, limit_pct, lim, est_drive, y_drive, est_aux, y_aux, rel, rel_limit,
):  # fmt: skip
    """The checks column (SYSTEM.md 9), as VehicleEngine._estimate sets it."""
    mask = base
    if (
        math.isfinite(projected)
        and math.isfinite(est)
        and math.isfinite(meas)
        and math.isfinite(m)
        and math.isfinite(n)
    ):
        mask |= OUTPUT_OK
    if power_ok and (n_s == 1 or not (dt <= 0.5 * typ or dt >= 2.0 * typ)):
        mask |= CAN_OK
    if not repaired:
        mask |= PREPROCESS_OK
    if n_s <= check_after:
        mask |= ERRORS_OK
    else:
        if a <= limit_pct:
            mask |= TOTAL_OK
        if not (abs(est_drive - y_drive) > lim * abs(y_drive) > 1e-6 * lim):
            mask |= DRIVE_OK
        if not (abs(est_aux - y_aux) > lim * abs(y_aux) > 1e-6 * lim):
            mask |= AUX_OK
    if rel > rel_limit:
        mask |= RELIABILITY_OK
    return mask


@_jit
def _table_at(table, x):  # type: ignore[no-untyped-def]
    if x <= 0.0:
        return table[0]
    i = int(x)
    last = table.shape[0] - 1
    if i >= last:
        return table[last]
    return table[i] + (x - i) * (table[i + 1] - table[i])


@_jit
def _aux_energy(fs, aux_tab, elapsed_s):  # type: ignore[no-untyped-def]
    """ProfileLookup.aux_energy [kWh]."""
    x = elapsed_s / fs[F_AUX_STEP_S]
    if x <= 0.0:
        return 0.0
    i = int(x)
    last = aux_tab.shape[0] - 1
    if i >= last:
        extra_s = elapsed_s - last * fs[F_AUX_STEP_S]
        return aux_tab[last] + fs[F_AUX_MEAN_W] * extra_s / 3.6e6
    f = x - i
    return aux_tab[i] + f * (aux_tab[i + 1] - aux_tab[i])


# ---------------------------------------------------------------------------- cleaner
@_jit
def _push(fs, st, pf, pi, dts, t, lat, lon, hdg, spd, odo, vb, ib, vd, idr):  # type: ignore[no-untyped-def]
    """SampleCleaner.push; True when the sample is accepted."""
    last_t = fs[F_TIME]
    if t - t != 0.0:
        st[C_BAD_TIME] += 1
        return False
    if st[S_STARTED]:
        if t == last_t:
            st[C_DUPLICATE] += 1
            return False
        if t < last_t:
            st[C_TIME_BACKWARDS] += 1
            return False
        dt = t - last_t
    else:
        dt = 0.0
        st[S_STARTED] = 1
    st[C_ACCEPTED] += 1
    repaired = False
    if dt > 0.0:
        if dt < pf[P_FAST_DT]:
            st[C_HIGH_RATE] += 1
        k = st[S_N_DT]
        dts[k % RATE_WINDOW] = dt
        k += 1
        st[S_N_DT] = k
        if k % RATE_WINDOW == 0 or (k < RATE_WINDOW and (k & (k - 1)) == 0 and k >= 4):
            n = k if k < RATE_WINDOW else RATE_WINDOW
            window = np.sort(dts[:n])
            half = n // 2
            fs[F_TYP_DT] = window[half] if n % 2 else 0.5 * (window[half - 1] + window[half])
    fs[F_DT] = dt
    fs[F_TIME] = t
    if math.isfinite(lat) and math.isfinite(lon):  # NaN and inf are held
        fs[F_LAT] = lat
        fs[F_LON] = lon
    else:
        st[C_GPS_HELD] += 1
        repaired = True
    if math.isfinite(hdg):
        fs[F_HDG] = hdg % 360.0
    else:
        st[C_HEADING_HELD] += 1
        repaired = True
    prev_speed = fs[F_SPEED]
    if math.isfinite(spd) and spd > -1e3:
        speed = spd if spd > 0.0 else 0.0
        fs[F_SPEED] = speed
    else:
        st[C_SPEED_HELD] += 1
        speed = prev_speed
        repaired = True
    d = fs[F_DIST]
    if math.isfinite(odo):
        if fs[F_ODO_OFF] != fs[F_ODO_OFF]:
            fs[F_ODO_OFF] = odo - d
        d_new = odo - fs[F_ODO_OFF]
        if d_new < d - pf[P_ODO_RESET]:
            st[C_ODOMETER_RESETS] += 1
            fs[F_ODO_OFF] = odo - d
            d_new = d
        elif d_new < d:
            st[C_ODOMETER_BACKWARDS] += 1
            repaired = True
            d_new = d
    else:
        st[C_DISTANCE_INTEGRATED] += 1
        d_new = d + 0.5 * (prev_speed + speed) * dt
    fs[F_DIST] = d_new
    p_bat = vb * ib
    fs[F_GAP_S] = 0.0
    drivetrain = pi[PI_DRIVETRAIN] != 0
    interval_mean = pi[PI_INTERVAL_MEAN] != 0
    if math.isfinite(p_bat):
        if drivetrain:
            p_drv = vd * idr
            if not math.isfinite(p_drv):
                st[C_DRIVE_POWER_MISSING] += 1
                repaired = True
                p_drv = fs[F_PDRV] if fs[F_PDRV] == fs[F_PDRV] else 0.0
        else:
            p_drv = math.nan
        t_prev = fs[F_T_POW]
        st[S_POWER_OK] = 1
        if t_prev == t_prev:
            span = t - t_prev
            if span > pf[P_GAP_LIMIT] and span > pf[P_GAP_FACTOR] * fs[F_TYP_DT]:
                st[C_GAPS] += 1
                fs[F_GAP_S] = span
                fs[F_GAP_D] = d_new - fs[F_D_POW]
            if interval_mean:
                e_bat = span * p_bat
            else:
                e_bat = 0.5 * span * (fs[F_PBAT] + p_bat)
            fs[F_EBAT] += e_bat
            fs[F_GAP_BAT] = e_bat
            if drivetrain:
                if interval_mean:
                    e_drv = span * p_drv
                else:
                    e_drv = 0.5 * span * (fs[F_PDRV] + p_drv)
                fs[F_EDRV] += e_drv
                fs[F_EAUX] += e_bat - e_drv
                fs[F_GAP_DRV] = e_drv
        fs[F_PBAT] = p_bat
        fs[F_PDRV] = p_drv
        fs[F_T_POW] = t
        fs[F_D_POW] = d_new
    else:
        st[C_POWER_MISSING] += 1
        repaired = True
        st[S_POWER_OK] = 0
    st[S_REPAIRED] = 1 if repaired else 0
    return True


# ---------------------------------------------------------------------------- detector
@_jit
def _reset(fs, st):  # type: ignore[no-untyped-def]
    st[S_DSTATE] = IDLE
    st[S_ROUTE] = -1
    st[S_STOP_HITS] = 0
    fs[F_MAX_D] = math.inf
    fs[F_MAX_T] = math.inf


@_jit
def _depart(st):  # type: ignore[no-untyped-def]
    st[S_DSTATE] = RUNNING
    st[S_STOP_HITS] = 0
    st[S_LEFT_START] = 0
    return DEPART


@_jit
def _other_start(st, rt, same_start, cur, hits, route, lat, lon, hdg):  # type: ignore[no-untyped-def]
    found = False
    for j in range(rt.shape[0]):
        if not cur[j]:
            continue
        if j == route or same_start[j, route]:
            continue
        if _start_contains(rt, j, lat, lon, hdg):
            hits[j] += 1
            if hits[j] >= 2:
                found = True
        else:
            hits[j] = 0
    if found:
        hits[:] = 0
    return found


@_jit
def _detect(fs, st, pf, rt, same_start, cur, hits):  # type: ignore[no-untyped-def]
    """TripDetector.update on the cleaned sample in ``fs``; returns the event."""
    lat = fs[F_LAT]
    lon = fs[F_LON]
    hdg = fs[F_HDG]
    speed = fs[F_SPEED]
    state = st[S_DSTATE]
    standing = not speed > pf[P_STAND]
    if not standing:
        fs[F_MOV_HDG] = hdg
    if state == IDLE:
        for j in range(rt.shape[0]):
            if not cur[j]:
                continue
            if _in_start_box(rt, j, lat, lon) and (
                standing or _hdiff(hdg, rt[j, R_S_HDG]) < rt[j, R_S_HDGR]
            ):
                hits[j] += 1
                if hits[j] >= 2:
                    st[S_DSTATE] = ARMED
                    st[S_ROUTE] = j
                    hits[:] = 0
                    if speed > pf[P_MOVE]:
                        return _depart(st)
                    return ARM
            else:
                hits[j] = 0
        return EV_NONE
    route = st[S_ROUTE]
    if route < 0:
        _reset(fs, st)
        return EV_NONE
    if state == ARMED:
        inside = _in_start_box(rt, route, lat, lon)
        if standing:
            return ANCHOR if inside else EV_NONE
        if speed > pf[P_MOVE] or not inside:
            if _hdiff(hdg, rt[route, R_S_HDG]) < rt[route, R_S_HDGR]:
                return _depart(st)
            for j in range(rt.shape[0]):
                if cur[j] and j != route and _start_contains(rt, j, lat, lon, hdg):
                    st[S_ROUTE] = j
                    return _depart(st)
            _reset(fs, st)
            return DISARM
        return EV_NONE
    if standing:
        hdg = fs[F_MOV_HDG]
    if (
        fs[F_DIST] - fs[F_START_D] > fs[F_MAX_D]
        or fs[F_TIME] - fs[F_START_T] > fs[F_MAX_T]
    ):
        _reset(fs, st)
        st[S_ABANDON_TOO_LONG] = 1
        return ABANDON
    if state == RUNNING:
        slat = rt[route, R_E_LAT]
        slon = rt[route, R_E_LON]
        slr = rt[route, R_E_LATR]
        slo = rt[route, R_E_LONR]
        if (
            -slr < lat - slat < slr
            and -slo < lon - slon < slo
            and _stop_contains(rt, route, lat, lon, hdg)
        ):
            st[S_STOP_HITS] += 1
            if st[S_STOP_HITS] >= 2:
                st[S_DSTATE] = ARRIVING
                if speed <= pf[P_STAND]:
                    _reset(fs, st)
                    return END_HERE
        else:
            st[S_STOP_HITS] = 0
            if st[S_NCAND] > 1 and _other_start(
                st, rt, same_start, cur, hits, route, lat, lon, hdg
            ):
                _reset(fs, st)
                st[S_ABANDON_TOO_LONG] = 0
                return ABANDON
            if not st[S_LEFT_START]:
                if not _in_start_box(rt, route, lat, lon):
                    st[S_LEFT_START] = 1
                elif standing:
                    return RESTART
        return EV_NONE
    inside = abs(lat - rt[route, R_E_LAT]) < rt[route, R_E_LATR] and abs(
        lon - rt[route, R_E_LON]
    ) < rt[route, R_E_LONR]
    if not inside:
        _reset(fs, st)
        return END_BEFORE
    if speed <= pf[P_STAND]:
        _reset(fs, st)
        return END_HERE
    return EV_NONE


# ---------------------------------------------------------------------------- engine
@_jit
def _snapshot(fs, at):  # type: ignore[no-untyped-def]
    fs[at] = fs[F_TIME]
    fs[at + 1] = fs[F_DIST]
    fs[at + 2] = fs[F_EBAT]
    fs[at + 3] = fs[F_EDRV]
    fs[at + 4] = fs[F_EAUX]


@_jit
def _reanchor(fs, st, pf, rt, at, rec_t, rec_d, rec_ed, rec_ea):  # type: ignore[no-untyped-def]
    """Detector.begin + _Trip.reanchor at the snapshot stored at ``fs[at:at + 5]``."""
    fs[F_START_T] = fs[at]
    fs[F_START_D] = fs[at + 1]
    fs[F_T0] = fs[at]
    fs[F_D0] = fs[at + 1]
    fs[F_EB0] = fs[at + 2]
    fs[F_ED0] = fs[at + 3]
    # the trip's prior (engine/prior.py), filled in by Python's _start_trip
    fs[F_MASS] = fs[F_MASS0]
    fs[F_MASS_P] = pf[P_DRIVE_P0]
    fs[F_PSI_SEEN] = 0.0
    fs[F_STAND_E_J] = 0.0
    fs[F_STAND_S] = 0.0
    fs[F_STAND_REF_KWH] = 0.0
    fs[F_PREV_EB_J] = 0.0
    fs[F_PREV_PSI_A_KWH] = 0.0
    fs[F_CHARGED_J] = 0.0
    fs[F_PREV_STAND] = 0.0
    fs[F_GAIN] = fs[F_GAIN0]
    fs[F_GAIN_P] = pf[P_AUX_P0]
    st[S_N] = 0
    fs[F_BR_S] = 0.0
    fs[F_BR_J] = 0.0
    rec_t[0] = 0.0
    rec_d[0] = 0.0
    rec_ed[0] = 0.0
    rec_ea[0] = 0.0
    st[S_REC_N] = 1
    fs[F_NEXT_REC_D] = 0.0
    fs[F_NEXT_REC_T] = 0.0


@_jit
def _end_trip(fs, st, at, status):  # type: ignore[no-untyped-def]
    for k in range(5):
        fs[F_END + k] = fs[at + k]
    st[S_END_STATUS] = status
    st[S_TRIP] = 0


@_jit
def _bridge_gap(fs, st, pf, pi, psi_tab, aux_tab):  # type: ignore[no-untyped-def]
    """VehicleEngine._bridge_gap; True when the trip was abandoned (gap too long)."""
    st[S_FLAGS] |= FL_GAP_BRIDGED
    gap_s = fs[F_GAP_S]
    if gap_s > pf[P_MAX_GAP]:
        st[S_FLAGS] |= FL_GAP_TOO_LONG
        _reset(fs, st)
        _end_trip(fs, st, F_PREV, STATUS_ABANDONED)
        return True
    fs[F_BR_S] += gap_s
    if not st[S_HAS_LOOKUP]:
        fs[F_BR_J] += abs(fs[F_GAP_BAT])
        return False
    d_now = fs[F_DIST] - fs[F_D0]
    d_before = d_now - fs[F_GAP_D]
    step = fs[F_STEP_M]
    drive_j = (
        fs[F_MASS] * (_table_at(psi_tab, d_now / step) - _table_at(psi_tab, d_before / step))
    ) * J_PER_KWH
    el_now = fs[F_TIME] - fs[F_T0]
    aux_j = (
        fs[F_GAIN] * (_aux_energy(fs, aux_tab, el_now) - _aux_energy(fs, aux_tab, el_now - gap_s))
    ) * J_PER_KWH
    # SampleCleaner.replace_gap_energy
    gap_bat = fs[F_GAP_BAT]
    gap_drv = fs[F_GAP_DRV]
    fs[F_EBAT] += (drive_j + aux_j) - gap_bat
    if pi[PI_DRIVETRAIN]:
        fs[F_EDRV] += drive_j - gap_drv
        fs[F_EAUX] += aux_j - (gap_bat - gap_drv)
    fs[F_GAP_BAT] = drive_j + aux_j
    fs[F_GAP_DRV] = drive_j
    fs[F_BR_J] += abs(fs[F_GAP_BAT])
    return False


@_jit
def _estimate(  # type: ignore[no-untyped-def]
    fs, st, pf, pi, psi_tab, aux_at_tab, time_tab, aux_tab, rec_t, rec_d, rec_ed, rec_ea,
    out, outi, out0, row,
):  # fmt: skip
    """VehicleEngine._estimate: one prediction row into ``out``/``outi`` (or none)."""
    d = fs[F_DIST] - fs[F_D0]
    el = fs[F_TIME] - fs[F_T0]
    eb = fs[F_EBAT] - fs[F_EB0]
    n_s = st[S_N] + 1
    st[S_N] = n_s
    drivetrain = pi[PI_DRIVETRAIN] != 0
    # this interval's battery energy; standing at its end; charging while standing
    deb = eb - fs[F_PREV_EB_J]
    fs[F_PREV_EB_J] = eb
    standing = fs[F_SPEED] <= pf[P_STAND] and not fs[F_GAP_S] > 0.0
    if standing and deb < 0.0 and fs[F_PREV_STAND] > 0.0:
        fs[F_CHARGED_J] -= deb
    fs[F_PREV_STAND] = 1.0 if standing else 0.0
    if drivetrain:
        ed = fs[F_EDRV] - fs[F_ED0]
        ea = eb - ed
    elif pi[PI_BATTERY_SPLIT]:
        # battery only: the standstill split (busenergy.engine.split.battery_only_aux_j)
        if standing:
            fs[F_STAND_E_J] += deb
            fs[F_STAND_S] += fs[F_DT]
        stand_s = fs[F_STAND_S]
        ea = 0.0
        if stand_s > 0.0:
            moving = el - stand_s
            if moving < 0.0:
                moving = 0.0
            ea = fs[F_STAND_E_J] + fs[F_STAND_E_J] / stand_s * moving
        last_ea = float(rec_ea[st[S_REC_N] - 1])  # float64 from here on, as in C
        if not ea > last_ea:
            ea = last_ea
        ed = eb - ea
    else:
        ed = eb
        ea = 0.0
    if d >= fs[F_NEXT_REC_D] or el >= fs[F_NEXT_REC_T]:
        k = st[S_REC_N]
        rec_t[k] = el
        rec_d[k] = d
        rec_ed[k] = ed
        rec_ea[k] = ea
        st[S_REC_N] = k + 1
        fs[F_NEXT_REC_D] = d + pf[P_REC_STEP]
        fs[F_NEXT_REC_T] = el + pf[P_REC_EVERY]
    if not st[S_HAS_LOOKUP]:
        return
    meas = eb * INV_J_PER_KWH
    x = d * fs[F_INV_STEP]
    if x <= 0.0:
        psi_d = 0.0
        aux_ref_d = 0.0
        t_ref_d = 0.0
    else:
        i = int(x)
        if i >= st[S_LAST_I]:
            psi_d = fs[F_PSI_TOT]
            aux_ref_d = fs[F_AUX_TOT]
            t_ref_d = fs[F_TIME_TOT]
        else:
            f = x - i
            p0 = psi_tab[i]
            psi_d = p0 + f * (psi_tab[i + 1] - p0)
            p0 = aux_at_tab[i]
            aux_ref_d = p0 + f * (aux_at_tab[i + 1] - p0)
            p0 = time_tab[i]
            t_ref_d = p0 + f * (time_tab[i + 1] - p0)
    x = el * fs[F_INV_AUX_STEP]
    i = int(x)
    if i >= st[S_AUX_LAST_I]:
        psi_a = _aux_energy(fs, aux_tab, el)
    else:
        p0 = aux_tab[i]
        psi_a = p0 + (x - i) * (aux_tab[i + 1] - p0)
    if drivetrain:
        y_drive = ed * INV_J_PER_KWH
        y_aux = ea * INV_J_PER_KWH
    elif pi[PI_BATTERY_SPLIT] and fs[F_AUX_TOT] > 0.0:
        if standing:
            fs[F_STAND_REF_KWH] += psi_a - fs[F_PREV_PSI_A_KWH]
        fs[F_PREV_PSI_A_KWH] = psi_a
        y_aux = ea * INV_J_PER_KWH
        y_drive = meas - y_aux
    else:
        y_aux = psi_a
        y_drive = meas - psi_a
    dt = fs[F_DT]
    scale = dt * pf[P_INV_DT]
    if scale > MAX_DT_SCALE:
        scale = MAX_DT_SCALE
    elif scale <= 0.0:
        scale = 1.0
    kind = pi[PI_EST_KIND]
    m = fs[F_MASS]
    if d >= pf[P_MASS_AFTER] and (drivetrain or psi_d > fs[F_PSI_SEEN]):
        m, mp = _estimator_step(
            kind, pf[P_D1], pf[P_D2], pf[P_D3], pi[PI_D_NORMALISED] != 0,
            m, fs[F_MASS_P], psi_d, y_drive, scale,
        )  # fmt: skip
        fs[F_MASS_P] = mp
        fs[F_MASS] = m
        if psi_d > fs[F_PSI_SEEN]:
            fs[F_PSI_SEEN] = psi_d
    n = fs[F_GAIN]
    if drivetrain:
        if psi_a > 0.0:
            n, gp = _estimator_step(
                kind, pf[P_A1], pf[P_A2], pf[P_A3], pi[PI_A_NORMALISED] != 0,
                n, fs[F_GAIN_P], psi_a, y_aux, scale,
            )  # fmt: skip
            fs[F_GAIN_P] = gp
            fs[F_GAIN] = n
    elif standing and fs[F_STAND_REF_KWH] > 0.0:
        n, gp = _estimator_step(
            kind, pf[P_A1], pf[P_A2], pf[P_A3], pi[PI_A_NORMALISED] != 0,
            n, fs[F_GAIN_P], fs[F_STAND_REF_KWH], fs[F_STAND_E_J] * INV_J_PER_KWH, scale,
        )  # fmt: skip
        fs[F_GAIN_P] = gp
        fs[F_GAIN] = n
    est_drive = m * psi_d
    est_aux = n * psi_a
    est = est_drive + est_aux
    aux_tot = fs[F_AUX_TOT]
    psi_tot = fs[F_PSI_TOT]
    source_kwh = m * psi_tot + n * aux_tot
    progress = d * fs[F_INV_LEN]
    p0 = fs[F_PACE0]
    pace = el / t_ref_d if t_ref_d > 60.0 else p0
    if pace > 2.0:
        pace = 2.0
    elif pace < 0.5:
        pace = 0.5
    if progress < 1.0:
        pace = p0 + (pace - p0) * progress
    # the remainder's corrections: half-share weight times the evidence ramp (issue 8)
    m_rem = m
    h = pf[P_MASS_HALF] if drivetrain else pf[P_BATTERY_HALF]
    ramp_to = pf[P_MASS_RAMP_TO] if drivetrain else 0.0
    if psi_tot > 0.0 and (h > 0.0 or ramp_to > 0.0):
        share = fs[F_PSI_SEEN] / psi_tot
        w = 1.0
        if h > 0.0:
            x = share * share
            w = x / (x + h * h)
        if ramp_to > 0.0 and share < ramp_to:
            a = pf[P_MASS_RAMP_FROM]
            w = 0.0 if share <= a else w * (share - a) / (ramp_to - a)
        m0 = fs[F_MASS0]
        m_rem = m0 + w * (m - m0)
    n_rem = n
    # battery only: evidence = the reference aux seen at standstills, battery-only bound
    h = pf[P_AUX_HALF] if drivetrain else pf[P_BATTERY_HALF]
    ramp_to = pf[P_AUX_RAMP_TO] if drivetrain else 0.0
    if aux_tot > 0.0 and (h > 0.0 or ramp_to > 0.0):
        share = (psi_a if drivetrain else fs[F_STAND_REF_KWH]) / aux_tot
        w = 1.0
        if h > 0.0:
            x = share * share
            w = x / (x + h * h)
        if ramp_to > 0.0 and share < ramp_to:
            a = pf[P_AUX_RAMP_FROM]
            w = 0.0 if share <= a else w * (share - a) / (ramp_to - a)
        n0 = fs[F_GAIN0]
        n_rem = n0 + w * (n - n0)
    remainder_kwh = meas + m_rem * (psi_tot - psi_d) + n_rem * pace * (aux_tot - aux_ref_d)
    projected = remainder_kwh if pi[PI_REMAINDER] else source_kwh
    fs[F_LAST_PROJ] = projected
    # the 90 % interval (issue 12 point 6): engine/interval.projection_interval, inlined
    last = INT_POINTS - 1
    x = progress * last
    if not x > 0.0:
        q_lo = fs[F_INT_LO]
        q_hi = fs[F_INT_HI]
    else:
        i = int(x)
        if i >= last:
            q_lo = fs[F_INT_LO + last]
            q_hi = fs[F_INT_HI + last]
        else:
            f = x - i
            p0 = fs[F_INT_LO + i]
            q_lo = p0 + f * (fs[F_INT_LO + i + 1] - p0)
            p0 = fs[F_INT_HI + i]
            q_hi = p0 + f * (fs[F_INT_HI + i + 1] - p0)
    # the projection at each table point the trip reached (learning the interval)
    k = int(fs[F_INT_NEXT])
    if k <= last and x >= k:
        while k <= last and x >= k:
            fs[F_INT_PTS + k] = projected
            k += 1
        fs[F_INT_NEXT] = k
    widen = 0.0
    z = pf[P_INT_Z]
    if z > 0.0:
        rest_d = psi_tot - psi_d
        rest_a = pace * (aux_tot - aux_ref_d) if drivetrain else 0.0
        var = rest_d * rest_d * fs[F_MASS_P] + rest_a * rest_a * (
            fs[F_GAIN_P] if drivetrain else 0.0
        )
        widen = z * math.sqrt(var) if var > 0.0 else 0.0
    nrm = fs[F_NORM]
    kwh_per_pct = 0.01 * (nrm if nrm >= 0.0 else -nrm)
    low_kwh = projected + kwh_per_pct * q_lo - widen
    high_kwh = projected + kwh_per_pct * q_hi + widen
    err = (est - meas) / meas * 100.0 if meas > 1e-6 else 0.0
    a = err if err >= 0.0 else -err
    # the reliability's error (issue 8): vehicle.reliability_error_pct, denominator
    # max(|energy so far|, floor share * |normative|), bridged energy counted as error
    bridged_j = fs[F_BR_J]
    normative = fs[F_NORM]
    den = meas if meas >= 0.0 else -meas
    floor_kwh = pf[P_REL_FLOOR] * (normative if normative >= 0.0 else -normative)
    if den < floor_kwh:
        den = floor_kwh
    if den > 1e-6:
        a_rel = (abs(est - meas) + bridged_j * INV_J_PER_KWH) / den * 100.0
    else:
        a_rel = 0.0
    rel = reliability(a_rel)
    mask = check_bits(
        st[S_CHECKS], projected, est, meas, m, n, st[S_POWER_OK] != 0, n_s, dt, fs[F_TYP_DT],
        st[S_REPAIRED] != 0, pi[PI_CHECK_AFTER], a, pf[P_LIMIT_PCT], pf[P_LIMIT_FRAC],
        est_drive, y_drive, est_aux, y_aux, rel, pf[P_REL_LIMIT],
    )  # fmt: skip
    j = out0 + st[S_OUT_N]
    st[S_OUT_N] += 1
    out[0, j] = fs[F_TIME]
    out[1, j] = d
    out[2, j] = progress
    out[3, j] = normative
    out[4, j] = projected
    out[5, j] = meas
    out[6, j] = est
    out[7, j] = rel
    out[8, j] = m
    out[9, j] = n
    out[10, j] = err
    out[11, j] = (projected - normative) / normative * 100.0
    out[12, j] = remainder_kwh
    out[13, j] = source_kwh
    out[14, j] = y_drive
    out[15, j] = y_aux
    out[16, j] = bridged_j * INV_J_PER_KWH
    out[17, j] = low_kwh
    out[18, j] = high_kwh
    outi[OI_CHECKS, j] = mask
    outi[OI_TRIPNO, j] = st[S_TRIPNO]
    outi[OI_ROW, j] = row


@_jit
def _schedule(fs, st, cand, unknown, cur, hits, code):  # type: ignore[no-untyped-def]
    """VehicleEngine._schedule + TripDetector.set_routes (only while idle)."""
    st[S_SCHED] = code
    if unknown[code]:
        st[S_UNKNOWN] += 1
    if st[S_DSTATE] == IDLE:
        n = 0
        for j in range(cur.shape[0]):
            cur[j] = cand[code, j]
            n += cur[j]
        st[S_NCAND] = n
        hits[:] = 0


@_jit
def run(  # type: ignore[no-untyped-def]
    fs, st, pf, pi, rt, same_start, cand, unknown, cur, hits, dts,
    t, lat, lon, hdg, spd, odo, vb, ib, vd, idr, rcode, rows, i1,
    psi_tab, aux_at_tab, time_tab, aux_tab, rec_t, rec_d, rec_ed, rec_ea, out, outi, out0,
):  # fmt: skip
    """Run one vehicle's samples from ``st[S_NEXT]`` up to ``i1``; see the module docstring.

    Returns RET_DONE, RET_START, RET_END or RET_GROW; ``st[S_NEXT]`` is where to resume.
    """
    i = st[S_NEXT]
    cap = rec_t.shape[0]
    if st[S_PENDING]:
        # resume at a trip start: Python has filled in the profile (VehicleEngine._start_trip)
        st[S_PENDING] = 0
        _reanchor(fs, st, pf, rt, F_ANCHOR, rec_t, rec_d, rec_ed, rec_ea)
        for k in range(5):
            fs[F_ANCHOR + k] = math.nan
        fs[F_LAST_PROJ] = math.nan
        st[S_TRIP] = 1
        _estimate(
            fs, st, pf, pi, psi_tab, aux_at_tab, time_tab, aux_tab, rec_t, rec_d, rec_ed,
            rec_ea, out, outi, out0, rows[i],
        )  # fmt: skip
        i += 1
    while i < i1:
        if st[S_REC_N] + 3 > cap:
            st[S_NEXT] = i
            return RET_GROW
        if not _push(
            fs, st, pf, pi, dts, t[i], lat[i], lon[i], hdg[i], spd[i], odo[i], vb[i], ib[i],
            vd[i], idr[i],
        ):  # fmt: skip
            i += 1
            continue
        code = rcode[i]
        if code != st[S_SCHED]:
            _schedule(fs, st, cand, unknown, cur, hits, code)
        if st[S_TRIP] and fs[F_GAP_S] > 0.0:
            if _bridge_gap(fs, st, pf, pi, psi_tab, aux_tab):
                st[S_EV_I] = i
                st[S_NEXT] = i + 1
                return RET_END
        event = _detect(fs, st, pf, rt, same_start, cur, hits)
        if event != EV_NONE:
            if event == ARM or event == ANCHOR:
                _snapshot(fs, F_ANCHOR)
            elif event == DISARM:
                for k in range(5):
                    fs[F_ANCHOR + k] = math.nan
            elif event == DEPART:
                if st[S_DSTATE] != IDLE and math.isnan(fs[F_ANCHOR]):
                    _snapshot(fs, F_ANCHOR)
                # VehicleEngine._start_trip reads the shared profile cache: back to Python
                st[S_PENDING] = 1
                st[S_EV_I] = i
                st[S_NEXT] = i
                return RET_START
            elif event == RESTART:
                if st[S_TRIP]:
                    _snapshot(fs, F_END)  # scratch: the snapshot to re-anchor at
                    _reanchor(fs, st, pf, rt, F_END, rec_t, rec_d, rec_ed, rec_ea)
                    st[S_FLAGS] |= FL_RESTARTED
            elif event == END_HERE or event == END_BEFORE or event == ABANDON:
                if st[S_TRIP]:
                    if event == END_HERE:
                        _snapshot(fs, F_END)
                        _end_trip(fs, st, F_END, STATUS_COMPLETE)
                    elif event == END_BEFORE:
                        _end_trip(fs, st, F_PREV, STATUS_COMPLETE)
                    else:
                        st[S_FLAGS] |= FL_LEFT_ROUTE
                        if st[S_ABANDON_TOO_LONG]:
                            st[S_FLAGS] |= FL_TOO_LONG
                        _snapshot(fs, F_END)
                        _end_trip(fs, st, F_END, STATUS_ABANDONED)
                    _snapshot(fs, F_PREV)
                    st[S_EV_I] = i
                    st[S_NEXT] = i + 1
                    return RET_END
            _snapshot(fs, F_PREV)
            i += 1
            continue
        if not st[S_TRIP]:
            i += 1
            continue
        if st[S_DSTATE] == ARRIVING:
            _snapshot(fs, F_PREV)
        _estimate(
            fs, st, pf, pi, psi_tab, aux_at_tab, time_tab, aux_tab, rec_t, rec_d, rec_ed,
            rec_ea, out, outi, out0, rows[i],
        )  # fmt: skip
        i += 1
    st[S_NEXT] = i
    return RET_DONE


def new_state(
    n_routes: int, has_drivetrain: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fresh per-vehicle state: (fs, st, cur, hits, dts), as a new SampleCleaner,
    TripDetector and VehicleEngine have it."""
    fs = np.full(F_SIZE, math.nan)
    st = np.zeros(S_SIZE, dtype=np.int64)
    fs[F_SPEED] = 0.0
    fs[F_DIST] = 0.0
    fs[F_EBAT] = 0.0
    if has_drivetrain:
        fs[F_EDRV] = 0.0
        fs[F_EAUX] = 0.0
    fs[F_DT] = 0.0
    fs[F_GAP_S] = 0.0
    fs[F_GAP_D] = 0.0
    fs[F_D_POW] = 0.0
    fs[F_GAP_BAT] = 0.0
    fs[F_GAP_DRV] = 0.0
    fs[F_MAX_D] = math.inf
    fs[F_MAX_T] = math.inf
    st[S_ROUTE] = -1
    st[S_SCHED] = -1
    cur = np.ones(n_routes, dtype=np.int64)
    st[S_NCAND] = n_routes
    hits = np.zeros(n_routes, dtype=np.int64)
    dts = np.zeros(RATE_WINDOW, dtype=np.float64)
    return fs, st, cur, hits, dts


#: The loop the batch path runs: ``_ckernel.run`` (C), or :func:`run` without the extension.
kernel_run: Callable[..., int]
try:
    from busenergy.engine.batch._ckernel import run as _c_run
except ImportError:  # built without a C compiler (BUSENERGY_PURE_PYTHON=1): the reference
    kernel_run = run
    COMPILED = False
else:
    kernel_run = _c_run
    COMPILED = True

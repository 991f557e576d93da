"""Telemetry faults on request: all off by default.

Faults act on the *telemetry* columns of one bus day (a dict of column arrays) after the
sensors; the ground truth is computed before them. The diversion is a scenario (the bus
leaves the route), so it is planned in the service day; it is configured here too.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from busenergy.errors import SimulationError

Columns = dict[str, npt.NDArray[Any]]
DRIVE_COLUMNS = ("drive_voltage", "drive_current")


@dataclass(frozen=True)
class FaultConfig:
    """Which faults to inject, per bus day.

    Attributes
    ----------
    hz20_stretches : int
        Stretches logged at 20 Hz (rows interpolated between the 10 Hz ones) [1].
    hz20_duration_s : float
        Length of each 20 Hz stretch [s].
    duplicate_fraction : float
        Share of rows written twice [1].
    time_gaps : int
        Gaps with missing samples [1].
    time_gap_s : float
        Length of each gap [s].
    nan_current_runs : int
        Runs of NaN battery current [1].
    nan_current_s : float
        Length of each NaN run [s].
    drop_drive_columns : bool
        Leave drive_voltage / drive_current out of the output altogether.
    diverted_trips : int
        Trips per bus day that leave the route and never reach the stop zone [1].
    detour_trips : int
        (issue 12 point 8) Trips per bus day that leave the route on a detour and come back
        to it (:func:`busenergy.sim.service.detour_geometry`) [1].
    blank_route_ids : bool
        (issue 12 point 8) Leave the ``route_id`` column empty on every row.
    wrong_route_ids : bool
        (issue 12 point 8) Every row names another route of the fleet than the one driven
        (the next in the fleet's order); ignored with ``blank_route_ids``.
    bellow_drift_kpa_per_day : float
        (issue 12 point 2) From day ``bellow_fault_day`` on, the rear bellow sensor reads
        high by this much per day since that day's first sample (a drifting sensor) [kPa/d].
    bellow_stuck : bool
        (issue 12 point 2) From day ``bellow_fault_day`` on, the rear bellow sensor holds
        the value of each day's first sample (a stuck sensor).
    bellow_dead : bool
        (issue 12 point 2) From day ``bellow_fault_day`` on, the rear bellow sensor sends
        nothing (NaN).
    bellow_fault_day : int
        (issue 12 point 2) First day (0-based) of the bellow faults [1]. Of several
        bellow faults the first of dead, stuck, drift is the one simulated.
    """

    hz20_stretches: int = 0
    hz20_duration_s: float = 60.0
    duplicate_fraction: float = 0.0
    time_gaps: int = 0
    time_gap_s: float = 30.0
    nan_current_runs: int = 0
    nan_current_s: float = 5.0
    drop_drive_columns: bool = False
    diverted_trips: int = 0
    detour_trips: int = 0
    blank_route_ids: bool = False
    wrong_route_ids: bool = False
    bellow_drift_kpa_per_day: float = 0.0
    bellow_stuck: bool = False
    bellow_dead: bool = False
    bellow_fault_day: int = 0

    def __post_init__(self) -> None:
        for name in (
            "hz20_stretches",
            "time_gaps",
            "nan_current_runs",
            "diverted_trips",
            "detour_trips",
            "bellow_fault_day",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 1000):
                raise SimulationError(f"FaultConfig: {name} must be an int in 0..1000, got {v!r}")
        for name in ("hz20_duration_s", "time_gap_s", "nan_current_s"):
            if not (0 < getattr(self, name) <= 3600):
                raise SimulationError(f"FaultConfig: {name} must be in (0, 3600] s")
        if not (-1000.0 <= self.bellow_drift_kpa_per_day <= 1000.0):
            raise SimulationError("FaultConfig: bellow_drift_kpa_per_day must be in -1000..1000")
        for name in (
            "blank_route_ids",
            "wrong_route_ids",
            "drop_drive_columns",
            "bellow_stuck",
            "bellow_dead",
        ):
            if not isinstance(getattr(self, name), bool):
                raise SimulationError(f"FaultConfig: {name} must be true or false")
        if not (0.0 <= self.duplicate_fraction <= 0.5):
            raise SimulationError("FaultConfig: duplicate_fraction must be in [0, 0.5]")

    @property
    def any(self) -> bool:
        """True when any fault is on."""
        return self != FaultConfig()

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FaultConfig:
        """Inverse of :meth:`to_dict`."""
        return cls(**data)


def _runs(n: int, k: int, length: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    if n <= length + 2:
        return []
    starts = np.sort(rng.integers(1, n - length - 1, size=k))
    return [(int(s), int(s) + length) for s in starts]


def bellow_fault_kind(faults: FaultConfig, day: int) -> str:
    """(issue 12 point 2) ``drift``, ``stuck``, ``dead`` or ``""`` for a bus day."""
    if day < faults.bellow_fault_day:
        return ""
    if faults.bellow_dead:
        return "dead"
    if faults.bellow_stuck:
        return "stuck"
    if faults.bellow_drift_kpa_per_day != 0.0:
        return "drift"
    return ""


def bellow_offset_kpa(faults: FaultConfig, day: int, t_s: npt.ArrayLike) -> npt.NDArray[Any]:
    """(issue 12 point 2) The drifting rear sensor's offset per sample of a bus day [kPa]."""
    t = np.asarray(t_s, dtype=float)
    if bellow_fault_kind(faults, day) != "drift" or not len(t):
        return np.zeros(t.shape)
    days = (day - faults.bellow_fault_day) + (t - t[0]) / 86400.0
    return np.asarray(faults.bellow_drift_kpa_per_day * days, dtype=float)


def apply_faults(
    cols: Columns, faults: FaultConfig, dt_s: float, rng: np.random.Generator, day: int = 0
) -> Columns:
    """Apply the row and column faults of ``faults`` to one bus day's columns (``day``: its
    index, for the bellow faults that start on a day).

    ``cols`` must hold ``time`` and the power-consistent pairs; interpolated 20 Hz rows keep
    V * I == P by interpolating P and V and dividing.
    """
    out = {k: np.asarray(v) for k, v in cols.items()}
    n = len(out["time"])
    # (issue 12 point 2) the rear bellow sensor (no randomness drawn: the other faults stay)
    kind = bellow_fault_kind(faults, day)
    if kind and "bellow_rear" in out:
        rear = out["bellow_rear"].astype(float)
        if kind == "drift":
            rear = rear + bellow_offset_kpa(faults, day, out["time"])
        elif kind == "stuck":
            rear = np.full_like(rear, rear[0])
        else:
            rear = np.full_like(rear, np.nan)
        out["bellow_rear"] = rear
    # NaN battery current runs
    for a, b in _runs(n, faults.nan_current_runs, int(round(faults.nan_current_s / dt_s)), rng):
        cur = out["battery_current"].astype(float)
        cur[a:b] = np.nan
        out["battery_current"] = cur
    # 20 Hz stretches: a mid-point row after each row of the stretch
    if faults.hz20_stretches:
        length = int(round(faults.hz20_duration_s / dt_s))
        extra_idx: list[npt.NDArray[np.int64]] = []
        for a, b in _runs(n, faults.hz20_stretches, length, rng):
            extra_idx.append(np.arange(a, min(b, n - 1)))
        idx = np.unique(np.concatenate(extra_idx)) if extra_idx else np.zeros(0, np.int64)
        if len(idx):
            mid: Columns = {}
            for k, v in out.items():
                if v.dtype.kind == "f":
                    mid[k] = 0.5 * (v[idx] + v[idx + 1])
                else:
                    mid[k] = v[idx]
            for vk, ik in (
                ("battery_voltage", "battery_current"),
                ("drive_voltage", "drive_current"),
            ):
                if vk in out:
                    p = 0.5 * (out[vk][idx] * out[ik][idx] + out[vk][idx + 1] * out[ik][idx + 1])
                    mid[ik] = p / mid[vk]
            for k in ("heading",):  # circular mean of neighbours
                if k in out:
                    r = np.deg2rad(out[k])
                    mid[k] = np.mod(
                        np.rad2deg(
                            np.arctan2(
                                np.sin(r[idx]) + np.sin(r[idx + 1]),
                                np.cos(r[idx]) + np.cos(r[idx + 1]),
                            )
                        ),
                        360,
                    )
            order = np.argsort(np.concatenate((np.arange(n) * 2.0, idx * 2.0 + 1.0)), kind="stable")
            out = {k: np.concatenate((v, mid[k]))[order] for k, v in out.items()}
            n = len(out["time"])
    # duplicated rows
    if faults.duplicate_fraction > 0:
        dup = rng.random(n) < faults.duplicate_fraction
        reps = np.where(dup, 2, 1)
        out = {k: np.repeat(v, reps) for k, v in out.items()}
        n = len(out["time"])
    # time gaps
    if faults.time_gaps:
        keep = np.ones(n, bool)
        length = int(round(faults.time_gap_s / dt_s))
        for a, b in _runs(n, faults.time_gaps, length, rng):
            keep[a:b] = False
        out = {k: v[keep] for k, v in out.items()}
    if faults.drop_drive_columns:
        for k in DRIVE_COLUMNS:
            out.pop(k, None)
    return out

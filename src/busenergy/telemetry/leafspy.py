"""LeafSpy exports (a Nissan Leaf's CAN log app) as contract telemetry.

:func:`read_telemetry` recognises a LeafSpy CSV by its header (:func:`is_leafspy`) and
converts it with :func:`leafspy_columns`; :func:`convert_leafspy` writes a contract CSV.
What each contract column comes from, as checked on the public example log
(``tests/data/leafspy/``, ericthobbs/TripViewer ``examples/Log.csv``, MIT):

- ``time``: ``epoch time``, UNIX seconds as they are [s].
- ``vehicle_id``: ``VIN`` (``leafspy`` when absent).
- ``lat``, ``lon``: ``Lat``, ``Long``, "degrees minutes" text: ``34 11.28809`` is
  34 + 11.28809 / 60; the sign is the degrees' [deg].
- ``heading``: LeafSpy has none; course over ground from the fixes before and after,
  empty when they are less than 5 m apart (standing: no course) [deg].
- ``speed``: ``Speed`` in mph x 0.44704 [m/s]. Checked: the GPS displacement per
  interval is 0.97 of it taken as mph (it would be 0.63 of it taken as km/h).
- ``distance``: left out: ``Odo(km)`` counts whole miles (steps of 1.609 km), too coarse;
  speed is integrated instead.
- ``battery_voltage``, ``battery_current``: ``Pack Volts``, ``Pack Amps`` as they are;
  ``Pack Amps`` > 0 discharges, the contract's sign. Checked: the drive's integral of
  V * I is +20.1 kWh while ``Gids`` fall 412 -> 163 (249 x about 80 Wh) and SOC
  87.0 -> 34.4 %.
- ``ambient_temperature``: ``Ambient`` in degF -> degC.
- ``soc``: ``SOC`` in units of 0.0001 % -> %.

LeafSpy has no traction-inverter voltage and current (``Motor Pwr(w)`` is never negative:
no regeneration), so the engine runs on battery power alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import pandas as pd

FloatArray = npt.NDArray[np.float64]

#: Header names that together mark a LeafSpy export.
LEAFSPY_MARKERS: tuple[str, ...] = ("Date/Time", "Lat", "Long", "Pack Volts", "Pack Amps")
#: LeafSpy columns read.
LEAFSPY_COLUMNS: tuple[str, ...] = (
    "Lat",
    "Long",
    "Speed",
    "SOC",
    "Pack Volts",
    "Pack Amps",
    "VIN",
    "Ambient",
    "epoch time",
)
MPH_TO_M_S = 0.44704
#: Below this displacement between fixes the course over ground is unknown [m].
COURSE_MIN_M = 5.0
_EARTH_RADIUS_M = 6_371_000.0


def is_leafspy(names: Sequence[str]) -> bool:
    """Whether a CSV header is a LeafSpy export's."""
    present = {n.strip() for n in names}
    return all(m in present for m in LEAFSPY_MARKERS) and "time" not in present


def degrees_minutes(values: Any) -> FloatArray:
    """LeafSpy's "degrees minutes" text (``-117 25.75793``) as decimal degrees [deg].

    Cells that are not two numbers become NaN.
    """
    import pandas as pd

    text = pd.Series(values, dtype=object).fillna("").astype(str).str.strip()
    parts = text.str.split(r"\s+", n=1, expand=True, regex=True)
    if parts.shape[1] < 2:
        return np.full(len(text), np.nan)
    deg = pd.to_numeric(parts[0], errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
    minutes = pd.to_numeric(parts[1], errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
    negative = text.str.startswith("-").to_numpy()
    out = np.abs(deg) + minutes / 60.0
    out[negative] = -out[negative]
    out[(minutes < 0) | (minutes >= 60)] = np.nan
    return np.asarray(out, dtype=np.float64)


def course_over_ground(lat_deg: FloatArray, lon_deg: FloatArray) -> FloatArray:
    """Heading from the fixes before and after each sample [deg]; NaN while standing.

    Clockwise from north, 0..360; for sample i the bearing from fix i-1 to fix i+1 (the
    ends use their one neighbour), NaN when those fixes are closer than
    :data:`COURSE_MIN_M` or missing.
    """
    n = len(lat_deg)
    out = np.full(n, np.nan)
    if n < 2:
        return out
    a = np.concatenate(([0], np.arange(n - 1)))
    b = np.concatenate((np.arange(1, n), [n - 1]))
    lat0, lat1 = np.deg2rad(lat_deg[a]), np.deg2rad(lat_deg[b])
    dlon = np.deg2rad(lon_deg[b] - lon_deg[a])
    north = (lat1 - lat0) * _EARTH_RADIUS_M
    east = dlon * np.cos(0.5 * (lat0 + lat1)) * _EARTH_RADIUS_M
    moved = np.hypot(north, east) >= COURSE_MIN_M
    with np.errstate(invalid="ignore"):
        bearing = np.mod(np.rad2deg(np.arctan2(east, north)), 360.0)
    out[moved] = bearing[moved]
    return out


def leafspy_columns(table: pd.DataFrame) -> dict[str, Any]:
    """Contract columns from a LeafSpy frame (all cells as read, any dtype).

    Returns a dict of column name -> array (text columns as object arrays).
    """
    import pandas as pd


    def num(name: str) -> FloatArray:
        if name not in table:
            return np.full(len(table), np.nan)
        return np.asarray(
            pd.to_numeric(table[name], errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
        )

    lat = degrees_minutes(table["Lat"])
    lon = degrees_minutes(table["Long"])
    vin = (
        table["VIN"].fillna("").astype(str).str.strip().to_numpy(dtype=object)
        if "VIN" in table
        else np.full(len(table), "", dtype=object)
    )
    vin[vin == ""] = "leafspy"
    return {
        "time": num("epoch time"),
        "vehicle_id": vin,
        "lat": lat,
        "lon": lon,
        "heading": course_over_ground(lat, lon),
        "speed": num("Speed") * MPH_TO_M_S,
        "battery_voltage": num("Pack Volts"),
        "battery_current": num("Pack Amps"),
        "ambient_temperature": (num("Ambient") - 32.0) * (5.0 / 9.0),
        "soc": num("SOC") / 1e4,
    }


def read_leafspy(path: str | Path) -> dict[str, Any]:
    """Contract columns of a LeafSpy CSV file (see the module docstring)."""
    import pandas as pd

    table = pd.read_csv(
        path,
        usecols=lambda c: c.strip() in LEAFSPY_COLUMNS,
        dtype=str,
        keep_default_na=False,
        skipinitialspace=True,
    )
    table.columns = [c.strip() for c in table.columns]
    return leafspy_columns(table)


def convert_leafspy(path: str | Path, out: str | Path) -> int:
    """Write a LeafSpy CSV as a contract telemetry CSV; returns the number of rows."""
    import pandas as pd

    cols = read_leafspy(path)
    frame = pd.DataFrame(cols)
    frame.to_csv(out, index=False)
    return len(frame)

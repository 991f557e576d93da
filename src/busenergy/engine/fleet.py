"""The fleet: one :class:`VehicleEngine` per vehicle on one store, as replay and the service run it.

:class:`Fleet` holds the engines, one shared :class:`RouteProfiles` cache and one
:class:`Learner` on the store. Replay (:mod:`busenergy.engine.replay`) drives it from a
telemetry table, the live service (:mod:`busenergy.service`) from arriving batches, the
on-board agent from the bus's own samples. This module imports no pandas (the on-board
unit's memory: SYSTEM.md GR-9); a table is only iterated.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from busenergy.engine.learning import fleet_learning
from busenergy.engine.settings import EngineSettings
from busenergy.engine.vehicle import VehicleEngine
from busenergy.profiles import TripRecord
from busenergy.records import Prediction, ProfileStore, TripSummary
from busenergy.routes.config import RouteSet
from busenergy.telemetry.cleaning import CleaningCounters

if TYPE_CHECKING:
    from busenergy.telemetry.readers import TelemetryTable


#: The telemetry columns the engine reads, in the order of VehicleEngine.step.
STEP_COLUMNS = (
    "time",
    "lat",
    "lon",
    "heading",
    "speed",
    "distance",
    "battery_voltage",
    "battery_current",
    "drive_voltage",
    "drive_current",
)

#: The optional column of the trip's context at departure (issue 12) [degC].
AMBIENT_COLUMN = "ambient_temperature"
#: The optional bellow pressure columns (issue 12 point 2), in the order of
#: VehicleEngine.step [kPa].
BELLOW_COLUMNS = ("bellow_front", "bellow_rear", "bellow_middle")


class Fleet:
    """Engines of all vehicles on one store: the unit the replay and the service drive.

    Parameters
    ----------
    routes : RouteSet
        Known routes.
    store : ProfileStore or None
        Profiles and trips; None for record-only runs.
    settings : EngineSettings
        Validated engine settings.
    has_drivetrain : bool
        Whether the telemetry carries drive-train columns.
    on_record : callable or None
        Called with each completed trip's record (profile building).
    """

    def __init__(
        self,
        routes: RouteSet,
        store: ProfileStore | None,
        settings: EngineSettings,
        has_drivetrain: bool = True,
        on_record: Callable[[TripRecord, TripSummary], None] | None = None,
    ) -> None:
        self.routes = routes
        self.settings = settings
        self.has_drivetrain = has_drivetrain
        self.on_record = on_record
        self.profiles, self.learner = fleet_learning(store, settings)
        self.engines: dict[str, VehicleEngine] = {}

    def engine(self, vehicle_id: str, has_drivetrain: bool | None = None) -> VehicleEngine:
        """The engine of a vehicle, created on its first sample.

        ``has_drivetrain`` overrides the fleet's setting for a new vehicle (the live
        service learns it from each vehicle's own first batch).
        """
        eng = self.engines.get(vehicle_id)
        if eng is None:
            eng = VehicleEngine(
                vehicle_id,
                self.routes,
                self.profiles,
                self.learner,
                self.settings,
                self.has_drivetrain if has_drivetrain is None else has_drivetrain,
                self.on_record,
            )
            self.engines[vehicle_id] = eng
        return eng

    def feed(
        self,
        table: TelemetryTable,
        on_batch: Callable[[list[Prediction]], None] | None = None,
        progress: Callable[[int, int], None] | None = None,
        batch_samples: int = 100_000,
    ) -> None:
        """Every sample of ``table``, in time order, through its vehicle's engine.

        Predictions are handed to ``on_batch`` every ``batch_samples`` samples and
        at the end of the table; ``progress(done, total)`` is called as often, counting
        this table's samples. ``feed`` may be called many times with successive
        time-ordered chunks (each a time window over all vehicles); the stream then ends
        with one call of :meth:`finish`, which ``feed`` does not make.
        """
        batch: list[Prediction] = []
        total = len(table.frame)
        engines = self.engines
        done = 0
        if self.settings.bellow_mass and any(c in table.frame.columns for c in BELLOW_COLUMNS):
            # (issue 12 point 2) the bellow columns too: a loop of its own, so that the run
            # without them is the very same as before
            self._feed_bellows(table, on_batch, progress, batch_samples)
            return
        for vid, rid, t, lat, lon, hdg, v, odo, vb, ib, vd, idr, amb in iter_samples(
            table, ambient=True
        ):
            eng = engines.get(vid)
            if eng is None:
                eng = self.engine(vid)
            out = eng.step(t, lat, lon, hdg, v, odo, vb, ib, vd, idr, rid, amb)
            if out is not None and on_batch is not None:
                batch.append(out)
            done += 1
            if done % batch_samples == 0:
                if progress is not None:
                    progress(done, total)
                if batch and on_batch is not None:
                    on_batch(batch)
                    batch = []
        if batch and on_batch is not None:
            on_batch(batch)
        if progress is not None:
            progress(total, total)

    def _feed_bellows(
        self,
        table: TelemetryTable,
        on_batch: Callable[[list[Prediction]], None] | None,
        progress: Callable[[int, int], None] | None,
        batch_samples: int,
    ) -> None:
        """:meth:`feed` with the bellow pressures (issue 12 point 2)."""
        batch: list[Prediction] = []
        total = len(table.frame)
        engines = self.engines
        done = 0
        for row in iter_samples(table, ambient=True, bellows=True):
            vid, rid, t, lat, lon, hdg, v, odo, vb, ib, vd, idr, amb, bf, br, bm = row
            eng = engines.get(vid)
            if eng is None:
                eng = self.engine(vid)
            out = eng.step(t, lat, lon, hdg, v, odo, vb, ib, vd, idr, rid, amb, bf, br, bm)
            if out is not None and on_batch is not None:
                batch.append(out)
            done += 1
            if done % batch_samples == 0:
                if progress is not None:
                    progress(done, total)
                if batch and on_batch is not None:
                    on_batch(batch)
                    batch = []
        if batch and on_batch is not None:
            on_batch(batch)
        if progress is not None:
            progress(total, total)

    def drain_trips(self) -> list[TripSummary]:
        """Trips completed since the last call, over all vehicles."""
        out: list[TripSummary] = []
        for eng in self.engines.values():
            if eng.completed:
                out.extend(eng.completed)
                eng.completed.clear()
        out.sort(key=lambda s: s.end_time)
        return out

    def finish(self) -> None:
        """End of the stream for every vehicle (running trips are abandoned)."""
        for eng in self.engines.values():
            eng.finish()

    def counters(self) -> dict[str, int]:
        """Cleaning counters summed over vehicles, plus engine counters."""
        total = CleaningCounters()
        unknown = 0
        for eng in self.engines.values():
            total.add(eng.cleaner.counters)
            unknown += eng.unknown_route_samples
        out = total.to_dict()
        out["unknown_route_switches"] = unknown
        if self.learner is not None:
            out["profile_updates"] = self.learner.updates
            out["failed_profile_updates"] = self.learner.failed_updates
        return out


def iter_samples(
    table: TelemetryTable,
    chunk_rows: int = 200_000,
    ambient: bool = False,
    bellows: bool = False,
) -> Iterator[tuple[Any, ...]]:
    """Rows of the table as tuples (vehicle_id, route_id, *STEP_COLUMNS), in time order.

    Columns are turned into Python lists chunk by chunk, so the per-sample loop reads
    plain floats and memory stays bounded. With ``ambient`` each tuple ends with the
    ``ambient_temperature`` (NaN when the table has no such column) [degC]; with
    ``bellows`` (after it) the three :data:`BELLOW_COLUMNS` (NaN where absent) [kPa].
    """
    frame = table.frame
    n = len(frame)
    for start in range(0, n, chunk_rows):
        part = frame.iloc[start : start + chunk_rows]
        cols = [
            part["vehicle_id"].astype(str).tolist(),
            part["route_id"].fillna("").astype(str).tolist(),
        ]
        for name in STEP_COLUMNS:
            cols.append(part[name].to_numpy(dtype=np.float64, na_value=np.nan).tolist())
        if ambient:
            if AMBIENT_COLUMN in part.columns:
                cols.append(
                    part[AMBIENT_COLUMN].to_numpy(dtype=np.float64, na_value=np.nan).tolist()
                )
            else:
                cols.append([np.nan] * len(part))
        if bellows:
            for name in BELLOW_COLUMNS:
                if name in part.columns:
                    cols.append(part[name].to_numpy(dtype=np.float64, na_value=np.nan).tolist())
                else:
                    cols.append([np.nan] * len(part))
        yield from zip(*cols, strict=True)

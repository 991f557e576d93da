"""The fleet service of one worker of a group: its own vehicles, and the group's view.

:class:`ClusterService` is a :class:`~busenergy.service.core.FleetService` whose vehicles
come and go with the partitions the worker owns: a vehicle is *adopted* with an engine
restored from its checkpoint and *dropped* (never finished: its trip goes on at the next
owner) when its partition moves. The API's vehicle queries answer for the whole fleet:
the worker's own vehicles from memory, the others from the group's vehicles bucket
(:meth:`ClusterService.remote_update`, fed by the worker's watcher). Trips and profiles
are in the shared PostgreSQL store already.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from busenergy.engine import VehicleEngine
from busenergy.engine.learning import ActiveProfile, RouteProfiles
from busenergy.records import Prediction, Sample, TripSummary
from busenergy.service.core import FleetService, VehicleStatus, _Vehicle
from busenergy.service.ingest import Sequencer


def status_to_json(status: VehicleStatus, worker: str) -> dict[str, Any]:
    """A vehicle's status as stored in the vehicles bucket (samples and predictions as
    lists of their fields)."""
    return {
        "vehicle_id": status.vehicle_id,
        "route_id": status.route_id,
        "trip": status.trip,
        "state": status.state,
        "last_seen": status.last_seen,
        "sample": list(status.sample) if status.sample is not None else None,
        "prediction": list(status.prediction) if status.prediction is not None else None,
        "worker": worker,
    }


def status_from_json(obj: dict[str, Any], now: float, stale_after_s: float) -> VehicleStatus:
    """The inverse of :func:`status_to_json`, with ``stale`` as of ``now`` [s]."""
    sample = obj.get("sample")
    pred = obj.get("prediction")
    last_seen = float(obj["last_seen"])
    return VehicleStatus(
        vehicle_id=str(obj["vehicle_id"]),
        route_id=str(obj["route_id"]),
        trip=str(obj["trip"]),
        state=str(obj["state"]),
        last_seen=last_seen,
        stale=not now - last_seen <= stale_after_s,
        sample=Sample(*sample) if sample is not None else None,
        prediction=Prediction(*pred) if pred is not None else None,
    )


class SharedProfiles(RouteProfiles):
    """The per-route profile cache of a group worker: a profile update made here is told
    to the other workers (``on_update``), and theirs invalidate the cache here
    (:meth:`remote_invalidate`), so a trip starting anywhere after an update uses it.

    When such a message may have been lost, the worker forgets the whole cache
    (:meth:`forget_all`); a profile cached longer than ``max_age_s`` is read again.
    """

    def __init__(
        self,
        store: Any,
        use_updated: bool = True,
        max_age_s: float = math.inf,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(store, use_updated)
        self.on_update: Callable[[str], None] | None = None
        self.max_age_s = max_age_s
        self.clock = clock
        self._loaded_at: dict[str, float] = {}

    def active(self, route_id: str) -> ActiveProfile | None:
        """The route's profile for the next trip (read again when cached too long)."""
        now = self.clock()
        at = self._loaded_at.get(route_id)
        if at is None or now - at > self.max_age_s:
            RouteProfiles.invalidate(self, route_id)
            self._loaded_at[route_id] = now
        return super().active(route_id)

    def forget_all(self) -> None:
        """Forget every cached profile (an update message may have been missed)."""
        for route_id in list(self._loaded_at):
            RouteProfiles.invalidate(self, route_id)
        self._loaded_at.clear()

    def invalidate(self, route_id: str) -> None:
        """Forget the route's cached profile (it was updated here) and tell the group."""
        RouteProfiles.invalidate(self, route_id)
        self._loaded_at.pop(route_id, None)
        if self.on_update is not None:
            self.on_update(route_id)

    def remote_invalidate(self, route_id: str) -> None:
        """Another worker updated the route's profile."""
        RouteProfiles.invalidate(self, route_id)
        self._loaded_at.pop(route_id, None)


class ClusterService(FleetService):
    """A :class:`FleetService` for one worker of a group (see the module docstring).

    ``broken`` collects the vehicles whose processing met a store failure since the worker
    last looked: their engine state is not to be trusted (a trip may have ended unstored),
    so the worker restarts their partition from the checkpoints once the store is back.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.remote: dict[str, dict[str, Any]] = {}
        self.broken: set[str] = set()
        self.cluster_health: Callable[[], dict[str, Any]] | None = None
        fleet = self.fleet
        self.profiles = SharedProfiles(fleet.profiles.store, fleet.profiles.use_updated)
        fleet.profiles = self.profiles
        if fleet.learner is not None:
            fleet.learner.profiles = self.profiles

    # ------------------------------------------------------------------ ownership
    def adopt(
        self, engine: VehicleEngine, sequencer: Sequencer, last_seen: float = math.nan
    ) -> None:
        """Take over a vehicle with a restored engine and ingest state."""
        vid = engine.vehicle_id
        veh = _Vehicle(engine, sequencer)
        veh.last_seen = last_seen
        self._vehicles[vid] = veh
        self.fleet.engines[vid] = engine

    def drop(self, vehicle_id: str) -> None:
        """Forget a vehicle (its partition moved or is restarted); its trip is not ended."""
        self._vehicles.pop(vehicle_id, None)
        self.fleet.engines.pop(vehicle_id, None)
        self.broken.discard(vehicle_id)
        for key in [k for k in self._arrived if k[0] == vehicle_id]:
            del self._arrived[key]

    def owned(self, vehicle_id: str) -> _Vehicle | None:
        """The vehicle's state when this worker has it."""
        return self._vehicles.get(vehicle_id)

    def _process(self, veh: _Vehicle, batch: Any, now: float) -> None:
        errors = self._errors
        super()._process(veh, batch, now)
        if self._errors != errors:
            self.broken.add(veh.engine.vehicle_id)

    # ------------------------------------------------------------------ the group's view
    def remote_update(self, vehicle_id: str, obj: dict[str, Any] | None) -> None:
        """A vehicle's state as another worker published it (None: deleted)."""
        if obj is None:
            self.remote.pop(vehicle_id, None)
        else:
            self.remote[vehicle_id] = obj

    def vehicles(self) -> list[VehicleStatus]:
        """Every vehicle of the group: own ones from memory, the others from the bucket."""
        now = self.clock()
        own = {vid: self._status(vid, v, now) for vid, v in self._vehicles.items()}
        for vid, obj in self.remote.items():
            if vid not in own:
                own[vid] = status_from_json(obj, now, self.settings.stale_after_s)
        return [own[vid] for vid in sorted(own)]

    def vehicle(self, vehicle_id: str) -> VehicleStatus | None:
        """One vehicle's status (own or the group's), None when unknown."""
        v = self._vehicles.get(vehicle_id)
        if v is not None:
            return self._status(vehicle_id, v, self.clock())
        obj = self.remote.get(vehicle_id)
        if obj is None:
            return None
        return status_from_json(obj, self.clock(), self.settings.stale_after_s)

    def local_statuses(self) -> list[VehicleStatus]:
        """This worker's own vehicles."""
        now = self.clock()
        return [self._status(vid, v, now) for vid, v in sorted(self._vehicles.items())]

    def health(self) -> dict[str, Any]:
        """``/healthz``: the service's document plus ``cluster`` (the worker's leases,
        partitions, lag); ``status`` is ``degraded`` when the worker does not own its share."""
        out = super().health()
        if self.cluster_health is not None:
            cluster = self.cluster_health()
            out["cluster"] = cluster
            if out["status"] == "ok" and cluster.get("degraded"):
                out["status"] = "degraded"
        return out

    # ------------------------------------------------------------------ shutdown
    def stop(self) -> list[TripSummary]:
        """Stop taking telemetry; running trips are NOT ended: the next owner of each
        vehicle goes on from its checkpoint (drain the worker first)."""
        if self.stopped:
            return []
        self.stopped = True
        self.hub.close()
        return []

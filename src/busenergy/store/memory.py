"""A :class:`~busenergy.records.ProfileStore` in memory (tests, ``--store :memory:``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from busenergy.profiles.profile import RouteProfile
from busenergy.records import TripSummary, supersedes


@dataclass
class MemoryStore:
    """A :class:`ProfileStore` in memory (tests, and ``--store :memory:``)."""

    profiles: dict[tuple[str, str], RouteProfile] = field(default_factory=dict)
    trips: list[TripSummary] = field(default_factory=list)
    pending: dict[str, list[tuple[str, RouteProfile]]] = field(default_factory=dict)
    _counter: int = 0
    _seen: set[tuple[str, float]] = field(default_factory=set)
    _trip_of: dict[tuple[str, float], str] = field(default_factory=dict)
    #: (issue 12 point 6) route -> learned interval state (JSON text)
    interval_states: dict[str, str] = field(default_factory=dict)

    def load_interval_state(self, route_id: str) -> str | None:
        return self.interval_states.get(route_id)

    def save_interval_state(self, route_id: str, state: str) -> None:
        self.interval_states[route_id] = state

    #: (issue 12 point 2) vehicle -> bellow calibration (JSON text)
    bellow_states: dict[str, str] = field(default_factory=dict)

    def load_bellow_state(self, vehicle_id: str) -> str | None:
        return self.bellow_states.get(vehicle_id)

    def save_bellow_state(self, vehicle_id: str, state: str) -> None:
        self.bellow_states[vehicle_id] = state

    def load_profile(self, route_id: str, kind: str) -> RouteProfile | None:
        return self.profiles.get((route_id, kind))

    def save_profile(self, profile: RouteProfile) -> None:
        self.profiles[(profile.route_id, profile.kind)] = profile

    def new_trip_id(self, vehicle_id: str, route_id: str, start_time: float) -> str:
        self._counter += 1
        return f"{route_id}:{vehicle_id}:{self._counter}"

    def stored_trip_id(self, vehicle_id: str, start_time: float) -> str | None:
        """The id of the stored trip of this vehicle and departure time, or None."""
        return self._trip_of.get((vehicle_id, start_time))

    def stored_trip_estimates(
        self, vehicle_id: str, start_time: float
    ) -> tuple[float, float] | None:
        """(mass_kg, aux_gain) the stored trip of this vehicle and departure ended with."""
        for t in self.trips:
            if (t.vehicle_id, t.start_time) == (vehicle_id, start_time):
                return t.mass_kg, t.aux_gain
        return None

    def save_trip(self, summary: TripSummary, trip_profile: RouteProfile | None) -> bool:
        key = (summary.vehicle_id, summary.start_time)  # a trip is its vehicle and departure
        if key in self._seen:
            i = next(i for i, t in enumerate(self.trips) if (t.vehicle_id, t.start_time) == key)
            if not supersedes(summary, self.trips[i].status, self.trips[i].flags):
                return False
            del self.trips[i]
        self._seen.add(key)
        self._trip_of[key] = summary.trip
        self.trips.append(summary)
        if trip_profile is not None:
            self.pending.setdefault(summary.route_id, []).append((summary.trip, trip_profile))
        return True

    def pending_trip_profiles(self, route_id: str) -> list[tuple[str, RouteProfile]]:
        return list(self.pending.get(route_id, []))

    def pending_trip_ids(self, route_id: str) -> list[str]:
        return [trip for trip, _ in self.pending.get(route_id, [])]

    def save_updated_profile(self, profile: RouteProfile, consumed_trips: list[str]) -> None:
        self.profiles[(profile.route_id, "updated")] = profile
        left = [p for p in self.pending.get(profile.route_id, []) if p[0] not in consumed_trips]
        self.pending[profile.route_id] = left

    def consume_trip_profiles(self, route_id: str, consumed_trips: list[str]) -> None:
        left = [p for p in self.pending.get(route_id, []) if p[0] not in consumed_trips]
        self.pending[route_id] = left

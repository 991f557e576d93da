"""Profiles per route, shared by all vehicles, and learning from new trips (SYSTEM.md 8).

:class:`RouteProfiles` answers "which profile does a trip of route R use now": the updated
profile if it exists and is healthy, else the base, else a prior. It caches the lookup
tables per profile so a trip start costs no database round trip after the first.

:class:`Learner` stores each finished trip (summary + healthy trip profile, one
transaction) and, after every second stored trip of a route, averages the two into an
updated profile; it never replaces a good profile with an unhealthy one. An update lost
between the two writes (the process killed) is made when a trip of the route is seen again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from busenergy.engine.interval import IntervalBook, interval_book
from busenergy.engine.settings import DEFAULT_UPDATE_HISTORY_TRIPS
from busenergy.engine.split import CHARGING
from busenergy.errors import ProfileError
from busenergy.profiles import ProfileLookup, RouteProfile, TripRecord, trip_profile
from busenergy.profiles import updated_profile as average_updated
from busenergy.profiles.context import ContextModel
from busenergy.records import ProfileStore, TripSummary, choose_profile

if TYPE_CHECKING:
    from busenergy.engine.settings import EngineSettings

#: Flag of a trip that left its route's reference path (issue 12 point 8).
DIVERTED = "diverted"

#: Flag of a finished trip the store already held (same vehicle and departure time): it
#: was neither stored nor learned from again.
ALREADY_STORED = "already_stored"


@dataclass(frozen=True)
class ActiveProfile:
    """The profile a trip uses, with its lookup tables and what was passed over.

    ``context`` (issue 12 point 4) is the route's context model, from its base profile's
    provenance (:mod:`busenergy.profiles.context`); None when it has none.
    """

    profile: RouteProfile
    kind: str
    lookup: ProfileLookup
    skipped: tuple[str, ...] = ()
    context: ContextModel | None = None


class RouteProfiles:
    """Per-route active profile, read through from a store and cached.

    Parameters
    ----------
    store : ProfileStore or None
        Where profiles live; None gives no profiles (record-only runs).
    use_updated : bool
        False to stay on the base profile (the source's scenario 1).
    """

    def __init__(self, store: ProfileStore | None, use_updated: bool = True) -> None:
        self.store = store
        self.use_updated = use_updated
        self._cache: dict[str, ActiveProfile | None] = {}
        self._contexts: dict[str, ContextModel | None] = {}
        self.problems: list[str] = []
        #: (issue 12 point 6) the routes' learned interval tables, shared like the
        #: profiles (:func:`interval_of` makes it on first use)
        self.interval: IntervalBook | None = None

    def active(self, route_id: str) -> ActiveProfile | None:
        """The profile for the next trip of ``route_id``, or None when it has none."""
        if route_id in self._cache:
            return self._cache[route_id]
        found = self._load(route_id)
        self._cache[route_id] = found
        return found

    def invalidate(self, route_id: str) -> None:
        """Forget the cached profile of a route (it was updated)."""
        self._cache.pop(route_id, None)

    def adopt(self, route_id: str, profile: RouteProfile) -> None:
        """Use ``profile``, just stored as the route's newest updated profile, for its next
        trips without reading it back: what :meth:`active` would load and choose (a healthy
        updated profile is preferred and skips nothing; the store keeps its arrays as
        float64, so the numbers are the same). Anything else is read again."""
        if not self.use_updated or profile.kind != "updated" or profile.health():
            self.invalidate(route_id)
            return
        context = self._context(route_id, profile)
        self._cache[route_id] = ActiveProfile(profile, profile.kind, profile.lookup(), (), context)

    def _load(self, route_id: str) -> ActiveProfile | None:
        store = self.store
        if store is None:
            return None
        choice, skipped = choose_profile(
            lambda kind: store.load_profile(route_id, kind), route_id, self.use_updated
        )
        self.problems.extend(skipped)
        if choice is None:
            return None
        context = self._context(route_id, choice.profile)
        return ActiveProfile(
            choice.profile, choice.kind, choice.profile.lookup(), skipped, context
        )

    def _context(self, route_id: str, profile: RouteProfile) -> ContextModel | None:
        """The route's context model: from the base profile's provenance (issue 12).

        Read once per route while an updated profile is in use (the base profile it came
        from does not change under it); again whenever the base profile itself is chosen.
        """
        if profile.kind != "base" and route_id in self._contexts:
            return self._contexts[route_id]
        found = self._read_context(route_id, profile)
        self._contexts[route_id] = found
        return found

    def _read_context(self, route_id: str, profile: RouteProfile) -> ContextModel | None:
        base: RouteProfile | None = profile
        if profile.kind != "base" and self.store is not None:
            try:
                base = self.store.load_profile(route_id, "base")
            except ProfileError:
                base = None
        data = None if base is None else base.provenance.get("context")
        if not isinstance(data, dict):
            return None
        try:
            return ContextModel.from_dict(data)
        except (KeyError, TypeError, ValueError) as exc:
            self.problems.append(
                f"route {route_id!r}: the base profile's context model is malformed ({exc}); "
                "trips start without it (build the profile again)"
            )
            return None


def interval_of(profiles: RouteProfiles, settings: EngineSettings) -> IntervalBook:
    """The fleet's interval book on ``profiles`` (made from its store on first use)."""
    if profiles.interval is None:
        book = interval_book(profiles.store, settings)
        book.problems = profiles.problems  # reported with the profiles' (replay, serve)
        profiles.interval = book
    return profiles.interval


def learn_interval(summary: TripSummary) -> bool:
    """Whether a finished trip teaches the interval: complete, no charger fed it, and
    not already stored (data seen again teaches nothing twice)."""
    if summary.status != "complete":
        return False
    flags = summary.flags.split(";")
    return CHARGING not in flags and ALREADY_STORED not in flags


def fleet_learning(
    store: ProfileStore | None, settings: EngineSettings
) -> tuple[RouteProfiles, Learner | None]:
    """A fleet's shared profile cache and learner on ``store`` (None: record-only, no
    learner), as both engines (:class:`~busenergy.engine.fleet.Fleet`,
    :class:`~busenergy.engine.batch.BatchFleet`) set them up."""
    profiles = RouteProfiles(store, use_updated=settings.learning)
    interval_of(profiles, settings)
    if store is None:
        return profiles, None
    learner = Learner(
        store,
        profiles,
        learning=settings.learning,
        history_trips=settings.update_history_trips,
    )
    return profiles, learner


class Learner:
    """Stores finished trips and updates route profiles every second trip.

    Parameters
    ----------
    store : ProfileStore
        Where trips and profiles go.
    profiles : RouteProfiles
        The cache to invalidate when a route's profile changes.
    learning : bool
        False: store trip summaries only (no trip profiles, no updates).
    trips_per_update : int
        Trip profiles averaged into one updated profile (2 in the source).
    history_trips : int
        The profile in use counts as at most this many trips in the update (0: the
        source's plain average of the new trips) [our call, see
        :func:`busenergy.profiles.updated_profile`].
    """

    def __init__(
        self,
        store: ProfileStore,
        profiles: RouteProfiles,
        learning: bool = True,
        trips_per_update: int = 2,
        history_trips: int = DEFAULT_UPDATE_HISTORY_TRIPS,
    ) -> None:
        self.store = store
        self.history_trips = history_trips
        self.profiles = profiles
        self.learning = learning
        self.trips_per_update = trips_per_update
        self.updates = 0
        self.failed_updates = 0
        self.skipped = 0
        #: Updates made when a trip was seen again, lost before with the process (or a
        #: store failure) between storing the trip and storing the update [1].
        self.redone_updates = 0
        #: The trip profiles this learner stored that are still pending, by trip id: an
        #: update takes them from here instead of reading and decoding them back (the
        #: store still says which are pending)
        self._saved: dict[str, RouteProfile] = {}

    def new_trip_id(self, vehicle_id: str, route_id: str, start_time_s: float) -> str:
        """The id of a trip starting now: the stored trip's when the store already holds a
        trip of this vehicle and departure time (data seen again: its predictions then carry
        the id of the trip its Trips row names, flagged ``already_stored`` at the end), else
        a new id unique within the store.

        The store is asked through its optional ``stored_trip_id(vehicle_id, start_time)``
        (None when it holds no such trip); a store without it gives a new id always.
        """
        find = getattr(self.store, "stored_trip_id", None)
        if find is not None and math.isfinite(start_time_s):
            stored = find(vehicle_id, start_time_s)
            if stored is not None:
                return str(stored)
        return self.store.new_trip_id(vehicle_id, route_id, start_time_s)

    def trip_finished(self, summary: TripSummary, record: TripRecord | None) -> TripSummary:
        """Store the trip; post-process when enough trips are pending. Returns the summary
        with the flags that storing raised (``trip_data_unhealthy``, ``profile_updated``,
        ``post_processing_failed``)."""
        flags = set(filter(None, summary.flags.split(";")))
        tp: RouteProfile | None = None
        if self.learning and record is not None and summary.status == "complete":
            try:
                tp = trip_profile(record, grid_step_m=1.0)
            except ProfileError:
                tp = None
            if tp is not None and tp.health():
                tp = None
            if tp is None:
                flags.add("trip_data_unhealthy")
        if CHARGING in flags:
            # (issue 8) a charger fed the battery during the trip: its measured energy is
            # not the trip's, nothing to learn from
            tp = None
        if DIVERTED in flags:
            # (issue 12 point 8) the trip left its route's path: its distances are not the
            # route's, nothing to learn from
            tp = None
        if not math.isfinite(summary.measured_kwh) or summary.measured_kwh == 0.0:
            if tp is not None:
                flags.add("trip_data_unhealthy")
            tp = None
        summary = replace(summary, flags=";".join(sorted(flags)))
        if not self.store.save_trip(summary, tp):
            # the store has seen this trip (same vehicle and departure time): data replayed
            # again stores and learns from no trip twice
            flags.add(ALREADY_STORED)
            self.skipped += 1
            if self.learning and self._redo_missed_update(summary, tp):
                flags.add("profile_updated")
            return replace(summary, flags=";".join(sorted(flags)))
        if tp is not None:
            self._saved[summary.trip] = tp
            if self._post_process(summary.route_id, tp.mass_kg):
                flags.add("profile_updated")
            summary = replace(summary, flags=";".join(sorted(flags)))
        return summary

    def recent_estimates(self, summary: TripSummary) -> tuple[float, float]:
        """(mass_kg, aux_gain) a finished trip hands the vehicle's next trip as its recent
        state: its own, or for a trip the store already held (``already_stored``: data seen
        again, a rerun after a crash) the stored trip's, the estimates of the run the rest
        of the store was learned from, through the store's optional
        ``stored_trip_estimates(vehicle_id, start_time)``.
        """
        find = getattr(self.store, "stored_trip_estimates", None)
        if find is not None and ALREADY_STORED in summary.flags.split(";"):
            stored = find(summary.vehicle_id, summary.start_time)
            if stored is not None:
                return float(stored[0]), float(stored[1])
        return summary.mass_kg, summary.aux_gain

    def _redo_missed_update(self, summary: TripSummary, tp: RouteProfile | None) -> bool:
        """The update a stored trip should have caused, made now if it is missing.

        A process that stored the trip and died before it stored the updated profile
        (a group worker killed, the store lost in between) leaves ``trips_per_update``
        trip profiles pending: after every stored trip the post-processing leaves fewer
        (it consumes them, whether the update is healthy or not). So when a stored trip of
        the route is seen again (replayed from a checkpoint) and that many are pending,
        the update was lost with the process and is made now, from the same trips, as it
        would have been; when it was made, they are consumed and nothing happens.
        (issue 12 point 1) It is made when the trip that caused it is seen again (the last
        pending one), not at the first of the pending trips: the trips in between then run
        on the profile they first ran on, so they hand the next trips the same reference
        mass (the departure prior's ratio is to the trip's profile's mass).
        """
        route_id = summary.route_id
        if not route_id:
            return False
        pending = self._pending_ids(route_id)
        if len(pending) < self.trips_per_update or pending[-1] != summary.trip:
            return False
        mass_kg = tp.mass_kg if tp is not None else summary.mass_kg
        self.redone_updates += 1
        return self._post_process(route_id, mass_kg)

    def _pending_ids(self, route_id: str) -> list[str]:
        """Ids of the route's pending trip profiles, oldest first, through the store's
        optional ``pending_trip_ids(route_id)`` (no profile decoded); the ones this learner
        holds that are no longer pending (consumed by another process) are forgotten."""
        find = getattr(self.store, "pending_trip_ids", None)
        if find is None:
            ids = [trip_id for trip_id, _ in self._pending(route_id)]
        else:
            ids = [str(trip_id) for trip_id in find(route_id)]
        pending = set(ids)
        for trip_id in [
            t for t, p in self._saved.items() if p.route_id == route_id and t not in pending
        ]:
            del self._saved[trip_id]
        return ids

    def _pending(self, route_id: str) -> list[tuple[str, RouteProfile]]:
        """The route's pending trip profiles. A corrupt one (a stored trip profile that
        fails its checksum or shape) is set aside: marked consumed, its row kept, a problem
        said, and the others are used, so that the route goes on learning. A corrupt stored
        trip profile ended the whole replay with an error once, and then stopped the route's
        updates for good until its row was deleted by hand (bad-input sweep). When a store
        cannot say which one is corrupt, the route's profile is not updated meanwhile."""
        try:
            return self.store.pending_trip_profiles(route_id)
        except ProfileError as exc:
            corrupt = self._corrupt_pending(route_id)
            if corrupt:
                self.store.consume_trip_profiles(route_id, corrupt)
                self._forget(corrupt)
                self.profiles.problems.append(
                    f"{exc}; set aside (marked consumed, its row kept): route {route_id}'s "
                    "profile is updated from its other trips"
                )
                return self._pending(route_id)
            self.failed_updates += 1  # only when the update cannot go on without it
            problem = (
                f"{exc}; route {route_id}'s profile is not updated from new trips while it "
                "is pending (delete its row from the store's trip_profiles table)"
            )
            if problem not in self.profiles.problems:
                self.profiles.problems.append(problem)
            return []

    def _corrupt_pending(self, route_id: str) -> list[str]:
        """The route's pending trip profiles that do not decode, when the store can load
        them one by one (the SQL stores' ``load_trip_profile``); else none."""
        load = getattr(self.store, "load_trip_profile", None)
        ids = getattr(self.store, "pending_trip_ids", None)
        if load is None or ids is None:
            return []
        corrupt = []
        for trip in ids(route_id):
            try:
                load(trip)
            except ProfileError:
                corrupt.append(trip)
        return corrupt

    def _post_process(self, route_id: str, mass_kg: float) -> bool:
        ids = self._pending_ids(route_id)
        if len(ids) < self.trips_per_update:
            return False
        held = [(t, self._saved.get(t)) for t in ids[-self.trips_per_update :]]
        chosen: list[tuple[str, RouteProfile]] = [(t, p) for t, p in held if p is not None]
        if len(chosen) < len(held):  # stored by another process (or run): read them
            pending = self._pending(route_id)
            if len(pending) < self.trips_per_update:
                return False
            chosen = pending[-self.trips_per_update :]
            ids = [trip_id for trip_id, _ in pending]
        current = self.profiles.active(route_id)
        # (issue 12 point 1) RCI is per kg of real mass: the update averages it as it is,
        # and its reference mass is the weighted mean of the previous profile's and the
        # trips' estimated masses (the typical real mass of what it learned from); without
        # a previous profile (the source's average of two), the trips' mean

        weight = (
            float(min(current.profile.trip_count, self.history_trips))
            if current is not None
            else 0.0
        )
        try:
            profile = average_updated(
                [p for _, p in chosen],
                route_id=route_id,
                previous=current.profile if current else None,
                previous_weight=weight,
            )
            problems = profile.health()
        except ProfileError as exc:
            problems = [str(exc)]
        if problems:
            self.failed_updates += 1
            self.store.consume_trip_profiles(route_id, ids)
            self._forget(ids)
            return False
        self.store.save_updated_profile(profile, ids)
        self._forget(ids)
        self.profiles.adopt(route_id, profile)
        self.updates += 1
        return True

    def _forget(self, consumed: list[str]) -> None:
        for trip_id in consumed:
            self._saved.pop(trip_id, None)

"""The per-vehicle engine: a state machine over cleaned samples (SYSTEM.md 9).

Boot -> Initialise (profile of the route: updated if healthy, else base, else prior) ->
wait for a trip (geofences) -> estimate (two scalar filters, O(1) per sample) -> at the
trip's end store it -> every second stored trip, post-process (update the profile) ->
Initialise again.

:class:`VehicleEngine` takes raw samples through :meth:`VehicleEngine.step` and returns
one :class:`~busenergy.records.Prediction` per sample while a trip is estimated, else
None. It knows nothing of files, brokers or clocks: replay, the live service and
the tests drive this very code. Per sample it does a fixed amount of float arithmetic:
profile lookups are O(1) table reads, and the filters are the estimators' fast steppers
(tested against their pure updates).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable
from typing import Any

import numpy as np

from busenergy.engine import bellows as eb
from busenergy.engine import checks as ck
from busenergy.engine import prior
from busenergy.engine.context import NEUTRAL, start_prior
from busenergy.engine.interval import trip_errors_pct
from busenergy.engine.learning import (
    ALREADY_STORED,
    ActiveProfile,
    Learner,
    RouteProfiles,
    interval_of,
    learn_interval,
)
from busenergy.engine.settings import EngineSettings
from busenergy.engine.split import CHARGING, battery_only_aux_j
from busenergy.estimators import get_estimator
from busenergy.estimators.bellows import TripPressure
from busenergy.profiles import ProfileLookup, TripRecord
from busenergy.records import Prediction, Sample, TripSummary
from busenergy.routes import paths as rp
from busenergy.routes.config import Route, RouteSet, Zone, heading_difference_deg
from busenergy.routes.detector import (
    ABANDON,
    ANCHOR,
    ARM,
    ARRIVING,
    DEPART,
    DISARM,
    END_BEFORE,
    END_HERE,
    IDLE,
    RESTART,
    TripDetector,
)
from busenergy.telemetry.cleaning import SampleCleaner

J_PER_KWH = 3.6e6
INV_J_PER_KWH = 1.0 / 3.6e6
#: Slowest plausible mean trip speed, for time limits of trips without a profile [m/s].
UNPROFILED_SPEED_M_S = 3.0
#: The filters' R1 grows with the sample interval (a random walk per unit time); one
#: interval counts as at most this many nominal (0.1 s) intervals: 60 s [1].
MAX_DT_SCALE = 600.0
#: Bits every prediction of a trip starts from; PROFILE_OK is added per trip (a healthy
#: profile, none passed over), OUTPUT_OK per sample (finite values).
#: (issue 12 point 8) ON_PATH_OK and ROUTE_OK too: cleared while a diversion is flagged or
#: candidate routes have not split yet.
_ALWAYS = ck.ESTIMATION_ACTIVE | ck.ON_PATH_OK | ck.ROUTE_OK
_ERRORS_OK = ck.DRIVE_OK | ck.AUX_OK | ck.TOTAL_OK


#: (issue 12 point 8) Reference paths per route set, parsed once for all vehicles: keyed by
#: ``id`` of the RouteSet, which the entry keeps alive (so the id is not reused).
_PATH_CACHE: dict[int, tuple[RouteSet, dict[str, rp.RoutePath]]] = {}


def paths_of(routes: RouteSet) -> dict[str, rp.RoutePath]:
    """The reference paths of the routes that have a ``polyline`` (issue 12 point 8).

    Raises RoutesError for a malformed ``polyline`` (the message names the route).
    """
    hit = _PATH_CACHE.get(id(routes))
    if hit is not None and hit[0] is routes:
        return hit[1]
    out: dict[str, rp.RoutePath] = {}
    for r in routes.routes:
        p = rp.path_of(r)
        if p is not None:
            out[r.id] = p
    if len(_PATH_CACHE) > 64:
        _PATH_CACHE.clear()
    _PATH_CACHE[id(routes)] = (routes, out)
    return out


def reliability_error_pct(
    estimated_kwh: float,
    measured_kwh: float,
    floor_kwh: float,
    bridged_kwh: float = 0.0,
) -> float:
    """The error the reliability is computed from (our call, issue 8) [%].

    |estimated - measured| / max(|measured|, floor) * 100, plus the energy bridged over
    gaps over the same denominator (it is the model's, not a measurement). SYSTEM.md 7's
    error divides by the energy so far, which says nothing where that is near zero or
    negative (a regenerating downhill: 0.05 kWh off reads as 100 %). The floor is
    ``EngineSettings.reliability_floor_share`` times the trip's expected (normative)
    energy: until the energy so far reaches it, the deviation is read as a share of what
    the trip is expected to need - the unit its forecast is judged in - and from there on
    it is the source's error. A denominator of at most 1e-6 kWh gives 0.

    Parameters
    ----------
    estimated_kwh : float
        The model's energy since trip start [kWh].
    measured_kwh : float
        Measured energy since trip start [kWh].
    floor_kwh : float
        Smallest denominator [kWh].
    bridged_kwh : float
        Energy estimated over gaps so far, >= 0 [kWh].
    """
    d = measured_kwh if measured_kwh >= 0.0 else -measured_kwh
    if d < floor_kwh:
        d = floor_kwh
    if not d > 1e-6:
        return 0.0
    a = estimated_kwh - measured_kwh
    if a < 0.0:
        a = -a
    return (a + bridged_kwh) / d * 100.0


def _in_start_box(zone: Zone, lat_deg: float, lon_deg: float) -> bool:
    return abs(lat_deg - zone.lat) < zone.lat_range and abs(lon_deg - zone.lon) < zone.lon_range


def reliability_pct(error_pct: float) -> float:
    """Reliability of SYSTEM.md 7: 100 - 5 |error| within 20 %, else 0 [%].

    Values above 95 are shown as 100, as the source's display did.
    """
    a = abs(error_pct)
    if a > 20.0 or a != a:
        return 0.0
    r = 100.0 - 5.0 * a
    return 100.0 if r > 95.0 else r


class _Trip:
    """State of the running trip (mutable, owned by one engine).

    The recorder keeps one point per ``record_step_m`` of distance or ``record_every_s``
    of time (whichever comes first), in float32, relative to the departure anchor: the
    cumulative values are exact at each kept point, so totals are conserved.
    """

    __slots__ = (
        "route",
        "trip_id",
        "profile_kind",
        "lookup",
        "t0",
        "d0",
        "eb0",
        "ed0",
        "normative_kwh",
        "mass_kg",
        "mass_p",
        "gain",
        "gain_p",
        "flags",
        "n",
        "last_projected_kwh",
        "rec_t",
        "rec_d",
        "rec_ed",
        "rec_ea",
        "next_rec_d",
        "next_rec_t",
        "psi_tab",
        "aux_at_tab",
        "time_tab",
        "time_tot",
        "inv_step",
        "last_i",
        "psi_tot",
        "aux_tot",
        "inv_length",
        "aux_tab",
        "inv_aux_step",
        "aux_last_i",
        "bridged_s",
        "bridged_j",
        "checks",
        "mass0_kg",
        "psi_seen",
        "gain0",
        "stand_e_j",
        "stand_s",
        "stand_ref_kwh",
        "prev_eb_j",
        "prev_psi_a_kwh",
        "charged_j",
        "prev_stand",
        "int_lo",
        "int_hi",
        "int_pts",
        "int_next",
        "mass_ref_kg",
        "pace0",
        "ambient_c",
        "tracker",
        "candidates",
        "path_offset_m",
        "diverted",
        "frozen_d",
        "s_div",
        "y_drive_on",
        "psi_on",
        "excess_kwh",
        "rejoin_pending",
        "path_scale",
        "pending_paths",
        "mass_on",
        "mass_p_on",
        "bellow_tp",
        "bellow_axles",
        "bellow_kg",
        "prior_kg",
        "bellow_pending",
    )

    def __init__(
        self,
        route: Route,
        trip_id: str,
        profile_kind: str,
        lookup: ProfileLookup | None,
        anchor: tuple[float, float, float, float, float],
        normative_kwh: float,
        mass: tuple[float, float],
        gain: tuple[float, float],
    ) -> None:
        self.route = route
        self.trip_id = trip_id
        self.profile_kind = profile_kind
        self.lookup = lookup
        self.normative_kwh = normative_kwh
        self.flags: set[str] = set()
        self.last_projected_kwh = math.nan
        # the checks every prediction of this trip starts from (PROFILE_OK set by the engine)
        self.checks = _ALWAYS
        self.rec_t = array("f")
        self.rec_d = array("f")
        self.rec_ed = array("f")
        self.rec_ea = array("f")
        # (issue 12 point 6) the trip's interval tables (set by the engine: the route's
        # learned ones or the settings'), the projection at each table point it reached
        # and the next point to record (engine/interval.record_points); a restart keeps them
        self.int_lo: tuple[float, ...] = ()
        self.int_hi: tuple[float, ...] = ()
        self.int_pts: list[float] = []
        self.int_next = 0
        # (issue 12 point 1) the reference mass the trip's prior and normative are for: the
        # active profile's (the typical real mass of the trips it was learned from), the
        # routes file's unladen mass plus mean load without a profile [kg]
        self.mass_ref_kg = mass[0]
        # (issue 12 point 5) the context's pace of the remaining running time, and the
        # ambient temperature at departure (for the trip record: the context fit) [1], [degC]
        self.pace0 = 1.0
        self.ambient_c = math.nan
        # (issue 12 point 8) the trip's own path tracker (None: no path matching) and the
        # other candidate routes still fitting the track, as (route, tracker) pairs (the
        # trip's own first); the odometer distance not on the route (a detour) [m]
        self.tracker: rp.PathTracker | None = None
        self.candidates: list[tuple[Route, rp.PathTracker]] = []
        self.path_scale = 1.0
        self.pending_paths: dict[str, Any] | None = None
        # (issue 12 point 2) the departure window's bellow pressure (None: bellow_mass off
        # or no window), the axles it summed over and the mass it gave (NaN: none) [kg]
        self.bellow_tp: TripPressure | None = None
        self.bellow_axles = 0
        self.bellow_kg = math.nan
        # the departure prior's mass before the bellows (a restart measures again) [kg]
        self.prior_kg = mass[0]
        self.bellow_pending = False
        self.reanchor(anchor, mass, gain)
        if lookup is not None:
            self.psi_tab = lookup.psi_drive_kwh_kg
            self.aux_at_tab = lookup.aux_at_point_kwh
            self.time_tab = lookup.time_s
            self.time_tot = lookup.time_s[-1]
            self.inv_step = 1.0 / lookup.step_m
            self.last_i = len(lookup.psi_drive_kwh_kg) - 1
            self.psi_tot = lookup.psi_drive_kwh_kg[-1]
            self.aux_tot = lookup.aux_energy_kwh[-1]
            self.inv_length = 1.0 / lookup.length_m
            self.aux_tab = lookup.aux_energy_kwh
            self.inv_aux_step = 1.0 / lookup.aux_step_s
            self.aux_last_i = len(lookup.aux_energy_kwh) - 1

    def reanchor(
        self,
        anchor: tuple[float, float, float, float, float],
        mass: tuple[float, float],
        gain: tuple[float, float],
    ) -> None:
        """(Re)start the trip at ``anchor`` = (time, distance, e_bat, e_drive, e_aux)."""
        self.t0, self.d0, self.eb0, self.ed0, _ = anchor
        self.mass_kg, self.mass_p = mass
        self.mass0_kg = self.mass_kg
        # the largest reference drive integral the mass filter has learned from [kWh/kg]
        # (the normative mass theta0 is also the prior the remainder's correction is
        # weighed against)
        self.psi_seen = 0.0
        # battery only (issue 8, :mod:`busenergy.engine.split`): battery energy and time
        # over the standstill intervals, the reference aux energy over the same intervals,
        # and the previous sample's battery energy and reference aux energy
        self.stand_e_j = 0.0
        self.stand_s = 0.0
        self.stand_ref_kwh = 0.0
        self.prev_eb_j = 0.0
        self.prev_psi_a_kwh = 0.0
        # (issue 8) battery energy fed in (charging) over intervals standing at both ends,
        # and whether the previous sample stood (1.0) [J, 1]
        self.charged_j = 0.0
        self.prev_stand = 0.0
        self.gain, self.gain_p = gain
        # the aux gain the trip started from: the prior the remainder's correction is
        # weighed against (1, or the vehicle's recent state: issue 12)
        self.gain0 = self.gain
        self.n = 0
        self.bridged_s = 0.0
        self.bridged_j = 0.0
        # (issue 12 point 8) path state: odometer minus route distance, diverted, the route
        # distance and path distance of the last on-path point, the drive measurement and
        # reference integral there, the detours' drive energy beyond the reference's
        # [m], [m], [m], [kWh], [kWh/kg], [kWh]
        self.path_offset_m = 0.0
        self.diverted = False
        self.frozen_d = 0.0
        self.s_div = 0.0
        self.y_drive_on = 0.0
        self.psi_on = 0.0
        self.excess_kwh = 0.0
        self.rejoin_pending = False
        self.mass_on = self.mass_kg
        self.mass_p_on = self.mass_p
        tracker = self.tracker
        if tracker is not None:
            tracker.start(self.d0, self.t0)
            for _r, tr in self.candidates:
                if tr is not tracker:
                    tr.start(self.d0, self.t0)
        for rec in (self.rec_t, self.rec_d, self.rec_ed, self.rec_ea):
            del rec[:]
        # the anchor itself is the trip's first point: zero time, distance and energy
        for rec in (self.rec_t, self.rec_d, self.rec_ed, self.rec_ea):
            rec.append(0.0)
        self.next_rec_d = 0.0
        self.next_rec_t = 0.0

    def record(self, elapsed_s: float, distance_m: float, drive_j: float, aux_j: float) -> None:
        """Keep a recorder point unconditionally (the trip's last point)."""
        self.rec_t.append(elapsed_s)
        self.rec_d.append(distance_m)
        self.rec_ed.append(drive_j)
        self.rec_ea.append(aux_j)

    # ------------------------------------------------------------------ state (snapshots)
    def get_state(self) -> dict[str, Any]:
        """The trip's own fields as plain data (not the recorder, the route or the lookup
        tables: :mod:`busenergy.engine.snapshot` keeps those by reference and as arrays)."""
        return {
            "route": self.route.id,
            "trip_id": self.trip_id,
            "profile_kind": self.profile_kind,
            "t0": self.t0,
            "d0": self.d0,
            "eb0": self.eb0,
            "ed0": self.ed0,
            "normative_kwh": self.normative_kwh,
            "mass_kg": self.mass_kg,
            "mass_p": self.mass_p,
            "gain": self.gain,
            "gain_p": self.gain_p,
            "flags": sorted(self.flags),
            "n": self.n,
            "last_projected_kwh": self.last_projected_kwh,
            "next_rec_d": self.next_rec_d,
            "next_rec_t": self.next_rec_t,
            "bridged_s": self.bridged_s,
            "bridged_j": self.bridged_j,
            "checks": self.checks,
            "mass0_kg": self.mass0_kg,
            "psi_seen": self.psi_seen,
            "gain0": self.gain0,
            "stand_e_j": self.stand_e_j,
            "stand_s": self.stand_s,
            "stand_ref_kwh": self.stand_ref_kwh,
            "prev_eb_j": self.prev_eb_j,
            "prev_psi_a_kwh": self.prev_psi_a_kwh,
            "charged_j": self.charged_j,
            "prev_stand": self.prev_stand,
            "int_lo": list(self.int_lo),
            "int_hi": list(self.int_hi),
            "int_pts": list(self.int_pts),
            "int_next": self.int_next,
            "mass_ref_kg": self.mass_ref_kg,
            "pace0": self.pace0,
            "ambient_c": self.ambient_c,
            "paths": self._paths_state(),
            "bellow": self._bellow_state(),
        }

    def _bellow_state(self) -> list[Any] | None:
        """(issue 12 point 2) The departure window's pressure, problems, axles and mass."""
        tp = self.bellow_tp
        if tp is None:
            return None
        return [
            tp.pressure_kpa,
            list(tp.problems),
            self.bellow_axles,
            self.bellow_kg,
            self.prior_kg,
            self.bellow_pending,
        ]

    def _paths_state(self) -> dict[str, Any] | None:
        """(issue 12 point 8) The path state, None without path matching."""
        if self.tracker is None:
            return None
        return {
            "tracker": self.tracker.get_state(),
            "candidates": [
                [r.id, tr.get_state(), tr is self.tracker] for r, tr in self.candidates
            ],
            "path_offset_m": self.path_offset_m,
            "diverted": self.diverted,
            "frozen_d": self.frozen_d,
            "s_div": self.s_div,
            "y_drive_on": self.y_drive_on,
            "psi_on": self.psi_on,
            "excess_kwh": self.excess_kwh,
            "rejoin_pending": self.rejoin_pending,
            "path_scale": self.path_scale,
            "mass_on": self.mass_on,
            "mass_p_on": self.mass_p_on,
        }

    def set_state(
        self,
        state: dict[str, Any],
        rec_t: array[float],
        rec_d: array[float],
        rec_ed: array[float],
        rec_ea: array[float],
    ) -> None:
        """Inverse of :meth:`get_state` plus the recorder's four float32 arrays.

        Raises KeyError, TypeError or ValueError for a state that is incomplete or whose
        recorder arrays differ in length.
        """
        n_rec = len(rec_t)
        if n_rec < 1 or len(rec_d) != n_rec or len(rec_ed) != n_rec or len(rec_ea) != n_rec:
            raise ValueError("the recorder's four arrays must have the same length, >= 1")
        for rec in (rec_t, rec_d, rec_ed, rec_ea):
            if rec.typecode != "f":
                raise ValueError(f"recorder arrays are float32 ('f'), got {rec.typecode!r}")
        self.trip_id = str(state["trip_id"])
        self.profile_kind = str(state["profile_kind"])
        self.t0 = float(state["t0"])
        self.d0 = float(state["d0"])
        self.eb0 = float(state["eb0"])
        self.ed0 = float(state["ed0"])
        self.normative_kwh = float(state["normative_kwh"])
        self.mass_kg = float(state["mass_kg"])
        self.mass_p = float(state["mass_p"])
        self.gain = float(state["gain"])
        self.gain_p = float(state["gain_p"])
        self.flags = {str(f) for f in state["flags"]}
        self.n = int(state["n"])
        self.last_projected_kwh = float(state["last_projected_kwh"])
        self.next_rec_d = float(state["next_rec_d"])
        self.next_rec_t = float(state["next_rec_t"])
        self.bridged_s = float(state["bridged_s"])
        self.bridged_j = float(state["bridged_j"])
        self.checks = int(state["checks"])
        self.mass0_kg = float(state["mass0_kg"])
        self.psi_seen = float(state["psi_seen"])
        self.gain0 = float(state["gain0"])
        self.stand_e_j = float(state["stand_e_j"])
        self.stand_s = float(state["stand_s"])
        self.stand_ref_kwh = float(state["stand_ref_kwh"])
        self.prev_eb_j = float(state["prev_eb_j"])
        self.prev_psi_a_kwh = float(state["prev_psi_a_kwh"])
        self.mass_ref_kg = float(state["mass_ref_kg"])
        self.charged_j = float(state["charged_j"])
        self.prev_stand = float(state["prev_stand"])
        self.int_lo = tuple(float(x) for x in state["int_lo"])
        self.int_hi = tuple(float(x) for x in state["int_hi"])
        self.int_pts = [float(x) for x in state["int_pts"]]
        self.int_next = int(state["int_next"])
        if not (len(self.int_lo) == len(self.int_hi) == len(self.int_pts) > 0):
            raise ValueError("the trip's interval tables and points must have the same length")
        self.pace0 = float(state["pace0"])
        self.ambient_c = float(state["ambient_c"])
        # (issue 12 point 8) the engine rebuilds the trackers from its paths
        paths = state["paths"]
        self.pending_paths = None if paths is None else dict(paths)
        bellow = state["bellow"]
        if bellow is None:
            self.bellow_tp = None
            self.bellow_axles = 0
            self.bellow_kg = math.nan
        else:
            self.bellow_tp = TripPressure(
                float(bellow[0]), tuple(str(x) for x in bellow[1])
            )
            self.bellow_axles = int(bellow[2])
            self.bellow_kg = float(bellow[3])
            self.prior_kg = float(bellow[4])
            self.bellow_pending = bool(bellow[5])
        self.rec_t = rec_t
        self.rec_d = rec_d
        self.rec_ed = rec_ed
        self.rec_ea = rec_ea


class VehicleEngine:
    """Real-time energy estimation for one vehicle.

    Parameters
    ----------
    vehicle_id : str
        The bus.
    routes : RouteSet
        All known routes.
    profiles : RouteProfiles
        Shared per-route profile cache (one per store, shared by all vehicles).
    learner : Learner or None
        Stores trips and updates profiles; None records nothing.
    settings : EngineSettings
        Validated settings.
    has_drivetrain : bool
        False when the telemetry has no drive-train columns: the engine then runs on
        battery power alone, flags each trip ``battery_only`` and splits auxiliary from
        drive energy at the standstills (:mod:`busenergy.engine.split`).
    on_record : callable or None
        Called with each completed trip's :class:`TripRecord` (profile building).
    """

    def __init__(
        self,
        vehicle_id: str,
        routes: RouteSet,
        profiles: RouteProfiles,
        learner: Learner | None,
        settings: EngineSettings,
        has_drivetrain: bool = True,
        on_record: Callable[[TripRecord, TripSummary], None] | None = None,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.routes = routes
        self.profiles = profiles
        self.learner = learner
        self.settings = settings
        self.has_drivetrain = has_drivetrain
        self.on_record = on_record
        self.cleaner = SampleCleaner(
            has_drivetrain=has_drivetrain,
            gap_s=settings.gap_s,
            gap_factor=settings.gap_factor,
            interval_mean=settings.power_sampling == "interval_mean",
        )
        self.detector = TripDetector(
            routes.routes, settings.stand_speed_m_s, settings.move_speed_m_s
        )
        spec = get_estimator(settings.estimator)
        self._drive_step = spec.make_stepper(spec.drive_params)
        self._aux_step = spec.make_stepper(spec.aux_params)
        # initial states: theta0 = unladen mass (per route) and gain 1 ((our call) scaling)
        self._drive_theta0: float | None = None
        self._drive_p0 = spec.drive_p0
        self._aux_theta0 = 1.0
        self._aux_p0 = spec.aux_p0
        self._use_remainder = settings.projection == "remainder"
        self._inv_dt = 1.0 / settings.nominal_dt_s
        self._record_step_m = settings.record_step_m
        self._record_every_s = settings.record_every_s
        self._mass_after_m = settings.mass_update_after_m
        self._mass_half = settings.mass_half_share
        self._battery_half = settings.battery_only_half_share
        self._aux_half = settings.aux_half_share
        self._mass_ramp_from = settings.mass_ramp_from_share
        self._mass_ramp_to = settings.mass_ramp_to_share
        self._aux_ramp_from = settings.aux_ramp_from_share
        self._aux_ramp_to = settings.aux_ramp_to_share
        self._stand_speed = settings.stand_speed_m_s
        self._split = settings.battery_only_split and not has_drivetrain
        self._check_after = settings.check_after_samples
        self._limit_pct = settings.error_limit_pct
        self._limit_frac = settings.error_limit_pct * 0.01
        self._rel_limit = settings.reliability_limit_pct
        self._rel_floor = settings.reliability_floor_share
        self._interval = interval_of(profiles, settings)
        self._int_last = len(settings.interval_low_pct) - 1
        self._int_z = settings.interval_filter_z
        self._prior = settings.prior_params()
        self._context = settings.context_profiles
        #: The last finite ambient temperature the vehicle reported (issue 12) [degC].
        self.ambient_c = math.nan
        # (issue 12 point 8) reference paths of the routes that have one (path matching on)
        self._path_on = settings.path_matching
        self._paths: dict[str, rp.RoutePath] = paths_of(routes) if self._path_on else {}
        #: What the vehicle's last complete trip said (issue 12: the next trip's prior).
        self.recent = prior.UNKNOWN
        # (issue 12 point 2) bellow pressures of the last bellow_window_s before departure
        # (a ring of float64, written while no trip runs) and the vehicle's calibration
        # (loaded from the store on the first departure; None: not loaded yet)
        self._bellow_on = settings.bellow_mass and has_drivetrain
        n_w = max(2, int(round(settings.bellow_window_s / settings.nominal_dt_s)))
        self._bw_n = n_w if self._bellow_on else 1
        self._bw_f = array("d", [math.nan] * self._bw_n)
        self._bw_r = array("d", [math.nan] * self._bw_n)
        self._bw_m = array("d", [math.nan] * self._bw_n)
        self._bw_i = 0
        self._bellow_params = eb.params_for(settings.bellow_min_trips, n_w)
        self.bellows: eb.BellowState | None = None
        self._scheduled = "\0"  # no route_id seen yet
        self.trip: _Trip | None = None
        self.completed: list[TripSummary] = []
        self.unknown_route_samples = 0
        # departure anchor while armed: (time, distance, e_bat, e_drv, e_aux)
        self._anchor = (math.nan, math.nan, math.nan, math.nan, math.nan)
        self._prev = (math.nan, math.nan, math.nan, math.nan, math.nan)

    # ------------------------------------------------------------------ per sample
    def step(
        self,
        time_s: float,
        lat_deg: float,
        lon_deg: float,
        heading_deg: float,
        speed_m_s: float,
        odometer_m: float,
        battery_voltage_v: float,
        battery_current_a: float,
        drive_voltage_v: float,
        drive_current_a: float,
        route_id: str = "",
        ambient_c: float = math.nan,
        bellow_front_kpa: float = math.nan,
        bellow_rear_kpa: float = math.nan,
        bellow_middle_kpa: float = math.nan,
    ) -> Prediction | None:
        """Take one raw sample; return a prediction while a trip is estimated.

        The arguments are the contract's telemetry columns (NaN for empty values); the
        per-sample path takes plain floats, :meth:`step_sample` takes a
        :class:`~busenergy.records.Sample`. ``ambient_c`` (``ambient_temperature``
        [degC], optional) is kept as the vehicle's last known value when finite: the
        trip's context at departure (issue 12). The bellow pressures [kPa] (optional)
        are read only with ``bellow_mass`` on, while no trip runs: the departure window
        (issue 12 point 2).
        """
        if ambient_c == ambient_c:
            self.ambient_c = ambient_c
        cl = self.cleaner
        if cl.push(
            time_s,
            lat_deg,
            lon_deg,
            heading_deg,
            speed_m_s,
            odometer_m,
            battery_voltage_v,
            battery_current_a,
            drive_voltage_v,
            drive_current_a,
        ):
            return None
        if route_id != self._scheduled:
            self._schedule(route_id)
        trip = self.trip
        if self._bellow_on:
            i = self._bw_i
            self._bw_f[i] = bellow_front_kpa
            self._bw_r[i] = bellow_rear_kpa
            self._bw_m[i] = bellow_middle_kpa
            i += 1
            self._bw_i = 0 if i >= self._bw_n else i
        if trip is not None and cl.gap_s > 0.0:
            if self._bridge_gap(trip):
                return None
        event = self.detector.update(
            cl.lat_deg, cl.lon_deg, cl.heading_deg, cl.speed_m_s, cl.time_s, cl.distance_m
        )
        if event:
            if self._on_event(event):
                self._prev = (
                    cl.time_s,
                    cl.distance_m,
                    cl.battery_energy_j,
                    cl.drive_energy_j,
                    cl.aux_energy_j,
                )
                return None
            trip = self.trip
        if trip is None:
            return None
        if trip.bellow_pending:
            self._bellow_again(trip)
        if trip.tracker is not None:
            if self._follow_path(trip, cl):
                return None
            trip = self.trip
            if trip is None:
                return None
        if self.detector.state == ARRIVING:  # END_BEFORE will need this sample
            self._prev = (
                cl.time_s,
                cl.distance_m,
                cl.battery_energy_j,
                cl.drive_energy_j,
                cl.aux_energy_j,
            )
        return self._estimate(trip, cl)

    def _estimate(self, trip: _Trip, cl: SampleCleaner) -> Prediction | None:
        d = cl.distance_m - trip.d0
        el = cl.time_s - trip.t0
        eb = cl.battery_energy_j - trip.eb0
        n_s = trip.n + 1
        trip.n = n_s
        drivetrain = self.has_drivetrain
        # the battery energy of this interval; standing (and no bridged gap) at its end.
        # (issue 8) Energy flowing in over an interval that stands at both ends is a
        # charger's (no regeneration without motion): the trip is flagged ``charging``
        deb = eb - trip.prev_eb_j
        trip.prev_eb_j = eb
        standing = cl.speed_m_s <= self._stand_speed and not cl.gap_s > 0.0
        if standing and deb < 0.0 and trip.prev_stand > 0.0:
            trip.charged_j -= deb
        trip.prev_stand = 1.0 if standing else 0.0
        if drivetrain:
            ed = cl.drive_energy_j - trip.ed0
            ea = eb - ed  # the cleaner keeps e_aux = e_bat - e_drive exactly
        elif self._split:
            # battery only (issue 8): the battery energy of a standstill interval is
            # auxiliary energy; the split is the standstill energy plus its mean power over
            # the time moving (busenergy.engine.split); a bridged gap is the model's
            if standing:
                trip.stand_e_j += deb
                trip.stand_s += cl.dt_s
            ea = battery_only_aux_j(el, trip.stand_e_j, trip.stand_s, trip.rec_ea[-1])
            ed = eb - ea
        else:
            ed = eb  # battery only, no split: all of it counts as drive
            ea = 0.0
        if d >= trip.next_rec_d or el >= trip.next_rec_t:
            trip.rec_t.append(el)
            trip.rec_d.append(d)
            trip.rec_ed.append(ed)
            trip.rec_ea.append(ea)
            trip.next_rec_d = d + self._record_step_m
            trip.next_rec_t = el + self._record_every_s
        lk = trip.lookup
        if lk is None:
            return None
        meas = eb * INV_J_PER_KWH
        # (issue 12 point 8) the distance along the route: the odometer's, less the detours.
        # While diverted, where the bus is on its route is unknown: the ``progress`` column
        # stays at the last on-path point, and the projection reckons that the detour so
        # far stands in for as much of the route (a parallel road; corrected on rejoining)
        tracker = trip.tracker
        if tracker is None:
            dr = d
        elif trip.diverted:
            dr = trip.frozen_d + (cl.distance_m - tracker.last_on_odometer_m)
            length = 1.0 / trip.inv_length
            if dr > length:
                dr = length
        else:
            dr = d - trip.path_offset_m
        # --- O(1) profile lookups: one grid index for the RCI integral and the reference
        # aux energy at the reference time of this distance (for the remainder)
        x = dr * trip.inv_step
        if x <= 0.0:
            psi_d = 0.0
            aux_ref_d = 0.0
            t_ref_d = 0.0
        else:
            i = int(x)
            if i >= trip.last_i:
                psi_d = trip.psi_tot
                aux_ref_d = trip.aux_tot
                t_ref_d = trip.time_tot
            else:
                f = x - i
                tab = trip.psi_tab
                p0 = tab[i]
                psi_d = p0 + f * (tab[i + 1] - p0)
                tab = trip.aux_at_tab
                p0 = tab[i]
                aux_ref_d = p0 + f * (tab[i + 1] - p0)
                tab = trip.time_tab
                p0 = tab[i]
                t_ref_d = p0 + f * (tab[i + 1] - p0)
        x = el * trip.inv_aux_step
        tab = trip.aux_tab
        i = int(x)
        if i >= trip.aux_last_i:
            psi_a = lk.aux_energy(el)
        else:
            p0 = tab[i]
            psi_a = p0 + (x - i) * (tab[i + 1] - p0)
        if drivetrain:
            y_drive = ed * INV_J_PER_KWH
            y_aux = ea * INV_J_PER_KWH
        elif self._split and trip.aux_tot > 0.0:
            # battery only, a profile with an aux part (built from split trips): the drive
            # measurement is battery - the standstill split's aux; the aux filter's
            # regressor is the reference aux energy over the standstill intervals
            if standing:
                trip.stand_ref_kwh += psi_a - trip.prev_psi_a_kwh
            trip.prev_psi_a_kwh = psi_a
            y_aux = ea * INV_J_PER_KWH
            y_drive = meas - y_aux
        else:
            # no split, or a profile without an aux part (built without it): its drive
            # reference holds all of the battery energy, and the gain stays 1
            y_aux = psi_a
            y_drive = meas - psi_a
        # (issue 12 point 8) drive energy off the reference path: while diverted, all of the
        # drive energy since the last on-path point; on rejoining, what the detour took
        # beyond the reference between the two on-path points. The mass filter learns from
        # the rest, and the estimate so far counts it as measured
        excess = 0.0
        if tracker is not None:
            if trip.diverted:
                excess = (
                    trip.excess_kwh
                    + (y_drive - trip.y_drive_on)
                    - trip.mass_kg * (psi_d - trip.psi_on)
                )
            else:
                if trip.rejoin_pending:
                    trip.excess_kwh += (y_drive - trip.y_drive_on) - trip.mass_kg * (
                        psi_d - trip.psi_on
                    )
                    trip.rejoin_pending = False
                excess = trip.excess_kwh
                if tracker.last_on_time_s == cl.time_s:
                    trip.y_drive_on = y_drive
                    trip.psi_on = psi_d
                    # the mass filter as it was here: a diversion found later (path_off_after_m
                    # on) takes back what it learned off the path meanwhile
                    trip.mass_on = trip.mass_kg
                    trip.mass_p_on = trip.mass_p
        y_drive_f = y_drive - excess
        # --- the two scalar filters (R1 scaled to the actual sample interval, whatever the
        # feed's rate; a gap counts as at most MAX_DT_SCALE nominal intervals)
        scale = cl.dt_s * self._inv_dt
        if scale > MAX_DT_SCALE:
            scale = MAX_DT_SCALE
        elif scale <= 0.0:
            scale = 1.0
        m = trip.mass_kg
        if (
            dr >= self._mass_after_m
            and (drivetrain or psi_d > trip.psi_seen)
            and not trip.diverted
        ):
            # (our call, issue 8) on battery power alone, learn the mass only where the
            # reference integral (aux included) reaches a new maximum: only motoring
            # stretches inform the mass. Where it is flat or falling (standing, coasting,
            # regenerating downhill) y / psi carries no new information, and swings as psi
            # passes near zero. With drive-train data the source's filter runs on every
            # sample (gating it there froze the energy-so-far estimate m psi while
            # regenerating: ``make demo``'s tracking error 0.10 -> 0.48 %).
            m, trip.mass_p = self._drive_step(m, trip.mass_p, psi_d, y_drive_f, scale)
            trip.mass_kg = m
            if psi_d > trip.psi_seen:
                trip.psi_seen = psi_d
        n = trip.gain
        if drivetrain:
            if psi_a > 0.0:
                n, trip.gain_p = self._aux_step(n, trip.gain_p, psi_a, y_aux, scale)
                trip.gain = n
        elif standing and trip.stand_ref_kwh > 0.0:
            # battery only: the aux gain learns from standstills alone (the cumulative
            # standstill energies, trip against reference)
            n, trip.gain_p = self._aux_step(
                n, trip.gain_p, trip.stand_ref_kwh, trip.stand_e_j * INV_J_PER_KWH, scale
            )
            trip.gain = n
        est_drive = m * psi_d + excess
        est_aux = n * psi_a
        est = est_drive + est_aux
        # --- projections: the source's form and measured-so-far + predicted remainder
        aux_tot = trip.aux_tot
        source_kwh = m * trip.psi_tot + n * aux_tot
        # the remaining time runs slow or fast as the trip so far did (congestion), trusted
        # more the further the trip has got (our call)
        # (issue 12 point 8) dr: the distance along the route (frozen while diverted)
        progress = dr * trip.inv_length
        # (issue 12 point 5) from the context's pace at departure (1 without a context)
        p0 = trip.pace0
        pace = el / t_ref_d if t_ref_d > 60.0 else p0
        if pace > 2.0:
            pace = 2.0
        elif pace < 0.5:
            pace = 0.5
        if progress < 1.0:
            pace = p0 + (pace - p0) * progress
        # --- (our call, issue 8) the remainder moves away from the normative one only as
        # far as the evidence supports. Each correction is read as a posterior mean with the
        # normative value as prior (theta0: the unladen mass, gain 1): the cumulative
        # energies share all their noise, so the samples are not independent observations,
        # and what the filter knows is about one observation y = psi theta, information
        # psi^2 / sigma_e^2 against a prior spread sigma_theta. The weight of the corrected
        # value is then w = psi^2 / (psi^2 + (sigma_e / sigma_theta)^2). In shares of the
        # trip's reference (x = psi so far / psi of the whole trip), the half-weight share
        # h = sigma_e / (sigma_theta psi_tot) is the energy-so-far mismatch that no
        # correction explains (a stop, a signal, minutes of HVAC: a few % of the trip) over
        # the trip-to-trip spread of the ratio (5-10 %): w = x^2 / (x^2 + h^2). The
        # settings' *_half_share values hold h (0: trust the filters fully, as before).
        # The mass weight uses psi_seen, the largest psi the filter has learned from.
        # (our call, issue 8) With drive-train data a correction also waits for a minimum
        # of evidence: its weight is further multiplied by a ramp, 0 up to the share
        # *_ramp_from_share of the trip's reference, rising linearly to 1 at
        # *_ramp_to_share. The first few % of a trip are a handful of stops and compressor
        # or HVAC cycles: the filters follow y / psi closely ("trust the measurement"), and
        # the ratio over so little of the trip says little about the rest (line 401-B: the
        # 10 % forecast 7.6 % off against 5.7 % pre-trip), while from about a fifth of the
        # trip on trusting the filters fully is best (``benchmarks/battery_only.py``).
        m_rem = m
        h = self._mass_half if drivetrain else self._battery_half
        ramp_to = self._mass_ramp_to if drivetrain else 0.0
        if trip.psi_tot > 0.0 and (h > 0.0 or ramp_to > 0.0):
            share = trip.psi_seen / trip.psi_tot
            w = 1.0
            if h > 0.0:
                x = share * share
                w = x / (x + h * h)
            if ramp_to > 0.0 and share < ramp_to:
                a = self._mass_ramp_from
                w = 0.0 if share <= a else w * (share - a) / (ramp_to - a)
            m0 = trip.mass0_kg
            m_rem = m0 + w * (m - m0)
        n_rem = n
        # (our call, issue 8) battery only: the aux gain is read from standstills alone, so
        # its evidence is the share of the trip's reference aux seen at standstills, and it
        # is bounded like the mass (battery_only_half_share)
        h = self._aux_half if drivetrain else self._battery_half
        ramp_to = self._aux_ramp_to if drivetrain else 0.0
        if aux_tot > 0.0 and (h > 0.0 or ramp_to > 0.0):
            share = (psi_a if drivetrain else trip.stand_ref_kwh) / aux_tot
            w = 1.0
            if h > 0.0:
                x = share * share
                w = x / (x + h * h)
            if ramp_to > 0.0 and share < ramp_to:
                a = self._aux_ramp_from
                w = 0.0 if share <= a else w * (share - a) / (ramp_to - a)
            n0 = trip.gain0
            n_rem = n0 + w * (n - n0)
        remainder_kwh = meas + m_rem * (trip.psi_tot - psi_d) + n_rem * pace * (aux_tot - aux_ref_d)
        projected = remainder_kwh if self._use_remainder else source_kwh
        trip.last_projected_kwh = projected
        # --- (issue 12 point 6) the 90 % interval: past trips' error quantiles at this
        # progress plus z filter standard deviations (engine/interval.py's
        # projection_interval, inlined)
        last = self._int_last
        tlo = trip.int_lo
        thi = trip.int_hi
        x = progress * last
        if not x > 0.0:
            q_lo = tlo[0]
            q_hi = thi[0]
        else:
            i = int(x)
            if i >= last:
                q_lo = tlo[last]
                q_hi = thi[last]
            else:
                f = x - i
                p0 = tlo[i]
                q_lo = p0 + f * (tlo[i + 1] - p0)
                p0 = thi[i]
                q_hi = p0 + f * (thi[i + 1] - p0)
        # the projection at each table point the trip reached (learning the interval)
        k = trip.int_next
        if k <= last and x >= k:
            pts = trip.int_pts
            while k <= last and x >= k:
                pts[k] = projected
                k += 1
            trip.int_next = k
        widen = 0.0
        z = self._int_z
        if z > 0.0:
            rest_d = trip.psi_tot - psi_d
            rest_a = pace * (aux_tot - aux_ref_d) if drivetrain else 0.0
            var = rest_d * rest_d * trip.mass_p + rest_a * rest_a * (
                trip.gain_p if drivetrain else 0.0
            )
            widen = z * math.sqrt(var) if var > 0.0 else 0.0
        # the tables are in % of the trip's expected (normative) energy
        nrm = trip.normative_kwh
        kwh_per_pct = 0.01 * (nrm if nrm >= 0.0 else -nrm)
        low_kwh = projected + kwh_per_pct * q_lo - widen
        high_kwh = projected + kwh_per_pct * q_hi + widen
        # --- error, reliability (SYSTEM.md 7) and checks (SYSTEM.md 9)
        err = (est - meas) / meas * 100.0 if meas > 1e-6 else 0.0
        a = err if err >= 0.0 else -err
        # the reliability's error: reliability_error_pct inlined. (our call, issue 8) the
        # denominator is max(|energy so far|, floor share * |normative|), meaningful where
        # the energy so far is near zero; (our call) energy bridged over gaps is the
        # model's, not a measurement: the error could be larger by its share, so the
        # reliability counts it as error
        bridged_j = trip.bridged_j
        normative = trip.normative_kwh
        den = meas if meas >= 0.0 else -meas
        floor_kwh = self._rel_floor * (normative if normative >= 0.0 else -normative)
        if den < floor_kwh:
            den = floor_kwh
        if den > 1e-6:
            a_rel = (abs(est - meas) + bridged_j * INV_J_PER_KWH) / den * 100.0
        else:
            a_rel = 0.0
        # reliability_pct inlined (NaN -> 0)
        rel = 0.0 if not a_rel <= 20.0 else (100.0 if a_rel < 1.0 else 100.0 - 5.0 * a_rel)
        mask = trip.checks
        # OUTPUT_OK: a prediction was produced for this sample and its numbers are finite
        # (whether a transport delivers it is the output layer's to know, not the engine's)
        if (
            math.isfinite(projected)
            and math.isfinite(est)
            and math.isfinite(meas)
            and math.isfinite(m)
            and math.isfinite(n)
        ):
            mask |= ck.OUTPUT_OK
        dt = cl.dt_s
        # CAN data at the feed's own rate: power present and the interval within a factor
        # of 2 of the feed's typical interval (any rate; unknown rate: not judged yet)
        typ = cl.typical_dt_s
        if cl.power_ok and (n_s == 1 or not (dt <= 0.5 * typ or dt >= 2.0 * typ)):
            mask |= ck.CAN_OK
        if not cl.repaired:
            mask |= ck.PREPROCESS_OK
        if n_s <= self._check_after:
            mask |= _ERRORS_OK
        else:
            lim = self._limit_frac
            if a <= self._limit_pct:
                mask |= ck.TOTAL_OK
            if not (abs(est_drive - y_drive) > lim * abs(y_drive) > 1e-6 * lim):
                mask |= ck.DRIVE_OK
            if not (abs(est_aux - y_aux) > lim * abs(y_aux) > 1e-6 * lim):
                mask |= ck.AUX_OK
        if rel > self._rel_limit:
            mask |= ck.RELIABILITY_OK
        return Prediction(
            cl.time_s,
            self.vehicle_id,
            trip.route.id,
            trip.trip_id,
            d,
            trip.frozen_d * trip.inv_length if trip.diverted else progress,
            normative,
            projected,
            meas,
            est,
            rel,
            m,
            n,
            err,
            (projected - normative) / normative * 100.0,
            remainder_kwh,
            source_kwh,
            y_drive,
            y_aux,
            mask,
            bridged_j * INV_J_PER_KWH,
            low_kwh,
            high_kwh,
        )

    def step_sample(self, sample: Sample) -> Prediction | None:
        """:meth:`step` for one :class:`~busenergy.records.Sample`."""
        return self.step(
            sample.time,
            sample.lat,
            sample.lon,
            sample.heading,
            sample.speed,
            sample.distance,
            sample.battery_voltage,
            sample.battery_current,
            sample.drive_voltage,
            sample.drive_current,
            sample.route_id,
            sample.ambient_temperature,
            sample.bellow_front,
            sample.bellow_rear,
            sample.bellow_middle,
        )

    # ------------------------------------------------------------------ rare events
    def _schedule(self, route_id: str) -> None:
        """The scheduled route id changed: restrict the detector's candidate routes."""
        self._scheduled = route_id
        if not route_id:
            candidates = self.routes.routes
        else:
            candidates = self.routes.matching(route_id)
            if not candidates:
                self.unknown_route_samples += 1
                candidates = self.routes.routes
            elif self._path_on and self._paths:
                # (issue 12 point 8) the scheduled id may be wrong: every route's start is a
                # candidate, the scheduled ones first (they win when zones are shared)
                sched = tuple(candidates)
                candidates = sched + tuple(
                    r for r in self.routes.routes if all(r is not c for c in sched)
                )
        self.detector.set_routes(candidates)

    def _snapshot(self) -> tuple[float, float, float, float, float]:
        cl = self.cleaner
        return (cl.time_s, cl.distance_m, cl.battery_energy_j, cl.drive_energy_j, cl.aux_energy_j)

    def _on_event(self, event: int) -> bool:
        """Handle a detector event; True when this sample is not part of a trip."""
        if event == ARM or event == ANCHOR:
            self._anchor = self._snapshot()
            return True
        if event == DISARM:  # moved off with another route's heading: no trip here
            self._anchor = (math.nan, math.nan, math.nan, math.nan, math.nan)
            return True
        if event == DEPART:
            if self.detector.state != IDLE and math.isnan(self._anchor[0]):
                self._anchor = self._snapshot()
            route = self.detector.route
            if route is None:
                return True
            self._start_trip(route, self._anchor)
            if self._paths:
                self._start_paths(route)
            return False
        if event == RESTART:
            trip = self.trip
            if trip is not None:
                snap = self._snapshot()
                self._reanchor(trip, snap)
                trip.flags.add("restarted")
            return True
        if event == END_HERE:
            self._end_trip("complete", self._snapshot(), include_current=True)
            return True
        if event == END_BEFORE:
            self._end_trip("complete", self._prev, include_current=False)
            return True
        if event == ABANDON:
            trip = self.trip
            if trip is not None:
                # far beyond the reference length or duration, the bus is off its route
                # too; "too_long" says that this, not another route's start, ended it
                trip.flags.add("left_route")
                if self.detector.abandon_reason == "too_long":
                    trip.flags.add("too_long")
            self._end_trip("abandoned", self._snapshot(), include_current=False)
            return True
        return False

    # ------------------------------------------------------------------ paths (issue 12.8)
    def _tracker(self, path: rp.RoutePath) -> rp.PathTracker:
        s = self.settings
        return rp.PathTracker(path, s.path_on_m, s.path_off_m, s.path_off_after_m)

    def _start_paths(self, route: Route) -> None:
        """At departure: the trip's path tracker, and the other routes whose start zone
        holds this sample (same box and heading), as candidates until the paths split."""
        trip = self.trip
        if trip is None:
            return
        path = self._paths.get(route.id)
        if path is None:
            self._mark_recognised(trip)
            return  # no reference path: the trip runs as without path matching
        own = self._tracker(path)
        trip.tracker = own
        cl = self.cleaner
        heading = cl.heading_deg  # the departing (moving) sample's
        cands: list[tuple[Route, rp.PathTracker]] = [(route, own)]
        for r in self.detector.routes:
            p = self._paths.get(r.id)
            if r is route or p is None:
                continue
            z = r.start
            if _in_start_box(z, cl.lat_deg, cl.lon_deg) and not (
                heading_difference_deg(heading, z.heading) >= z.heading_range
            ):
                cands.append((r, self._tracker(p)))
        trip.candidates = cands if len(cands) > 1 else []
        self._set_path_scale(trip)
        for _r, tr in cands:
            tr.start(trip.d0, trip.t0)
        if trip.candidates:
            trip.checks &= ~ck.ROUTE_OK
        self._mark_recognised(trip)

    def _set_path_scale(self, trip: _Trip) -> None:
        lk = trip.lookup
        tr = trip.tracker
        if lk is not None and tr is not None and tr.path.length_m > 0.0:
            # path metres to profile (odometer) metres; a path far off the profile's length
            # is not trusted to scale
            k = lk.length_m / tr.path.length_m
            trip.path_scale = k if 0.8 < k < 1.25 else 1.0

    def _mark_recognised(self, trip: _Trip) -> None:
        if trip.route.id != self._scheduled:
            trip.flags.add("route_recognised")
        else:
            trip.flags.discard("route_recognised")

    def _follow_path(self, trip: _Trip, cl: SampleCleaner) -> bool:
        """Path matching for one sample of a trip (issue 12 point 8); True when the trip
        was abandoned (diverted and not coming back)."""
        lat, lon, hd = cl.lat_deg, cl.lon_deg, cl.heading_deg
        odo, t = cl.distance_m, cl.time_s
        own = trip.tracker
        if own is None:
            return False
        cands = trip.candidates
        if cands:
            for _r, tr in cands:
                if tr is not own:
                    tr.update(lat, lon, hd, odo, t)
        event = own.update(lat, lon, hd, odo, t)
        if cands:
            left = [c for c in cands if c[1].state == rp.ON]
            if not left:
                # none of them fits: the trip's own route stays, its tracker says diverted
                left = [c for c in cands if c[1] is own]
            if left[0][1] is not own:
                # the trip's route no longer fits, another does: switch to it
                trip = self._switch_route(trip, left[0][0], left[0][1], left)
                own = left[0][1]
                event = rp.NONE
            else:
                trip.candidates = left
            if len(left) == 1:
                trip.candidates = []
                trip.checks |= ck.ROUTE_OK
            elif odo - trip.d0 > self.settings.recognise_within_m:
                trip.candidates = []
                trip.flags.add("route_ambiguous")
        if event == rp.DIVERTED:
            trip.mass_kg = trip.mass_on
            trip.mass_p = trip.mass_p_on
            trip.diverted = True
            trip.flags.add("diverted")
            trip.frozen_d = own.last_on_odometer_m - trip.d0 - trip.path_offset_m
            trip.s_div = own.s_m
            trip.checks &= ~ck.ON_PATH_OK
        elif event == rp.REJOINED:
            route_d = trip.frozen_d + (own.s_m - trip.s_div) * trip.path_scale
            if route_d < trip.frozen_d:
                route_d = trip.frozen_d
            trip.path_offset_m = (odo - trip.d0) - route_d
            trip.diverted = False
            trip.rejoin_pending = True
            trip.checks |= ck.ON_PATH_OK
        elif trip.diverted:
            s = self.settings
            if (
                odo - own.last_on_odometer_m > s.diversion_max_m
                or t - own.last_on_time_s > s.diversion_max_s
            ):
                # off the path this far or long: not coming back
                trip.flags.add("left_route")
                self.detector.cancel()
                self._end_trip("abandoned", self._snapshot(), include_current=False)
                return True
        return False

    def _switch_route(
        self,
        trip: _Trip,
        route: Route,
        tracker: rp.PathTracker,
        cands: list[tuple[Route, rp.PathTracker]],
    ) -> _Trip:
        """The running trip is on ``route`` after all: the same trip (anchor, recorder,
        counters) on the other route's profile; its filters start again from the prior."""
        anchor = (trip.t0, trip.d0, trip.eb0, trip.ed0, 0.0)
        self._start_trip(route, anchor)
        new = self.trip
        if new is None:  # cannot happen: _start_trip always sets a trip
            return trip
        self.detector.route = route
        for name in (
            "n",
            "rec_t",
            "rec_d",
            "rec_ed",
            "rec_ea",
            "next_rec_d",
            "next_rec_t",
            "bridged_s",
            "bridged_j",
            "stand_e_j",
            "stand_s",
            "stand_ref_kwh",
            "prev_eb_j",
            "prev_psi_a_kwh",
            "charged_j",
            "prev_stand",
        ):
            setattr(new, name, getattr(trip, name))
        new.flags |= trip.flags - {"no_profile"}
        new.tracker = tracker
        new.candidates = cands
        self._set_path_scale(new)
        if len(cands) > 1:
            new.checks &= ~ck.ROUTE_OK
        self._mark_recognised(new)
        return new

    def _reanchor(self, trip: _Trip, snap: tuple[float, float, float, float, float]) -> None:
        self.detector.begin(snap[0], snap[1])
        if trip.bellow_tp is not None:
            # (issue 12 point 2) the bus stands in the start zone again: the bellows are
            # read again over the window before the sample that goes on with the trip
            trip.bellow_pending = True
        # a restart begins again from the trip's own prior
        trip.reanchor(snap, (trip.mass0_kg, self._drive_p0), (trip.gain0, self._aux_p0))

    def _drive_theta0_for(self, route: Route, active: ActiveProfile | None) -> float:
        # theta0 = the reference mass (19,000 kg, the unladen mass, in the source). (issue
        # 12 point 1) Profiles are per kg of real mass: theta0 is the active profile's
        # reference mass (the typical real mass of the trips it was learned from), the
        # routes file's unladen mass plus mean load without a profile
        if self._drive_theta0 is not None:
            return self._drive_theta0
        return active.profile.mass_kg if active is not None else route.reference_mass_kg

    def _start_trip(self, route: Route, anchor: tuple[float, float, float, float, float]) -> None:
        self._anchor = (math.nan, math.nan, math.nan, math.nan, math.nan)
        active = self.profiles.active(route.id)
        reference_kg = self._drive_theta0_for(route, active)
        ctx = NEUTRAL
        # (issue 12) on battery power alone no context, as no departure prior: the load
        # cells then scale the auxiliaries too (BT battery only: the 10 % forecast worse
        # than pre-trip, 6.90 vs 6.72 %, tests/evaluate/test_guarantee.py)
        if self._context and self.has_drivetrain and active is not None:
            ctx = start_prior(active.context, active.lookup, active.kind, self.ambient_c, anchor[0])
        start = prior.departure_prior(
            reference_kg,
            self._drive_p0,
            self._aux_p0,
            self.recent,
            anchor[0],
            self._prior,
            ctx.mass_factor,
            ctx.aux_factor,
        )
        if active is None:
            lookup, kind, normative = None, "none", math.nan
            profile_ok = False
        else:
            lookup, kind = active.lookup, active.kind
            # the source's offline estimate (unladen mass, gain 1), the planners'
            # reference; the trip's first projection is the estimate from its prior
            normative = active.profile.normative_kwh(reference_kg)
            # PROFILE_OK: the profile in use is healthy and no newer one of the route had
            # to be passed over as corrupt or unhealthy (the trip runs on a fallback then)
            profile_ok = not active.skipped and active.profile.healthy
        trip_id = (
            self.learner.new_trip_id(self.vehicle_id, route.id, anchor[0])
            if self.learner is not None
            else f"{route.id}:{self.vehicle_id}:{anchor[0]:.1f}"
        )
        mass0 = start.mass_kg
        window: tuple[TripPressure, int, float, str] | None = None
        if self._bellow_on and active is not None:
            scale = route.reference_mass_kg / reference_kg if reference_kg > 0.0 else 1.0
            window = self._bellow_departure(mass0, scale)
            mass0 = window[2]
        trip = _Trip(
            route,
            trip_id,
            kind,
            lookup,
            anchor,
            normative,
            (mass0, start.mass_p),
            (start.aux_gain, start.aux_gain_p),
        )
        trip.prior_kg = start.mass_kg
        if window is not None:
            trip.bellow_tp = window[0]
            trip.bellow_axles = window[1]
            if window[3]:
                trip.flags.add(window[3])
            if mass0 != start.mass_kg:
                trip.bellow_kg = mass0
        trip.mass_ref_kg = reference_kg
        trip.pace0 = ctx.pace_factor
        trip.ambient_c = self.ambient_c
        if profile_ok:
            trip.checks = _ALWAYS | ck.PROFILE_OK
        # (issue 12 point 6) the route's interval tables for this trip, learned or default
        trip.int_lo, trip.int_hi, int_ok = self._interval.tables(route.id)
        trip.int_pts = [math.nan] * (self._int_last + 1)
        trip.int_next = 0
        if int_ok:
            trip.checks |= ck.INTERVAL_OK
        if not self.has_drivetrain:
            trip.flags.add("battery_only")
        if lookup is None:
            trip.flags.add("no_profile")
        s = self.settings
        if lookup is not None:
            self.detector.set_limits(
                s.abandon_distance_factor * lookup.length_m + s.abandon_distance_margin_m,
                s.abandon_time_factor * lookup.duration_s + s.abandon_time_margin_s,
            )
        else:
            # no profile: the routes file's length, when it has one, bounds the trip
            length = route.extra.get("length_m")
            if isinstance(length, int | float) and length > 0:
                self.detector.set_limits(
                    s.abandon_distance_factor * length + s.abandon_distance_margin_m,
                    s.abandon_time_factor * length / UNPROFILED_SPEED_M_S + s.abandon_time_margin_s,
                )
            else:
                self.detector.set_limits(s.unprofiled_max_distance_m, s.unprofiled_max_duration_s)
        self.detector.begin(anchor[0], anchor[1])
        self.trip = trip

    # ------------------------------------------------------------------ bellows (12.2)
    def _vehicle_bellows(self) -> eb.BellowState:
        st = self.bellows
        if st is None:
            st = eb.BellowState()
            load = getattr(self.profiles.store, "load_bellow_state", None)
            text = load(self.vehicle_id) if load is not None else None
            if text is not None:
                try:
                    st = eb.BellowState.from_json(text, self._bellow_params)
                except ValueError as exc:
                    self.profiles.problems.append(
                        f"bellow calibration of vehicle {self.vehicle_id!r} refused, it is "
                        f"learned again from new trips: the stored state is corrupt ({exc})"
                    )
            self.bellows = st
        return st

    @staticmethod
    def _bellow_scale(trip: _Trip) -> float:
        """The routes file's reference mass over the trip's (its profile's) reference mass:
        the calibration's masses are on the routes file's scale, so that a profile update
        that moves the filters' (effective) mass scale does not read as a drift [1]."""
        ref = trip.mass_ref_kg
        return trip.route.reference_mass_kg / ref if ref > 0.0 else 1.0

    def _bellow_departure(
        self, prior_kg: float, scale: float
    ) -> tuple[TripPressure, int, float, str]:
        """The departure window's pressure, axles, the trip's starting mass and a flag;
        ``scale``: :meth:`_bellow_scale`."""
        i = self._bw_i
        f = self._bw_f[i:] + self._bw_f[:i]
        r = self._bw_r[i:] + self._bw_r[:i]
        m = self._bw_m[i:] + self._bw_m[:i]
        tp, axles = eb.departure_pressure(f, r, m, self._bellow_params)
        st = self._vehicle_bellows()
        if not (scale > 0.0 and math.isfinite(scale)):
            scale = 1.0
        mass, _z, flag = eb.departure_mass(st, tp, axles, prior_kg * scale, self._bellow_params)
        return tp, axles, (mass / scale if mass != prior_kg * scale else prior_kg), flag

    def _bellow_again(self, trip: _Trip) -> None:
        """(issue 12 point 2) After a restart, at the first sample of the trip again: the
        departure window's bellows once more, and the restarted filter from them."""
        trip.bellow_pending = False
        tp, axles, mass0, flag = self._bellow_departure(trip.prior_kg, self._bellow_scale(trip))
        trip.bellow_tp = tp
        trip.bellow_axles = axles
        trip.bellow_kg = mass0 if mass0 != trip.prior_kg else math.nan
        trip.flags.discard(eb.UNUSABLE)
        trip.flags.discard(eb.DRIFT)
        if flag:
            trip.flags.add(flag)
        if mass0 != trip.mass0_kg:
            trip.mass0_kg = mass0
            trip.mass_kg = mass0
            trip.mass_on = mass0

    def _bellow_learn(self, trip: _Trip, status: str) -> eb.BellowState | None:
        """The calibration after this trip (not committed yet; None: unchanged); flags
        the trip ``bellow_drift`` when its pair found a drift."""
        tp = trip.bellow_tp
        if tp is None or status != "complete" or trip.lookup is None:
            return None
        if trip.flags & {CHARGING, "diverted"}:
            return None
        st = self._vehicle_bellows()
        new, drift = eb.after_trip(
            st, tp, trip.bellow_axles, trip.mass_kg * self._bellow_scale(trip), self._bellow_params
        )
        if drift:
            trip.flags.add(eb.DRIFT)
        return None if new is st else new

    def _bridge_gap(self, trip: _Trip) -> bool:
        """A gap inside a trip: estimate its energy from the model, flag; True = abandoned."""
        cl = self.cleaner
        trip.flags.add("gap_bridged")
        if cl.gap_s > self.settings.max_gap_s:
            trip.flags.add("gap_too_long")
            self.detector.cancel()
            self._end_trip("abandoned", self._prev, include_current=False)
            return True
        trip.bridged_s += cl.gap_s
        lk = trip.lookup
        if lk is None:  # no model yet: the cleaner's mean-of-ends estimate stays
            trip.bridged_j += abs(cl.gap_energy_j)
            return False
        d_now = cl.distance_m - trip.d0
        d_before = d_now - cl.gap_distance_m
        drive_j = trip.mass_kg * (lk.psi_drive(d_now) - lk.psi_drive(d_before)) * J_PER_KWH
        el_now = cl.time_s - trip.t0
        aux_j = trip.gain * (lk.aux_energy(el_now) - lk.aux_energy(el_now - cl.gap_s)) * J_PER_KWH
        cl.replace_gap_energy(drive_j, aux_j)
        trip.bridged_j += abs(cl.gap_energy_j)
        return False

    def _end_trip(
        self, status: str, end: tuple[float, float, float, float, float], include_current: bool
    ) -> None:
        trip = self.trip
        self.trip = None
        if trip is None:
            return
        t1, d1, eb1, ed1, _ = end
        eb = eb1 - trip.eb0
        measured = eb / J_PER_KWH
        if self.has_drivetrain:
            ed = ed1 - trip.ed0
            drive, aux = ed / J_PER_KWH, (eb - ed) / J_PER_KWH
        elif self._split:
            # battery only: the standstill split (measured columns stay empty)
            ea = battery_only_aux_j(t1 - trip.t0, trip.stand_e_j, trip.stand_s, trip.rec_ea[-1])
            ed, drive, aux = eb - ea, math.nan, math.nan
        else:
            ed, drive, aux = eb, math.nan, math.nan
        if trip.charged_j > 0.0:
            trip.flags.add(CHARGING)
        # the end point is always the recorder's last point (exact totals)
        trip.record(t1 - trip.t0, d1 - trip.d0, ed, eb - ed)
        bellows = self._bellow_learn(trip, status) if trip.bellow_tp is not None else None
        summary = TripSummary(
            vehicle_id=self.vehicle_id,
            route_id=trip.route.id,
            trip=trip.trip_id,
            start_time=trip.t0,
            end_time=t1,
            distance_m=d1 - trip.d0,
            measured_kwh=measured,
            normative_kwh=trip.normative_kwh,
            final_projected_kwh=trip.last_projected_kwh,
            profile=trip.profile_kind,
            status=status,
            drive_kwh=drive,
            aux_kwh=aux,
            mass_kg=trip.mass_kg,
            aux_gain=trip.gain,
            flags=";".join(sorted(trip.flags)),
            n_samples=trip.n,
            bridged_s=trip.bridged_s,
            bridged_kwh=trip.bridged_j / J_PER_KWH,
        )
        record = None
        if status == "complete" and len(trip.rec_t) >= 2:
            record = self._record(trip)
        mass_kg, gain = trip.mass_kg, trip.gain
        if self.learner is not None:
            summary = self.learner.trip_finished(summary, record)
            mass_kg, gain = self.learner.recent_estimates(summary)
        if bellows is not None and ALREADY_STORED not in summary.flags.split(";"):
            # (issue 12 point 2) data seen again teaches the calibration nothing twice
            self.bellows = bellows
            save = getattr(self.profiles.store, "save_bellow_state", None)
            if save is not None:
                save(self.vehicle_id, bellows.to_json())
        if learn_interval(summary):
            errors = trip_errors_pct(measured, trip.normative_kwh, trip.int_pts)
            if errors is not None:
                self._interval.observe(trip.route.id, errors)
        self.recent = prior.recent_after_trip(
            self.recent,
            t1,
            status,
            trip.lookup is not None,
            self.has_drivetrain,
            mass_kg,
            trip.mass_ref_kg,
            gain,
            charged=CHARGING in summary.flags.split(";"),
        )
        if self.on_record is not None and record is not None:
            self.on_record(record, summary)
        self.completed.append(summary)

    def _record(self, trip: _Trip) -> TripRecord | None:
        t = np.asarray(trip.rec_t, dtype=np.float64)
        d = np.maximum.accumulate(np.asarray(trip.rec_d, dtype=np.float64))
        ed = np.asarray(trip.rec_ed, dtype=np.float64)
        ea = np.asarray(trip.rec_ea, dtype=np.float64)
        # of points with equal times keep the last (the end point is appended last)
        keep = np.append(np.diff(t) > 0, True)
        t, d, ed, ea = t[keep], d[keep], ed[keep], ea[keep]
        try:
            return TripRecord(
                time_s=t,
                distance_m=d,
                drive_energy_j=ed,
                aux_energy_j=ea,
                battery_energy_j=ed + ea,
                route_id=trip.route.id,
                vehicle_id=self.vehicle_id,
                trip_id=trip.trip_id,
                mass_kg=trip.mass_kg if trip.lookup is not None else trip.route.reference_mass_kg,
                has_drivetrain=self.has_drivetrain,
                start_time_s=trip.t0,
                ambient_c=trip.ambient_c,
            )
        except ValueError:
            trip.flags.add("trip_data_unhealthy")
            return None

    def finish(self) -> None:
        """End of the stream: a trip still running is abandoned (never estimated forever)."""
        if self.trip is not None:
            self.trip.flags.add("stream_ended")
            self._end_trip("abandoned", self._snapshot(), include_current=False)

    # ------------------------------------------------------------------ state (snapshots)
    def get_state(self) -> dict[str, Any]:
        """The engine's own fields as plain data (the cleaner, the detector, the running
        trip and the completed trips have their own; :mod:`busenergy.engine.snapshot`)."""
        return {
            "vehicle_id": self.vehicle_id,
            "has_drivetrain": self.has_drivetrain,
            "scheduled": self._scheduled,
            "unknown_route_samples": self.unknown_route_samples,
            "anchor": list(self._anchor),
            "prev": list(self._prev),
            "drive_theta0": self._drive_theta0,
            "recent": self.recent.to_list(),
            "ambient_c": self.ambient_c,
            "bellows": None if self.bellows is None else self.bellows.to_json(),
            "bellow_window": [list(self._bw_f), list(self._bw_r), list(self._bw_m), self._bw_i],
        }

    def set_state(
        self, state: dict[str, Any], trip: _Trip | None, completed: list[TripSummary]
    ) -> None:
        """Inverse of :meth:`get_state`, with the running trip and the completed trips not
        yet drained. Raises KeyError, TypeError or ValueError for a malformed state."""
        a = [float(x) for x in state["anchor"]]
        p = [float(x) for x in state["prev"]]
        if len(a) != 5 or len(p) != 5:
            raise ValueError("anchor and prev hold 5 values (time, distance, 3 energies)")
        theta0 = state["drive_theta0"]
        self._scheduled = str(state["scheduled"])
        self.unknown_route_samples = int(state["unknown_route_samples"])
        self._anchor = (a[0], a[1], a[2], a[3], a[4])
        self._prev = (p[0], p[1], p[2], p[3], p[4])
        self._drive_theta0 = None if theta0 is None else float(theta0)
        self.recent = prior.RecentState.from_list([float(x) for x in state["recent"]])
        self.ambient_c = float(state["ambient_c"])
        # (issue 12 point 2) the calibration (None: loaded from the store when needed) and
        # the departure window
        text = state["bellows"]
        self.bellows = (
            None if text is None else eb.BellowState.from_json(str(text), self._bellow_params)
        )
        wf, wr, wm, wi = state["bellow_window"]
        if not (len(wf) == len(wr) == len(wm) == self._bw_n and 0 <= int(wi) < self._bw_n):
            raise ValueError(
                f"the bellow window holds {self._bw_n} samples per axle for these settings"
            )
        self._bw_f = array("d", [float(x) for x in wf])
        self._bw_r = array("d", [float(x) for x in wr])
        self._bw_m = array("d", [float(x) for x in wm])
        self._bw_i = int(wi)
        if trip is not None and trip.pending_paths is not None:
            self._restore_paths(trip, trip.pending_paths)
            trip.pending_paths = None
        self.trip = trip
        self.completed = completed

    def _restore_paths(self, trip: _Trip, st: dict[str, Any]) -> None:
        """(issue 12 point 8) Rebuild a restored trip's trackers from this engine's paths;
        ValueError when a path the snapshot names is not known (path matching off, or the
        routes file lost its polyline)."""
        def path(route_id: str) -> rp.RoutePath:
            p = self._paths.get(route_id)
            if p is None:
                raise ValueError(
                    f"the snapshot follows route {route_id!r} along its path, but this engine "
                    "has no path for it (path_matching off or no polyline in the routes file)"
                )
            return p

        own_state = st["tracker"]
        own = rp.PathTracker.from_state(own_state, path(str(own_state["route"])))
        trip.tracker = own
        by_id = {r.id: r for r in self.routes.routes}
        cands: list[tuple[Route, rp.PathTracker]] = []
        for rid, tstate, is_own in st["candidates"]:
            if bool(is_own):
                cands.append((trip.route, own))
            elif str(rid) in by_id:
                cands.append((by_id[str(rid)], rp.PathTracker.from_state(tstate, path(str(rid)))))
        trip.candidates = cands
        trip.path_offset_m = float(st["path_offset_m"])
        trip.diverted = bool(st["diverted"])
        trip.frozen_d = float(st["frozen_d"])
        trip.s_div = float(st["s_div"])
        trip.y_drive_on = float(st["y_drive_on"])
        trip.psi_on = float(st["psi_on"])
        trip.excess_kwh = float(st["excess_kwh"])
        trip.rejoin_pending = bool(st["rejoin_pending"])
        trip.path_scale = float(st["path_scale"])
        trip.mass_on = float(st["mass_on"])
        trip.mass_p_on = float(st["mass_p_on"])

    def snapshot(self) -> bytes:
        """This engine's whole state as bytes (see :mod:`busenergy.engine.snapshot`)."""
        from busenergy.engine.snapshot import snapshot_engine

        return snapshot_engine(self)

    @staticmethod
    def restore(
        data: bytes,
        routes: RouteSet,
        profiles: RouteProfiles,
        learner: Learner | None,
        settings: EngineSettings,
        has_drivetrain: bool = True,
        on_record: Callable[[TripRecord, TripSummary], None] | None = None,
    ) -> VehicleEngine:
        """A new engine from :meth:`snapshot`'s bytes
        (:func:`busenergy.engine.snapshot.restore_engine`)."""
        from busenergy.engine.snapshot import restore_engine

        return restore_engine(
            data, routes, profiles, learner, settings, has_drivetrain, on_record=on_record
        )

"""What is known about a trip at departure: the filters' starting point (issue 12, point 3).

Both engines (:class:`~busenergy.engine.vehicle.VehicleEngine` and
:class:`~busenergy.engine.batch.fleet.BatchFleet`) start each trip's two filters from
:func:`departure_prior`, in Python at the trip start (``_start_trip``); the C kernel
takes the result from its state arrays (``F_MASS0``, ``F_GAIN0``). After each trip
:func:`recent_after_trip` folds the trip's final estimates into the vehicle's
:class:`RecentState`. Pure functions: state in, state out.

The model (our call). The last trip's corrections - its final mass as a share of its
trip's reference mass, and its final auxiliary gain - say something about the
next trip of the same bus: a cold morning makes the heating work on every trip, a rush
hour loads consecutive trips alike. What they say fades with the time between the trips.
The prior deviation from the reference is the last deviation times a weight

    w = share * exp(-gap / tau)

``gap`` the time from the last trip's end to this trip's departure [s], ``tau`` a decay
time per quantity [s] and ``share`` the part of a trip's deviation that, on average,
carries over to the next trip right away (the rest is the trip's own: driving, traffic,
a door held open) [1]. share = 0 switches the prior off (the source's start: the reference
mass and gain 1). A gap that is negative (data replayed out of order) or not finite, or a
last trip without a usable estimate, gives w = 0.

The pre-trip ("normative") estimate stays the source's (the profile at its reference mass,
gain 1): planning compares trips' measured energy with it (day factors, spread bands).
The estimate from the prior is the trip's first projection: at departure the remainder
is ``m0 * total RCI integral + n0 * reference aux energy``.

Units: mass as a ratio to the trip's reference mass, so that a bus alternating between
two directions (two profiles, each referred to its own mass) carries its load across.
(issue 12 point 1) Profiles are per kg of real mass and the reference mass is the active
profile's ``mass_kg``: the typical real mass of the trips it was learned from (the routes
file's unladen mass plus mean load for a base profile), so the ratio is the bus's load
against the route's usual load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Ratios of a trip's final estimate to the reference outside which the estimate is not
#: carried to the next trip (a filter that ran away, a trip cut short) [1].
MASS_RATIO_RANGE = (0.5, 2.0)
GAIN_RANGE = (0.2, 5.0)


@dataclass(frozen=True)
class PriorParams:
    """How much of the last trip carries over and how fast it fades.

    Attributes
    ----------
    share : float
        Part of the last trip's deviation carried to a trip departing right after it,
        0..1 (0: off) [1].
    mass_tau_s : float
        Decay time of the mass deviation [s].
    aux_tau_s : float
        Decay time of the auxiliary-gain deviation [s].
    """

    share: float = 0.0
    mass_tau_s: float = 3600.0
    aux_tau_s: float = 3600.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.share) and 0.0 <= self.share <= 1.0):
            raise ValueError(f"prior share must be within 0..1, got {self.share}")
        for name in ("mass_tau_s", "aux_tau_s"):
            v = getattr(self, name)
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"prior {name} must be finite and > 0, got {v}")


@dataclass(frozen=True)
class RecentState:
    """What a vehicle's last trips said, as of the end of the last one.

    Attributes
    ----------
    end_time_s : float
        End of the trip the values come from (NaN: nothing known yet) [s].
    mass_ratio : float
        Its final mass estimate over its route's reference mass (NaN: not known) [1].
    aux_gain : float
        Its final auxiliary gain (NaN: not known, e.g. battery power only) [1].
    """

    end_time_s: float = math.nan
    mass_ratio: float = math.nan
    aux_gain: float = math.nan

    def to_list(self) -> list[float]:
        """[end_time_s, mass_ratio, aux_gain] (snapshots)."""
        return [self.end_time_s, self.mass_ratio, self.aux_gain]

    @classmethod
    def from_list(cls, values: list[float]) -> RecentState:
        """Inverse of :meth:`to_list`; ValueError unless three numbers."""
        if len(values) != 3:
            raise ValueError(f"recent state holds 3 values, got {len(values)}")
        return cls(float(values[0]), float(values[1]), float(values[2]))


#: Nothing known about the vehicle yet.
UNKNOWN = RecentState()


@dataclass(frozen=True)
class DeparturePrior:
    """The filters' starting point for one trip.

    Attributes
    ----------
    mass_kg : float
        Initial mass estimate theta0 of the drive-train filter [kg].
    mass_p : float
        Its initial variance P0 (the estimator's tuning value) [kg^2].
    aux_gain : float
        Initial auxiliary gain theta0 of the aux filter [1].
    aux_gain_p : float
        Its initial variance P0 (the estimator's tuning value) [1].
    mass_weight, aux_weight : float
        Weights w the last trip's deviations were carried with (0: reference) [1].
    """

    mass_kg: float
    mass_p: float
    aux_gain: float
    aux_gain_p: float
    mass_weight: float = 0.0
    aux_weight: float = 0.0


def _weight(share: float, gap_s: float, tau_s: float) -> float:
    if share <= 0.0 or not (gap_s >= 0.0) or not math.isfinite(gap_s):
        return 0.0
    return share * math.exp(-gap_s / tau_s)


def departure_prior(
    reference_mass_kg: float,
    mass_p0: float,
    gain_p0: float,
    recent: RecentState,
    departure_time_s: float,
    params: PriorParams,
    mass_ref: float = 1.0,
    gain_ref: float = 1.0,
) -> DeparturePrior:
    """The trip's initial mass and aux-gain estimates and variances.

    With a context (issue 12 point 4, :mod:`busenergy.engine.context`) the references are
    ``mass_ref`` times the route's reference mass and the gain ``gain_ref``, and the last
    trip's deviation is carried from those: mass = reference mass * (mass_ref + w (r -
    mass_ref)), gain = gain_ref + w (g - gain_ref), so a context the last trip already
    showed (a cold day) is not counted twice.

    Parameters
    ----------
    reference_mass_kg : float
        The trip's reference mass theta0 (the unladen mass of SYSTEM.md 6 in the source;
        here the active profile's reference mass, issue 12 point 1) [kg].
    mass_p0, gain_p0 : float
        The estimator's initial variances [kg^2], [1].
    recent : RecentState
        The vehicle's recent state (:func:`recent_after_trip`).
    departure_time_s : float
        The trip's departure (anchor) time [s].
    params : PriorParams
        Carry-over share and decay times.
    mass_ref, gain_ref : float
        The context's reference mass ratio and aux gain (1: none) [1].

    Returns
    -------
    DeparturePrior
        With share 0, or nothing known, exactly (reference_mass_kg * mass_ref, mass_p0,
        gain_ref, gain_p0).
    """
    gap = departure_time_s - recent.end_time_s
    mass = reference_mass_kg * mass_ref
    gain = gain_ref
    wm = wa = 0.0
    r = recent.mass_ratio
    if math.isfinite(r):
        wm = _weight(params.share, gap, params.mass_tau_s)
        if wm > 0.0:
            mass = reference_mass_kg * (mass_ref + wm * (r - mass_ref))
    g = recent.aux_gain
    if math.isfinite(g):
        wa = _weight(params.share, gap, params.aux_tau_s)
        if wa > 0.0:
            gain = gain_ref + wa * (g - gain_ref)
    return DeparturePrior(mass, mass_p0, gain, gain_p0, wm, wa)


def recent_after_trip(
    recent: RecentState,
    end_time_s: float,
    status: str,
    has_profile: bool,
    has_drivetrain: bool,
    mass_kg: float,
    reference_mass_kg: float,
    aux_gain: float,
    *,
    charged: bool = False,
) -> RecentState:
    """The vehicle's recent state after a trip ended.

    Only a complete trip with drive-train data that ran on a profile informs it; its final
    mass estimate (as a ratio to its route's reference mass) and its final aux gain
    replace the older values. On battery power alone nothing is carried: the gain is
    fixed at 1 there and the mass absorbs the auxiliaries' deviation too, and carrying it
    made the 10 % forecast worse (``benchmarks/bench_departure.py --routes BT --seeds 9
    --days 2 --faults no_drivetrain``: 3.20 -> 3.39 %, departure 3.55 -> 3.43 %). A value
    outside :data:`MASS_RATIO_RANGE` / :data:`GAIN_RANGE` or not finite is not carried
    (NaN: the next trip starts from the reference for it); when neither is usable the
    state before the trip stays as it was.

    Parameters
    ----------
    recent : RecentState
        The state before the trip.
    end_time_s : float
        The trip's end time [s].
    status : str
        ``complete`` or ``abandoned``.
    has_profile : bool
        The trip was estimated on a profile (else its estimates are the priors).
    has_drivetrain : bool
        Drive-train data present (else the aux gain is not estimated).
    mass_kg : float
        The trip's final mass estimate [kg].
    reference_mass_kg : float
        The reference mass its prior was for (its ``departure_prior``'s) [kg].
    aux_gain : float
        The trip's final aux gain [1].
    charged : bool
        A charger fed the battery during the trip (flag ``charging``, issue 8): its
        estimates read a net energy that is not the trip's, so, as for learning, nothing is
        carried from it (on CNS-130 the A trip after a charging B trip started 12 % off).
    """
    if charged or status != "complete" or not has_profile or not has_drivetrain:
        return recent
    if not math.isfinite(end_time_s):
        return recent
    ratio = mass_kg / reference_mass_kg if reference_mass_kg > 0.0 else math.nan
    ok_mass = math.isfinite(ratio) and MASS_RATIO_RANGE[0] <= ratio <= MASS_RATIO_RANGE[1]
    ok_gain = math.isfinite(aux_gain) and GAIN_RANGE[0] <= aux_gain <= GAIN_RANGE[1]
    if not ok_mass and not ok_gain:
        return recent
    return RecentState(
        end_time_s, ratio if ok_mass else math.nan, aux_gain if ok_gain else math.nan
    )

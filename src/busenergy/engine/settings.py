"""Engine settings: validated once, at start-up (STYLE.md "Services")."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from busenergy.engine.prior import PriorParams
from busenergy.errors import InputError

PROJECTIONS = ("remainder", "source")
POWER_SAMPLING = ("instant", "interval_mean")
ESTIMATOR_NAMES = ("kalman", "rls", "nlms", "lms")

#: Progress points of the interval tables (issue 12 point 6): 0, 0.1, ..., 1.0 [1].
INTERVAL_POINTS = 11
#: Default band of ``projected_kwh`` at progress 0, 0.1, ..., 1.0, in % of the trip's
#: normative energy: (final measured - projected) / |normative| [%]. (issue 12 point 6,
#: our call) Deliberately wide: the band a route's trips carry until the route has
#: ``interval_min_trips`` trips of its own to learn from (predictions then lack the
#: ``interval_ok`` check bit), and with ``interval_learned`` off. Held out across a season
#: change (BT January -> July, 401 January -> April) pre-trip errors of 15-25 % of the
#: normative energy occurred, so the band starts at +-25 % and narrows to +-1 % at the end.
#: ``busenergy evaluate --compare`` writes calibrated tables (``interval.json``) that
#: ``--interval FILE`` loads instead.
DEFAULT_INTERVAL_LOW_PCT: tuple[float, ...] = (
    -25.0, -22.0, -18.0, -14.0, -11.0, -9.0, -7.0, -5.0, -4.0, -3.0, -1.0,
)  # fmt: skip
DEFAULT_INTERVAL_HIGH_PCT: tuple[float, ...] = (
    25.0, 22.0, 18.0, 14.0, 11.0, 9.0, 7.0, 5.0, 4.0, 3.0, 1.0,
)  # fmt: skip


#: (issue 12) In a profile update the profile in use counts as at most this many trips
#: (our call, unchanged). Measured with ``benchmarks/bench_accuracy.py`` on its training
#: cases (line 401 seeds 3 and 7, January -> January / July / April; BT seed 8 January ->
#: April; CNS-130 seed 7 January; mean |forecast - final| over 24 held-out-day trips each):
#: shorter histories are worse on every case (0, the source's: 401 seed 7 July pre-trip
#: 5.30 -> 7.90 %, 25 % 4.55 -> 6.85 %; 4: 5.30 -> 6.38 %); longer ones (24, 40, 80) lower
#: the mean over the cases a little (40: pre-trip 5.21 -> 5.09 %, 25 % 4.26 -> 4.10 %, 50 %
#: 2.96 -> 2.89 %) but not on every case (BT seed 8 0.0-0.08 points worse at five of six
#: points), and on the held-out comparisons (README) 40 was worse on line 401 (pre-trip
#: 4.22 -> 4.56 %, 50 % 2.80 -> 2.93 %) and within 0.07 points on BT: the difference is
#: within the trip-to-trip noise, so 14 stays.
DEFAULT_UPDATE_HISTORY_TRIPS = 14


@dataclass(frozen=True)
class EngineSettings:
    """How the per-vehicle engine estimates, projects and learns.

    Attributes
    ----------
    estimator : str
        ``kalman`` (default, SYSTEM.md 6), ``rls``, ``nlms`` or ``lms``.
    projection : str
        ``remainder`` (measured so far + predicted remainder) or ``source`` (the source's
        m * total RCI integral + n * total reference aux energy). The chosen form is written
        as ``projected_kwh``; both are written as extra columns.
    learning : bool
        Store trip profiles and update the route profile after every second trip.
    update_history_trips : int
        In a profile update the profile in use counts as at most this many trips, blended
        with the two new ones; 0 is the source's plain average of the two
        (:data:`DEFAULT_UPDATE_HISTORY_TRIPS`: what other values gave) [1].
    mass_update_after_m : float
        The mass filter starts once the bus has travelled this far in the trip [m].
    nominal_dt_s : float
        Sample interval the filters' R1 values are tuned for (10 Hz) [s].
    gap_s : float
        Intervals between valid samples up to this long are never gaps, at any rate [s].
    gap_factor : float
        An interval longer than this many typical intervals of the feed (the median of
        its recent intervals) and than ``gap_s`` is a gap: bridged with the model's
        estimate, flagged and accounted per trip; shorter intervals are integrated as
        measured, whatever the feed's rate [1].
    power_sampling : str
        What a sample's voltage and current stand for: ``instant`` (values at the sample's
        time: energy by the trapezoid rule) or ``interval_mean`` (the feed reports the mean
        power over the interval since its previous sample, as telematics boxes that
        aggregate the CAN stream do: the rectangle rule is exact). At 1 Hz and slower,
        instantaneous samples of a bus's power cannot give the trip energy to 1 %
        (README, "Sample rates").
    max_gap_s : float
        A gap longer than this during a trip abandons the trip [s].
    abandon_distance_factor, abandon_distance_margin_m : float
        A trip is abandoned past factor * route length + margin [1], [m].
    abandon_time_factor, abandon_time_margin_s : float
        ... or past factor * reference duration + margin [1], [s].
    unprofiled_max_distance_m, unprofiled_max_duration_s : float
        Limits for a trip of a route that has no profile yet (and no ``length_m`` in the
        routes file). Its first trips are recorded whole, however long: these only stop a
        trip that never ends (the detector's other rules - another route's start, a gap
        too long, the end of the stream - end it first) [m], [s].
    stand_speed_m_s, move_speed_m_s : float
        Standstill and departure speed thresholds of the trip detector [m/s].
    record_step_m, record_every_s : float
        The trip recorder (for trip profiles and learning) keeps a point per this much
        distance or time, whichever comes first: memory per vehicle vs. profile detail.
        Cumulative energies are exact at every kept point; 0 keeps every sample (profile
        building does, so base profiles get the source's grid of the mean sample spacing)
        [m], [s].
    check_after_samples : int
        Error checks (drive/aux/total within 20 %) count from this many samples on.
    error_limit_pct : float
        Instantaneous error limit of the checks (PER-1) [%].
    reliability_limit_pct : float
        Reliability below this fails the reliability check (PER-4) [%].
    reliability_floor_share : float
        (issue 8) The reliability's error divides by max(|energy so far|, this share of
        the trip's normative energy), so it stays meaningful where energy so far is near
        zero (``busenergy.engine.vehicle.reliability_error_pct``); 0 gives SYSTEM.md 7's
        error relative to energy so far [1].
    mass_half_share, battery_only_half_share, aux_half_share : float
        (issue 8) The remainder's corrections (mass with drive-train data, mass on battery
        power alone, aux gain) move it away from the normative remainder with weight
        x^2 / (x^2 + h^2), x = the reference energy so far the filter has learned from as a
        share of the trip's; h is this value: the share at which the evidence weighs as
        much as the normative estimate (the trip's prior: the departure prior's mass and
        gain). 0 trusts the filters fully (before issue 8). The battery-only value comes
        from ``benchmarks/battery_only.py`` (BT, 10 and 1 Hz). With drive-train data
        (mass and aux 0.7, before 0: the ramps below alone) h = sigma_e / (sigma_theta
        psi_tot) read on line 401 seed 11: the trip-to-trip spread of the final mass and
        gain is 3.3 / 4.4 %, the filters' reading at 10-75 % of the trip lies 5.5-2.4 % /
        19-2.3 % from it, h 0.2-0.6 / 0.35-0.45. Chosen among 0.3 / 0.5 / 0.7 (and mass 0.5,
        aux 0.8) with ``benchmarks/battery_only.py --faults none`` on line 401 seeds 3, 7,
        11 (7 also at 1 Hz), BT seed 8 and CNS-130 seeds 7, 8: guarantee failures 7 -> 0;
        held out (401 seed 13 at 10 and 1 Hz, BT seed 12) 7 -> 0; ``make demo`` scenario
        3 forecast at 10 / 25 / 50 % 4.13 / 4.04 / 3.32 -> 3.76 / 3.14 / 3.08 % [1].
    mass_ramp_from_share, mass_ramp_to_share, aux_ramp_from_share, aux_ramp_to_share : float
        (issue 8) With drive-train data a correction of the remainder (mass, aux gain)
        also waits for a minimum of evidence: its weight is multiplied by 0 up to the
        ``*_from`` share of the trip's reference energy learned from, rising linearly to
        1 at the ``*_to`` share (``to`` = 0: no ramp; ``from`` = ``to``: a step). Tuned
        with ``benchmarks/battery_only.py`` on the last day of 3 buses x 4 days of line
        401 (seeds 3, 7, 11; 7 also at 1 Hz), BT (seed 8) and CNS-130-A (seed 7) with
        drive-train data, and on ``make demo``'s scenario 1 (mass 0.05-0.15, aux 0.1-0.2):
        guarantee failures (direction, point, mean or worst trip worse than pre-trip)
        15 -> 5, mean 10 % forecast error 6.9 -> 5.1 %, 25-90 % unchanged (the corrections
        are fully trusted there); make demo's figures no worse. Aux 0.05-0.3 gave 4
        failures but make demo's scenario 2 at 25 % 4.61 -> 4.64 % [1].
    interval_low_pct, interval_high_pct : tuple of float
        (issue 12 point 6) The 90 % interval of every projection: the 5 % and 95 %
        quantiles of past trips' error of the projection in % of the trip's normative
        energy, (final measured energy - projected) / |normative|, at progress 0, 0.1, ...,
        1.0 (:data:`INTERVAL_POINTS` values, linear in between). ``projected_low_kwh`` =
        projected + |normative| * low / 100 - z * s, ``projected_high_kwh`` = projected +
        |normative| * high / 100 + z * s, s the
        filters' standard deviation of the remainder
        (:func:`busenergy.engine.interval.projection_interval`). Calibrated on training
        trips by ``busenergy evaluate`` (``interval.json``;
        :func:`busenergy.evaluate.interval.calibrate_interval`) [%].
    interval_filter_z : float
        (issue 12 point 6) z above: how many of the filters' standard deviations (the
        mass and aux-gain variances P times the remaining reference integrals) widen the
        interval beyond the past trips' spread; 0 uses the spread alone [1].
    interval_learned : bool
        (issue 12 point 6) True: each route's tables are learned from the trips the engine
        itself scored (:class:`busenergy.engine.interval.IntervalBook`, kept in the store,
        recalibrated as trips end); ``interval_low_pct``/``interval_high_pct`` are the
        band until a route has ``interval_min_trips`` trips. False: those tables for every
        trip, flagged calibrated (``--interval FILE`` loads them from ``interval.json``).
    interval_window_trips, interval_min_trips : int
        (issue 12 point 6) A route's last trips kept for its tables (memory per route:
        this many x 11 errors), and the trips it needs before they replace the default [1].
    interval_adapt_rate : float
        (issue 12 point 6) Step per trip of each point's adaptive coverage level
        (adaptive conformal inference): +rate x 0.9 after a trip outside the band, -rate
        x 0.1 after one inside, within 0.5-0.995; 0 keeps the level at 90 % [1]. 0.1
        chosen on tuning runs not used for the reported figures (401 January seed 21 ->
        July seed 22, BT January seed 31 -> April seed 32; offline replay of the learned
        windows: mean distance of coverage from 85-95 % over 6 points 0.008 at 0.1 vs
        0.015 at 0.05 and 0.018 at 0, differences of one or two trips in 24; the window
        size 30 or 60 and a running bias
        (``interval_bias_rate`` 0.1-0.3) did not help).
    interval_bias_rate : float
        (issue 12 point 6) The band is centred on a running mean of the route's recent
        errors at each point (each new trip weighs this much; the window keeps residuals
        from it), so a shift of the days (season, load) moves the band within a few trips;
        0 centres it on the window's errors alone [1].
    prior_recent_share, prior_mass_tau_s, prior_aux_tau_s : float
        (issue 12) Each trip's filters start from the vehicle's recent state
        (:mod:`busenergy.engine.prior`): the last complete trip's deviation of mass (as a
        ratio to its route's reference mass) and aux gain from the reference, times
        ``share * exp(-gap / tau)``, gap = time between that trip's end and this
        departure. The trip's first projection is the estimate from these starting
        values; ``normative_kwh`` stays the source's (unladen mass, gain 1).
        Share 0 is the source's start (unladen mass, gain 1). Chosen with
        ``benchmarks/bench_departure.py`` on line 401 seed 3 (shares 0 / 0.5 / 0.8: mean
        error of the pre-trip estimate from these starting values 7.9 / 5.5 / 4.7 %, at
        10 % 4.96 / 4.44 / 4.55 %, from 25 % on
        unchanged) and checked on held-out cases (401 and BT, seeds 11 and 5; 401 seed 21
        trained in January, evaluated in July): README, "At departure". On battery power
        alone nothing is carried (:func:`busenergy.engine.prior.recent_after_trip`)
        [1], [s], [s].
    battery_only_split : bool
        (issue 8) On battery power alone, split auxiliary from drive energy at the
        standstills (:mod:`busenergy.engine.split`): the trip recorder (and so the
        profiles built from battery-only trips) keeps a drive and an aux part, the mass
        filter learns from battery - aux, the aux gain from standstills (bounded like the
        mass, by ``battery_only_half_share`` of the reference aux seen standing). Off by
        default: on BT (seed 8) it lowers the pre-trip error (the profiles learn better)
        more than the early forecast error, so issue 8's guarantee (forecast no worse
        than pre-trip) fails at 10 and 25 % (``benchmarks/battery_only.py --split``).
        Ignored with drive-train data.
    context_profiles : bool
        (issue 12 points 4 and 5) Start each trip from its context: the route's context
        model (fitted at ``profile build``, :mod:`busenergy.profiles.context`) gives the
        aux gain's and the mass's references at the current ambient temperature and the
        departure's time-of-day band and day type, and the pace of the remaining running
        time (:func:`busenergy.engine.context.start_prior`); the departure prior carries
        the last trip's deviations from those references. A route whose base profile has
        no context model, a bus that has reported no ``ambient_temperature`` yet, or
        telemetry on battery power alone (as for the departure prior: there issue 8's
        guarantee failed at 10 % on BT, 6.90 vs 6.72 % pre-trip) starts trips exactly as
        without it. ``normative_kwh`` stays the source's. On by
        default: on held-out days (``benchmarks/bench_context.py``, 8 cases of lines 401,
        BT and CNS-130, other seeds, dates and seasons than any choice was made on) the
        error at departure fell 6.10 -> 4.69 % and 5.77 -> 4.71 % (with the departure
        prior, against it alone), at 10 % 5.01 -> 4.67 and 5.10 -> 4.76 %, from 25 % on
        within 0.02 points; docs/context.md.
    path_matching : bool
        (issue 12 point 8) Follow each trip along its route's reference path (the routes
        file's ``polyline``; :mod:`busenergy.routes.paths`): recognise the route from
        the GPS track when the ``route_id`` column is empty, unknown or wrong (every route's
        start zone is a candidate, the scheduled ones first; candidates that share the
        departure are told apart by which path the bus keeps to), and flag a diversion
        (the trip's distance progress freezes at the last on-path point, energy is
        integrated on, the remainder's auxiliary part follows time; on rejoining, progress
        resumes from where the bus rejoined). Routes without a ``polyline`` behave as
        before. Off by default; the batch kernel does not reproduce it (replay falls back
        to the per-sample engine with a notice).
    path_on_m, path_off_m, path_off_after_m : float
        (issue 12 point 8) Within ``path_on_m`` of the path the bus is on it (rejoining);
        farther than ``path_off_m`` over ``path_off_after_m`` of odometer it has left it
        [m], [m], [m].
    diversion_max_m, diversion_max_s : float
        (issue 12 point 8) A diverted trip that has driven this far, or this long, since
        its last on-path point without rejoining is not coming back: it ends as abandoned,
        flagged ``left_route`` and ``diverted`` [m], [s].
    recognise_within_m : float
        (issue 12 point 8) Candidate routes sharing the departure are compared over at most
        this much of the trip; when several still fit (their paths have not split), the
        trip keeps the first (scheduled) one, flagged ``route_ambiguous`` [m].
    bellow_mass : bool
        (issue 12 point 2, MR-7) The load at departure from the bellow pressures
        (``bellow_front``/``rear``/``middle``; :mod:`busenergy.estimators.bellows`): the
        pressure over the last ``bellow_window_s`` before departure, turned into a mass
        with the vehicle's calibration (learned from its past trips' final drive-train
        mass estimates, once it has ``bellow_min_trips`` of them), is a second measurement
        of the mass filter at departure (``kalman.measure`` against the prior, whose
        variance is the spread of the vehicle's past trip masses): the trip's starting
        mass, so its pre-trip estimate, follows the load. A trip whose bellow signal is
        unusable is flagged ``bellows_unusable``, a drift found (and the trips while the
        calibration is learned again) ``bellow_drift``; both are left to the prior.
        Telemetry without bellow columns runs exactly as with it off. Per-sample engine
        only: the batch path falls back to it (notice). Off by default (see README
        "Load at departure: the bellows").
    bellow_window_s : float
        (issue 12 point 2) Length of the departure window the pressure is taken over [s].
    bellow_min_trips : int
        (issue 12 point 2) Trips a vehicle's calibration needs before it is used [1].
    """

    estimator: str = "kalman"
    projection: str = "remainder"
    learning: bool = True
    update_history_trips: int = DEFAULT_UPDATE_HISTORY_TRIPS
    mass_update_after_m: float = 100.0
    nominal_dt_s: float = 0.1
    gap_s: float = 1.0
    gap_factor: float = 5.0
    power_sampling: str = "instant"
    max_gap_s: float = 300.0
    abandon_distance_factor: float = 1.5
    abandon_distance_margin_m: float = 1000.0
    abandon_time_factor: float = 3.0
    abandon_time_margin_s: float = 900.0
    unprofiled_max_distance_m: float = 2_000_000.0
    unprofiled_max_duration_s: float = 24.0 * 3600.0
    stand_speed_m_s: float = 0.3
    move_speed_m_s: float = 1.0
    record_step_m: float = 10.0
    record_every_s: float = 5.0
    check_after_samples: int = 10
    error_limit_pct: float = 20.0
    reliability_limit_pct: float = 80.0
    reliability_floor_share: float = 1.0
    mass_half_share: float = 0.7
    battery_only_half_share: float = 0.8
    aux_half_share: float = 0.7
    mass_ramp_from_share: float = 0.05
    mass_ramp_to_share: float = 0.15
    aux_ramp_from_share: float = 0.1
    aux_ramp_to_share: float = 0.2
    interval_low_pct: tuple[float, ...] = DEFAULT_INTERVAL_LOW_PCT
    interval_high_pct: tuple[float, ...] = DEFAULT_INTERVAL_HIGH_PCT
    interval_filter_z: float = 0.0
    interval_learned: bool = True
    interval_window_trips: int = 60
    interval_min_trips: int = 10
    interval_adapt_rate: float = 0.1
    interval_bias_rate: float = 0.0
    prior_recent_share: float = 0.8
    prior_mass_tau_s: float = 3600.0
    prior_aux_tau_s: float = 3600.0
    battery_only_split: bool = False
    context_profiles: bool = True
    path_matching: bool = False
    path_on_m: float = 30.0
    path_off_m: float = 60.0
    path_off_after_m: float = 60.0
    diversion_max_m: float = 5000.0
    diversion_max_s: float = 1200.0
    recognise_within_m: float = 3000.0
    bellow_mass: bool = False
    bellow_window_s: float = 20.0
    bellow_min_trips: int = 8

    def __post_init__(self) -> None:
        for name in ("interval_low_pct", "interval_high_pct"):
            # from_dict hands lists (JSON): one accepted type per field, a tuple of floats
            value = tuple(float(v) for v in getattr(self, name))
            object.__setattr__(self, name, value)
            if len(value) != INTERVAL_POINTS or not all(math.isfinite(v) for v in value):
                raise InputError(
                    f"engine setting {name} must hold {INTERVAL_POINTS} finite values (progress "
                    f"0, 0.1, ..., 1), got {list(value)}"
                )
        if any(
            lo > hi for lo, hi in zip(self.interval_low_pct, self.interval_high_pct, strict=True)
        ):
            raise InputError("interval_low_pct must not exceed interval_high_pct at any point")
        if not (math.isfinite(self.interval_filter_z) and self.interval_filter_z >= 0.0):
            raise InputError(
                f"engine setting interval_filter_z must be finite and >= 0, got "
                f"{self.interval_filter_z}"
            )
        if not (1 <= self.interval_min_trips <= self.interval_window_trips):
            raise InputError(
                "engine settings need 1 <= interval_min_trips <= interval_window_trips, got "
                f"{self.interval_min_trips} and {self.interval_window_trips}"
            )
        if not (math.isfinite(self.interval_adapt_rate) and 0.0 <= self.interval_adapt_rate < 1.0):
            raise InputError(
                f"engine setting interval_adapt_rate must be in [0, 1), got "
                f"{self.interval_adapt_rate}"
            )
        if not (math.isfinite(self.interval_bias_rate) and 0.0 <= self.interval_bias_rate <= 1.0):
            raise InputError(
                f"engine setting interval_bias_rate must be in [0, 1], got "
                f"{self.interval_bias_rate}"
            )
        if self.estimator not in ESTIMATOR_NAMES:
            raise InputError(
                f"unknown estimator {self.estimator!r}; choose one of {', '.join(ESTIMATOR_NAMES)}"
            )
        if self.projection not in PROJECTIONS:
            raise InputError(
                f"unknown projection {self.projection!r}; choose one of {', '.join(PROJECTIONS)}"
            )
        if self.power_sampling not in POWER_SAMPLING:
            raise InputError(
                f"unknown power sampling {self.power_sampling!r}; choose one of "
                f"{', '.join(POWER_SAMPLING)}"
            )
        if self.gap_factor < 1.0:
            raise InputError(f"gap_factor must be >= 1, got {self.gap_factor}")
        if self.record_step_m < 0 or self.record_every_s < 0:
            raise InputError("record_step_m and record_every_s must be >= 0 (0: every sample)")
        positive = (
            "nominal_dt_s",
            "gap_s",
            "gap_factor",
            "max_gap_s",
            "abandon_distance_factor",
            "abandon_time_factor",
            "move_speed_m_s",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise InputError(f"engine setting {name} must be > 0, got {getattr(self, name)}")
        if self.stand_speed_m_s >= self.move_speed_m_s:
            raise InputError("stand_speed_m_s must be below move_speed_m_s")
        if self.update_history_trips < 0:
            raise InputError("update_history_trips must be >= 0")
        for name in (
            "mass_half_share",
            "battery_only_half_share",
            "aux_half_share",
            "reliability_floor_share",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InputError(f"engine setting {name} must be finite and >= 0, got {value}")
        for name in ("mass", "aux"):
            lo = getattr(self, f"{name}_ramp_from_share")
            hi = getattr(self, f"{name}_ramp_to_share")
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi <= 1.0):
                raise InputError(
                    f"engine settings {name}_ramp_from_share and {name}_ramp_to_share must "
                    f"satisfy 0 <= from <= to <= 1, got {lo} and {hi}"
                )
        if not isinstance(self.battery_only_split, bool):
            raise InputError(
                f"engine setting battery_only_split must be true or false, got "
                f"{self.battery_only_split!r}"
            )
        if not isinstance(self.context_profiles, bool):
            raise InputError(
                f"engine setting context_profiles must be true or false, got "
                f"{self.context_profiles!r}"
            )
        if not isinstance(self.path_matching, bool):
            raise InputError(
                f"engine setting path_matching must be true or false, got {self.path_matching!r}"
            )
        for name in (
            "path_on_m",
            "path_off_m",
            "path_off_after_m",
            "diversion_max_m",
            "diversion_max_s",
            "recognise_within_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"engine setting {name} must be finite and > 0, got {value}")
        if self.path_on_m > self.path_off_m:
            raise InputError(
                f"engine setting path_on_m ({self.path_on_m}) must not exceed path_off_m "
                f"({self.path_off_m})"
            )
        if not isinstance(self.bellow_mass, bool):
            raise InputError(
                f"engine setting bellow_mass must be true or false, got {self.bellow_mass!r}"
            )
        if not (math.isfinite(self.bellow_window_s) and 1.0 <= self.bellow_window_s <= 600.0):
            raise InputError(
                f"engine setting bellow_window_s must be within 1..600 s, got "
                f"{self.bellow_window_s}"
            )
        if not (isinstance(self.bellow_min_trips, int) and 3 <= self.bellow_min_trips <= 60):
            raise InputError(
                f"engine setting bellow_min_trips must be an int within 3..60, got "
                f"{self.bellow_min_trips!r}"
            )
        if self.max_gap_s < self.gap_s:
            raise InputError("max_gap_s must be >= gap_s")
        if not (math.isfinite(self.prior_recent_share) and 0.0 <= self.prior_recent_share <= 1.0):
            raise InputError(
                f"engine setting prior_recent_share must be within 0..1 (0: off), got "
                f"{self.prior_recent_share}"
            )
        for name in ("prior_mass_tau_s", "prior_aux_tau_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"engine setting {name} must be finite and > 0 [s], got {value}")

    def prior_params(self) -> PriorParams:
        """The departure prior's parameters (:mod:`busenergy.engine.prior`)."""
        return PriorParams(self.prior_recent_share, self.prior_mass_tau_s, self.prior_aux_tau_s)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EngineSettings:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming the valid ones."""
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - names)
        if unknown:
            raise InputError(
                f"unknown engine settings: {', '.join(unknown)}; valid: {', '.join(sorted(names))}"
            )
        return cls(**data)

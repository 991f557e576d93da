"""System checks of SYSTEM.md 9, as bits of the ``checks`` column of the predictions.

A set bit means the check passed at that sample. ``check_names(mask)`` lists the failed.
"""

from __future__ import annotations

CAN_OK = 1 << 0  # power values present, interval within 0.5-2x the feed's own typical one
PREPROCESS_OK = 1 << 1  # the sample needed no repair (no held GPS, no missing power)
ESTIMATION_ACTIVE = 1 << 2  # a trip is being estimated
DRIVE_OK = 1 << 3  # drive-train estimate within the error limit (after the first loops)
AUX_OK = 1 << 4  # auxiliary estimate within the error limit
TOTAL_OK = 1 << 5  # total estimate within the error limit
RELIABILITY_OK = 1 << 6  # reliability above its limit
#: the trip's RCI profile exists and is healthy, and no newer profile of its route was passed
#: over as corrupt or unhealthy (a trip without a profile has no predictions at all)
PROFILE_OK = 1 << 7
#: a prediction was produced for this sample and its values are finite; the engine cannot
#: know whether a transport delivered it (an output layer that knows may clear the bit)
OUTPUT_OK = 1 << 8
#: (issue 12 point 8) the bus is on its route's reference path, or the route has none to
#: compare with (or path matching is off); cleared while a diversion is flagged
ON_PATH_OK = 1 << 9
#: (issue 12 point 8) the trip's route is certain: no other candidate route still fits the
#: track (cleared while routes that share the departure have not split yet)
ROUTE_OK = 1 << 10
#: (issue 12 point 6) the 90 % interval is calibrated: learned from at least
#: ``interval_min_trips`` past trips of the route, or loaded (``--interval FILE``); unset, the
#: trip carries the wide default band
INTERVAL_OK = 1 << 11

CHECKS: dict[str, int] = {
    "can_ok": CAN_OK,
    "preprocess_ok": PREPROCESS_OK,
    "estimation_active": ESTIMATION_ACTIVE,
    "drive_ok": DRIVE_OK,
    "aux_ok": AUX_OK,
    "total_ok": TOTAL_OK,
    "reliability_ok": RELIABILITY_OK,
    "profile_ok": PROFILE_OK,
    "output_ok": OUTPUT_OK,
    "on_path_ok": ON_PATH_OK,
    "route_ok": ROUTE_OK,
    "interval_ok": INTERVAL_OK,
}


def failed_checks(mask: int) -> list[str]:
    """Names of the checks whose bit is not set in ``mask``."""
    return [name for name, bit in CHECKS.items() if not mask & bit]


def passed_checks(mask: int) -> list[str]:
    """Names of the checks whose bit is set in ``mask``."""
    return [name for name, bit in CHECKS.items() if mask & bit]

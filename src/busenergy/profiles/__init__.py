"""Route profiles: the profile type, energy-conserving resampling, building and averaging."""

from __future__ import annotations

from busenergy.profiles.build import (
    DEFAULT_STEP_BOUNDS_M,
    UPDATED_GRID_STEP_M,
    BaseProfileResult,
    RmseCurve,
    TripFacts,
    TripRecord,
    average_profiles,
    build_base_profile,
    build_base_profile_streaming,
    default_grid_step_m,
    distance_grid,
    rmse_curve,
    trip_profile,
    updated_profile,
)
from busenergy.profiles.profile import PROFILE_KINDS, PROFILE_UNITS, ProfileLookup, RouteProfile
from busenergy.profiles.resample import (
    first_reach,
    increments_on_grid,
    interp_state,
    resample_cumulative,
    unique_x,
)
from busenergy.profiles.spill import TripSpill

__all__ = [
    "DEFAULT_STEP_BOUNDS_M",
    "PROFILE_KINDS",
    "PROFILE_UNITS",
    "UPDATED_GRID_STEP_M",
    "BaseProfileResult",
    "ProfileLookup",
    "RmseCurve",
    "RouteProfile",
    "TripFacts",
    "TripRecord",
    "TripSpill",
    "average_profiles",
    "build_base_profile",
    "build_base_profile_streaming",
    "default_grid_step_m",
    "distance_grid",
    "first_reach",
    "increments_on_grid",
    "interp_state",
    "resample_cumulative",
    "rmse_curve",
    "trip_profile",
    "unique_x",
    "updated_profile",
]

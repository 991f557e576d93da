"""Scalar Kalman filter with a random-walk parameter (SYSTEM.md 6).

Model: theta(k) = theta(k-1) + w(k), Var w = R1 * dt_scale; y(k) = psi(k) theta(k) + e(k),
Var e = R2. The source's equations::

    Q(k)     = P(k-1) / (R2 + psi(k) P(k-1) psi(k))
    K(k)     = Q(k) psi(k)
    theta(k) = theta(k-1) + K(k) (y(k) - psi(k) theta(k-1))
    P(k)     = P(k-1) + R1 - P(k-1) psi(k) psi(k) P(k-1) / (R2 + psi(k) P(k-1) psi(k))

The covariance is computed in the algebraically equal, positive-by-construction form
``P(k) = P(k-1) * (R2 / (R2 + psi P psi)) + R1 * dt_scale``: a product of non-negative
factors plus a non-negative term, so P can neither go negative through cancellation nor
overflow (``R2 / (R2 + psi P psi) <= 1``).

Units (the source's scaling, which the tuning values depend on): y in kWh; for the drive
train psi in kWh/kg (reference cumulative RCI ds / 3.6e6) and theta = mass in kg, so R2 is
in kWh^2 and R1 in kg^2 per 0.1 s sample; for the auxiliaries psi is the reference aux
energy in kWh and theta = gain n (1 = as the reference), R1 in 1 per 0.1 s sample.
``dt_scale = dt / 0.1 s`` scales R1 to the actual sample interval, so 20 Hz data does not
double the process noise per second.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from busenergy.errors import InputError
from busenergy.estimators.base import ScalarState, Stepper, Update, check_step_inputs


@dataclass(frozen=True)
class KalmanParams:
    """Tuning of the scalar random-walk Kalman filter.

    Attributes
    ----------
    r1 : float
        Random-walk (process) noise variance of theta per 0.1 s sample, >= 0
        [kg^2 for the drive train, 1 for the aux gain].
    r2 : float
        Measurement noise variance of y, > 0 [kWh^2].
    """

    r1: float
    r2: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.r1) and self.r1 >= 0.0):
            raise InputError(f"KalmanParams: r1 must be finite and >= 0, got {self.r1!r}")
        if not (math.isfinite(self.r2) and self.r2 > 0.0):
            raise InputError(f"KalmanParams: r2 must be finite and > 0, got {self.r2!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> KalmanParams:
        """Inverse of :meth:`to_dict`."""
        return cls(r1=float(data["r1"]), r2=float(data.get("r2", 1.0)))


#: Drive-train channel (source's value): y in kWh, psi in kWh/kg, theta = mass in kg;
#: R1 = 2.5e3 kg^2 per 0.1 s sample (10 Hz), R2 = 1 kWh^2.
DRIVE_KALMAN = KalmanParams(r1=2.5e3)

#: Auxiliary channel (source's value): y and psi (reference aux energy) in kWh,
#: theta = aux gain n [1] (1 = as the reference); R1 = 1e-5 per 0.1 s sample, R2 = 1 kWh^2.
AUX_KALMAN = KalmanParams(r1=1e-5)


def update(
    state: ScalarState, psi: float, y: float, params: KalmanParams, dt_scale: float = 1.0
) -> Update:
    """One Kalman measurement update plus random-walk time update.

    Parameters
    ----------
    state : ScalarState
        Previous estimate and covariance [kg, kg^2 or 1, 1].
    psi : float
        Regressor at this sample [kWh/kg or kWh].
    y : float
        Measurement at this sample [kWh].
    params : KalmanParams
        R1 and R2 [kg^2 or 1, kWh^2].
    dt_scale : float
        Sample interval / 0.1 s; scales R1 [1].

    Returns
    -------
    Update
        New state, innovation ``y - psi theta_prev`` and gain ``K`` [kg or 1, kWh, kg/kWh].

    Raises
    ------
    InputError
        If an input is not finite, P < 0 or dt_scale < 0.
    """
    check_step_inputs(state, psi, y, dt_scale)
    theta, p = state
    r2 = params.r2
    denom = r2 + psi * p * psi
    q = p / denom
    k = q * psi
    innovation = y - psi * theta
    p_new = p * (r2 / denom) + params.r1 * dt_scale
    return Update(ScalarState(theta + k * innovation, p_new), innovation, k)


def measure(state: ScalarState, z: float, r: float) -> Update:
    """A direct measurement of theta: ``z = theta + v``, ``Var v = r`` (H = 1, no time update).

    Issue 12 point 2: the mass from the bellows (:func:`busenergy.estimators.bellows.
    bellow_mass`) as a second measurement of the drive-train filter's mass. The standard
    scalar update ``K = P / (P + r)``, ``theta += K (z - theta)``, ``P = P r / (P + r)``
    (the positive-by-construction form, as :func:`update`).

    Parameters
    ----------
    state : ScalarState
        Estimate and covariance before [kg, kg^2].
    z : float
        The measurement [kg].
    r : float
        Its variance, > 0 [kg^2].

    Returns
    -------
    Update
        New state, innovation ``z - theta`` and gain ``K`` [kg, kg, 1]. A measurement that
        is not finite, or a variance that is not finite and > 0, leaves the state as it is
        (gain 0): bad input is data, not a crash.
    """
    theta, p = state
    if not (math.isfinite(z) and math.isfinite(r) and r > 0.0):
        return Update(state, math.nan, 0.0)
    check_step_inputs(state, 1.0, z, 1.0)
    k = p / (p + r)
    innovation = z - theta
    return Update(ScalarState(theta + k * innovation, p * (r / (p + r))), innovation, k)


def make_stepper(params: KalmanParams) -> Stepper:
    """Fast twin of :func:`update` for the engine's per-sample loop (no checks).

    Parameters
    ----------
    params : KalmanParams
        R1 and R2 [kg^2 or 1, kWh^2].

    Returns
    -------
    callable
        ``step(theta, p, psi, y, dt_scale) -> (theta, p)``, float arithmetic on locals
        only; agrees with :func:`update` to rounding [kg or 1, kg^2 or 1].
    """
    r1 = float(params.r1)
    r2 = float(params.r2)

    def step(theta: float, p: float, psi: float, y: float, dt_scale: float) -> tuple[float, float]:
        denom = r2 + psi * p * psi
        k = (p / denom) * psi
        return theta + k * (y - psi * theta), p * (r2 / denom) + r1 * dt_scale

    return step

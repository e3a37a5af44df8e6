"""The measurement noise R of a class, from its detections' residuals against the ground truth.

R is diagonal in this tracker (:class:`immmot.filter.motion.MeasurementNoise`): one standard deviation
per component, x and y sharing ``std_xy``. Each is estimated robustly, as the scale of the residuals
around their median:

    sigma = 1.4826 * median(|r - median(r)|)

(the normal distribution's standard deviation from the median absolute deviation, 1.4826 =
1 / Phi^-1(3/4)), so that the few wrong matches a 2 m gate lets through and the heavy tails of a
real detector (a box on the wrong side of a car, a two-sweep velocity at low speed) do not set
the Gaussian the filter assumes. ``std_xy`` pools the x and y residuals.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from immmot.filter.motion import MeasurementNoise

MAD_TO_STD = 1.482602218505602
"""1 / Phi^-1(3/4): the standard deviation of a normal distribution per unit of its median absolute deviation."""

MIN_MATCHES = 30
"""Fewer matched detections than this: the class keeps its R (too few to estimate from)."""

FLOOR = 1e-3
"""Smallest standard deviation written (m, m/s, rad): a residual of exact zeros (a detector that copies a
size) would otherwise give R = 0, which the filter cannot invert."""


def robust_std(r: np.ndarray) -> float:
    """``1.4826 * median(|r - median(r)|)`` of the finite values, at least :data:`FLOOR`."""
    r = np.asarray(r, float)
    r = r[np.isfinite(r)]
    if not len(r):
        return float("nan")
    return max(FLOOR, float(MAD_TO_STD * np.median(np.abs(r - np.median(r)))))


@dataclass(frozen=True)
class MeasurementFit:
    """The fitted noise of one class and what it rests on (``matches``; ``kept`` when too few)."""

    noise: MeasurementNoise
    matches: int
    kept: bool  # the base's values kept (fewer than MIN_MATCHES matches)
    bias: tuple[float, ...]  # median residual per component (x y z w l h vx vy yaw)


def fit_measurement(r: np.ndarray, base: MeasurementNoise) -> MeasurementFit:
    """R of one class from its residuals ``r (K, 9)`` (:class:`immmot.fit.tracks.Residuals`); the velocity
    std only where the class measures velocity (``base.velocity``) and the residuals have it."""
    r = np.asarray(r, float)
    K = len(r)
    bias = tuple(float(np.nanmedian(r[:, i])) if K else float("nan") for i in range(9))
    if K < MIN_MATCHES:
        return MeasurementFit(base, K, True, bias)
    xy = np.concatenate([r[:, 0], r[:, 1]])
    vals = {"std_xy": robust_std(xy), "std_z": robust_std(r[:, 2]), "std_w": robust_std(r[:, 3]),
            "std_l": robust_std(r[:, 4]), "std_h": robust_std(r[:, 5]), "std_theta": robust_std(r[:, 8])}
    if base.velocity and np.isfinite(r[:, 6:8]).sum() >= 2 * MIN_MATCHES:
        vals["std_vxy"] = robust_std(np.concatenate([r[:, 6], r[:, 7]]))
    vals = {k: v for k, v in vals.items() if np.isfinite(v)}
    return MeasurementFit(dataclasses.replace(base, **vals), K, False, bias)

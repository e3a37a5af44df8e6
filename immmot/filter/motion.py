"""Motion models CV, CA, CTRV, CTRA on the one unified 14-D state, batched over tracks.

Every model maps the same state ``x = [x, y, z, w, l, h, vx, vy, vz, ax, ay, az, theta, omega]``
(:mod:`immmot.state`) to the same state; nothing is converted between per-model state
vectors, so IMM mixing never loses information or pads covariances.

Dynamics over one step of length ``dt`` (``R(phi)`` the 2-D rotation, ``J = R(pi/2)``, ``phi = omega dt``)::

    CV    p += v dt                    v' = v          a' = 0    theta' = theta            omega' = 0
    CA    p += v dt + a dt^2/2         v' = v + a dt   a' = a    theta' = theta            omega' = 0
    CTRV  p_xy += A v_xy               v_xy' = R v_xy  a' = 0    theta' = theta + omega dt  omega' = omega
    CTRA  p_xy += A v_xy + B a_xy      v_xy' = R (v_xy + a_xy dt)  a_xy' = R a_xy   theta' = theta + omega dt

    A = int_0^dt R(omega s) ds     = dt   (c0(phi) I + s0(phi) J)
    B = int_0^dt s R(omega s) ds   = dt^2 (c1(phi) I + s1(phi) J)
    c_n(phi) = int_0^1 u^n cos(phi u) du,   s_n(phi) = int_0^1 u^n sin(phi u) du
    (closed forms: c0 = sin(phi)/phi, s0 = (1 - cos(phi))/phi, c1 = sin/phi + (cos - 1)/phi^2, ...)

In code the (x, y) pairs are complex numbers: ``J`` is a multiplication by ``i``, ``R(phi)``
by ``exp(i phi)`` and ``c_n I + s_n J`` by ``E_n = c_n + i s_n = int_0^1 u^n exp(i phi u) du``.

CTRA is the solution of ``dv/ds = omega J v + a``, ``da/ds = omega J a``: the acceleration is
fixed in the frame that turns with the target (``v(s) = R(omega s)(v0 + a0 s)``), so with
``a`` along ``v`` it is the classic constant-turn-rate-and-acceleration motion. In ``z`` the
turn-free motion applies: CV and CTRV move ``z`` with constant ``vz`` (``az -> 0``), CA and
CTRA with constant ``az``. Sizes ``w, l, h`` are constant (random walk through Q).

Why CV maps ``a`` and ``omega`` to 0 (and CA / CTRV do the same for the component they do not
model): the hypothesis "the target moves at constant velocity" says the acceleration and turn
rate *are* zero, so the model's estimate of them is zero; keeping stale values would let a
model carry, and mix back into the others, quantities its own dynamics ignore. Their variance
is reset to the class prior (``std_acc``, ``std_acc_z``, ``std_omega``; the prior of a newborn
track), uncorrelated: the model knows nothing about them beyond the prior, P stays positive
definite, and mixing into CA / CTRV / CTRA gets a proper (if vague) contribution. This reset
is part of Q and does not depend on ``dt``.

Process noise (continuous-time white noise, discretised exactly for the straight-line
motion, ``Q = int_0^dt g(u) q g(u)^T du`` with ``g(u)`` the response after ``u`` seconds to
an impulse of the noise):

* CV / CTRV: white-noise acceleration, PSD ``q_acc`` per horizontal axis, ``q_acc_z`` in z:
  ``[[dt^3/3, dt^2/2], [dt^2/2, dt]] q`` on (p, v).
* CA / CTRA: white-noise jerk, PSD ``q_jerk`` / ``q_jerk_z``:
  ``[[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]] q`` on (p, v, a).
* CTRV / CTRA: turn-rate random walk, PSD ``q_omega``. An impulse in omega ``u`` seconds
  before the end of the step has, by the end (linearised about the straight line), moved
  ``theta`` by ``u``, the velocity by ``J v1 u``, the acceleration by ``J a u`` and the position
  by ``J (v1 u^2/2 - a u^3/6)``, where ``v1 = v + a dt`` is the velocity at the end of the
  step (``a = 0`` for CTRV). So the turn-rate noise also widens the lateral uncertainty in
  proportion to the speed. ``g`` is polynomial in ``u`` and ``Q = q_omega C^T Hm C`` with
  ``Hm_kl = dt^(k+l+1)/(k+l+1)``.
* all: yaw random walk ``q_yaw`` (box-yaw jitter not explained by omega), size random walk
  ``q_size``.

The rotation of the injected translational noise within one step is neglected (it changes
only the p-v cross terms, by O(omega dt)); every Q is a sum of Gram matrices, hence PSD.

Straight-line limit: for ``|phi| < PHI_SERIES`` the ``E_n`` (and their derivatives, which
the Jacobian's omega column needs: ``dE_n/dphi = i E_{n+1}``) come from their Taylor series
(16 terms, truncation < 1e-20 there), above it from the closed form, so f and the Jacobian
are free of 0/0 and continuous across the threshold to rounding error.

Measurement: ``z = x[MEAS_IDX]`` (H is a selection).

Per-model noise: every model of a class has its own Q (its row of ``q (T, M, NQ)``), R and newborn P
(``motion.classes.<class>.models.<model>``, :meth:`immmot.config.tree.ClassMotion.model_noise`); by default
they are the class's. The sizes are one filter per track shared by every model, so their Q (``q_size``),
R and P stay the class's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache
from typing import Sequence

import numpy as np

from immmot.config import defaults as _defaults
from immmot.config.yamlio import check_range
from immmot.state import (
    AX, AY, AZ, H, L, MEAS_DIM, MEAS_IDX, MODEL_INDEX, MODEL_NAMES, OMEGA, STATE_DIM, THETA,
    VX, VY, VZ, W, X, Y, Z,
)

# --------------------------------------------------------------------------- config


@dataclass(frozen=True, kw_only=True)
class MotionNoise:
    """Process-noise parameters of one class, or of one model of a class (continuous-time PSDs and priors, SI
    units)."""

    q_acc: float = 0.5
    """Horizontal white-noise acceleration PSD per axis, m^2/s^3 (CV, CTRV)."""
    q_acc_z: float = 0.1
    """Vertical white-noise acceleration PSD, m^2/s^3 (CV, CTRV)."""
    q_jerk: float = 1.0
    """Horizontal white-noise jerk PSD per axis, m^2/s^5 (CA, CTRA)."""
    q_jerk_z: float = 0.1
    """Vertical white-noise jerk PSD, m^2/s^5 (CA, CTRA)."""
    q_omega: float = 0.05
    """Turn-rate random-walk PSD, rad^2/s^3 (CTRV, CTRA)."""
    q_yaw: float = 0.01
    """Yaw random-walk PSD, rad^2/s (all models)."""
    q_size: float = 0.01
    """Size (w, l, h) random-walk PSD, m^2/s (all models)."""
    std_acc: float = 2.0
    """Prior std of ax, ay, m/s^2: newborn tracks, and the reset under CV / CTRV."""
    std_acc_z: float = 0.3
    """Prior std of az, m/s^2: newborn tracks, and the reset under CV / CTRV."""
    std_omega: float = 0.3
    """Prior std of omega, rad/s: newborn tracks, and the reset under CV / CA."""
    std_vz: float = 0.3
    """Prior std of vz for newborn tracks (not measured), m/s."""

    def __post_init__(self) -> None:
        for f in fields(self):
            check_range(f.name, getattr(self, f.name), lo=0.0, lo_open=True)

    def as_array(self) -> np.ndarray:
        """The parameter vector in :data:`NOISE_PARAMS` order (PSDs and prior variances)."""
        return np.array([
            self.q_acc, self.q_acc_z, self.q_jerk, self.q_jerk_z, self.q_omega, self.q_yaw, self.q_size,
            self.std_acc ** 2, self.std_acc_z ** 2, self.std_omega ** 2,
        ])


NOISE_PARAMS: tuple[str, ...] = (
    "q_acc", "q_acc_z", "q_jerk", "q_jerk_z", "q_omega", "q_yaw", "q_size", "var_acc", "var_acc_z", "var_omega",
)
"""Columns of the noise arrays ``q (T, M, NQ)`` / ``q (T, NQ)`` taken by :func:`process_noise`."""
NQ = len(NOISE_PARAMS)
NOISE_INDEX: dict[str, int] = {name: i for i, name in enumerate(NOISE_PARAMS)}
"""Column of each of :data:`NOISE_PARAMS` in ``q (..., NQ)``."""


@dataclass(frozen=True, kw_only=True)
class MeasurementNoise:
    """Detector noise of one class, or of one model of a class (standard deviations): R, diagonal.

    ``velocity: false`` for detectors without a velocity (PointRCNN on KITTI, the AB3DMOT CenterPoint
    text files): vx, vy are then not measured — their variance in R is +inf, which the update treats
    as the exact limit (those rows drop out of the update and of the likelihood) — and ``std_vxy``
    is only the prior std of a newborn track's velocity (which starts at 0)."""

    std_xy: float = 0.25
    std_z: float = 0.15
    std_w: float = 0.10
    std_l: float = 0.25
    std_h: float = 0.10
    std_vxy: float = 0.4
    std_theta: float = 0.10
    velocity: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "velocity":
                check_range(f.name, getattr(self, f.name), lo=0.0, lo_open=True)

    def std(self) -> np.ndarray:
        """Standard deviations in measurement order ``[x, y, z, w, l, h, vx, vy, theta]`` (+inf for vx, vy
        without ``velocity``)."""
        v = self.std_vxy if self.velocity else math.inf
        return np.array([self.std_xy, self.std_xy, self.std_z, self.std_w, self.std_l, self.std_h, v, v,
                         self.std_theta])

    def R(self) -> np.ndarray:
        """Measurement covariance (9, 9), diagonal (+inf for an unmeasured velocity)."""
        return np.diag(self.std() ** 2)


def default_motion_noise(class_name: str) -> MotionNoise:
    """Default :class:`MotionNoise` of a tracking class (:data:`immmot.config.defaults.MOTION_NOISE`)."""
    return MotionNoise(**_defaults.MOTION_NOISE[_known(class_name)])


def default_measurement_noise(class_name: str) -> MeasurementNoise:
    """Default :class:`MeasurementNoise` of a tracking class (:data:`immmot.config.defaults.MEASUREMENT_NOISE`)."""
    return MeasurementNoise(**_defaults.MEASUREMENT_NOISE[_known(class_name)])


def _known(class_name: str) -> str:
    if class_name not in _defaults.MOTION_NOISE:
        raise KeyError(f"unknown tracking class {class_name!r}; expected one of "
                       f"{', '.join(sorted(_defaults.MOTION_NOISE))}")
    return class_name


def noise_table(noises: Sequence[MotionNoise]) -> np.ndarray:
    """Stack noise parameters ``(len(noises), NQ)``: one row per class (index it with the track labels), or per
    model slot (a class's ``(M, NQ)``)."""
    return np.stack([n.as_array() for n in noises])


def initial_covariance_diag(motion: MotionNoise, meas: MeasurementNoise) -> np.ndarray:
    """Diagonal (14,) of a newborn track's P: R for measured components, priors for the rest (and for vx, vy
    when the class has no measured velocity: ``std_vxy`` is then their prior std)."""
    d = np.zeros(STATE_DIM)
    d[MEAS_IDX] = meas.std() ** 2
    d[[VX, VY]] = meas.std_vxy ** 2  # measured: R; not measured: the prior of a velocity that starts at 0
    d[VZ] = motion.std_vz ** 2
    d[[AX, AY]] = motion.std_acc ** 2
    d[AZ] = motion.std_acc_z ** 2
    d[OMEGA] = motion.std_omega ** 2
    return d


# --------------------------------------------------------------------------- phi functions

PHI_SERIES = 0.3
"""Below this |omega dt| the turn integrals use their Taylor series."""
_NTERMS = 16  # truncation below PHI_SERIES: 0.3^16 / 16! / 17 < 1e-20


def _series_coeffs() -> np.ndarray:
    """(_NTERMS, 3) complex: E_n(phi) = sum_k phi^k i^k / (k! (n + k + 1))."""
    k = np.arange(_NTERMS)
    fact = np.array([math.factorial(i) for i in k], dtype=float)
    return np.stack([(1j ** k) / (fact * (n + k + 1)) for n in range(3)], axis=1)


_SERIES = _series_coeffs()
SERIES_RI = np.concatenate([_SERIES.real, _SERIES.imag], axis=1)
"""Taylor coefficients of E0, E1, E2 (real parts, then imaginary parts), ``(terms, 6)``: ``E_n = sum_k phi^k c_kn``."""


def turn_integrals(phi: np.ndarray) -> np.ndarray:
    """``[E0, E1, E2, exp(i phi)]`` stacked on a new first axis (complex).

    ``E_n(phi) = int_0^1 u^n exp(i phi u) du = c_n + i s_n``, so that
    ``int_0^dt s^n R(omega s) ds = dt^(n+1) (Re E_n I + Im E_n J)`` with ``phi = omega dt``.
    Closed form ``E0 = sin(phi/2)/(phi/2) exp(i phi/2)`` (no cancellation),
    ``E_n = (exp(i phi) - n E_{n-1}) / (i phi)``; Taylor series below :data:`PHI_SERIES`.
    """
    phi = np.asarray(phi, dtype=float)
    out = np.empty((4,) + phi.shape, dtype=complex)
    out[3] = np.exp(1j * phi)
    small = np.abs(phi) < PHI_SERIES
    all_small = bool(small.all())
    if not all_small:
        p = np.where(small, 1.0, phi)  # phi = 1 stands in where the series is used
        h = 0.5 * p
        out[0] = (np.sin(h) / h) * np.exp(1j * h)
        ip = 1j * p
        out[1] = (out[3] - out[0]) / ip
        out[2] = (out[3] - 2.0 * out[1]) / ip
    if small.any():
        ri = np.vander(phi.ravel(), _NTERMS, increasing=True) @ SERIES_RI  # phi^k (real) times i^k / ...
        ser = (ri[:, :3] + 1j * ri[:, 3:]).T.reshape((3,) + phi.shape)
        out[:3] = ser if all_small else np.where(small, ser, out[:3])
    return out


# --------------------------------------------------------------------------- templates

_CV, _CA, _CTRV, _CTRA = (MODEL_INDEX[m] for m in ("CV", "CA", "CTRV", "CTRA"))
_TURNING = (_CTRV, _CTRA)


def _phi_template(model: int) -> list[tuple[int, int, float, int]]:
    """Entries (row, col, coeff, dt power) of the transition that do not depend on omega."""
    e: list[tuple[int, int, float, int]] = [(i, i, 1.0, 0) for i in (X, Y, Z, W, L, H, VZ, THETA)]
    # z: CV-type for CV / CTRV, CA-type for CA / CTRA
    e.append((Z, VZ, 1.0, 1))
    if model in (_CA, _CTRA):
        e += [(Z, AZ, 0.5, 2), (VZ, AZ, 1.0, 1), (AZ, AZ, 1.0, 0)]
    if model in (_CV, _CA):
        for p, v, a in ((X, VX, AX), (Y, VY, AY)):
            e += [(v, v, 1.0, 0), (p, v, 1.0, 1)]
            if model == _CA:
                e += [(p, a, 0.5, 2), (v, a, 1.0, 1), (a, a, 1.0, 0)]
    else:  # CTRV, CTRA: theta' = theta + omega dt, omega' = omega; xy blocks are trigonometric
        e += [(THETA, OMEGA, 1.0, 1), (OMEGA, OMEGA, 1.0, 0)]
    return e


def _sym(i: int, j: int, pidx: int, coeff: float, power: int) -> list[tuple[int, int, int, float, int]]:
    return [(i, j, pidx, coeff, power)] if i == j else [(i, j, pidx, coeff, power), (j, i, pidx, coeff, power)]


def _q_template(model: int) -> list[tuple[int, int, int, float, int]]:
    """Entries (row, col, parameter, coeff, dt power) of Q that do not depend on the state."""
    e: list[tuple[int, int, int, float, int]] = []
    jerk = model in (_CA, _CTRA)
    for (p, v, a), qa, qj, va in (((X, VX, AX), "q_acc", "q_jerk", "var_acc"),
                                  ((Y, VY, AY), "q_acc", "q_jerk", "var_acc"),
                                  ((Z, VZ, AZ), "q_acc_z", "q_jerk_z", "var_acc_z")):
        if jerk:  # white-noise jerk on (p, v, a)
            q = NOISE_INDEX[qj]
            e += _sym(p, p, q, 1 / 20, 5) + _sym(p, v, q, 1 / 8, 4) + _sym(p, a, q, 1 / 6, 3)
            e += _sym(v, v, q, 1 / 3, 3) + _sym(v, a, q, 1 / 2, 2) + _sym(a, a, q, 1.0, 1)
        else:  # white-noise acceleration on (p, v); a held at 0 with its prior variance
            q = NOISE_INDEX[qa]
            e += _sym(p, p, q, 1 / 3, 3) + _sym(p, v, q, 1 / 2, 2) + _sym(v, v, q, 1.0, 1)
            e += _sym(a, a, NOISE_INDEX[va], 1.0, 0)
    e += _sym(THETA, THETA, NOISE_INDEX["q_yaw"], 1.0, 1)
    if model in (_CV, _CA):  # omega held at 0 with its prior variance
        e += _sym(OMEGA, OMEGA, NOISE_INDEX["var_omega"], 1.0, 0)
    for s in (W, L, H):
        e += _sym(s, s, NOISE_INDEX["q_size"], 1.0, 1)
    keys = [(r, c) for r, c, *_ in e]
    assert len(keys) == len(set(keys)), "duplicate Q template entry"
    return e


# trigonometric entries of CTRV / CTRA: 2x2 blocks a I + b J = [[a, -b], [b, a]], written from
# complex numbers z = a + i b (a 2-D rotation-scaling is a complex multiplication). Entry k of F sits at
# (TURN_R[k], TURN_C[k]) and is part TURN_PICK[k] (2 block + 0 real / 1 imaginary) times TURN_SIGN[k] of
# the blocks; DOMEGA_ROWS: the rows of F's omega column; QOMEGA_IDX: the components the turn-rate noise reaches
_TURN_BLOCKS = ((X, VX), (VX, VX), (X, AX), (VX, AX), (AX, AX))  # (row0, col0): p<-v v<-v p<-a v<-a a<-a
TURN_R = np.concatenate([r + np.array([0, 0, 1, 1]) for r, _ in _TURN_BLOCKS])
TURN_C = np.concatenate([c + np.array([0, 1, 0, 1]) for _, c in _TURN_BLOCKS])
TURN_PICK = np.concatenate([2 * k + np.array([0, 1, 1, 0]) for k in range(len(_TURN_BLOCKS))])  # a, b, b, a
TURN_SIGN = np.tile([1.0, -1.0, 1.0, 1.0], len(_TURN_BLOCKS))
TURN_E = np.array([0, 3, 1, 3, 3])  # block k = turn_integrals[TURN_E[k]] * dt^TURN_DTP[k] (* acc)
TURN_DTP = np.array([1, 0, 2, 1, 0])
TURN_ACC = np.array([0.0, 0.0, 1.0, 1.0, 1.0])  # blocks that only CTRA has
DOMEGA_ROWS = np.array([X, Y, VX, VY, AX, AY])
QOMEGA_IDX = np.array([X, Y, VX, VY, AX, AY, THETA, OMEGA])
_K = np.arange(4)
_HM_POW = _K[:, None] + _K[None, :] + 1  # Hm_kl = dt^(k+l+1) / (k+l+1)
_TWO_PI = 2.0 * np.pi
assert (VY, AY, Y) == (VX + 1, AX + 1, X + 1), "complex views need (x, y) pairs adjacent"


@dataclass(frozen=True)
class ModelPlan:
    """Index arrays for one tuple of models (one slot per model along the M axis)."""

    phi_slot: np.ndarray
    phi_row: np.ndarray
    phi_col: np.ndarray
    phi_coeff: np.ndarray
    phi_pow: np.ndarray
    q_slot: np.ndarray
    q_row: np.ndarray
    q_col: np.ndarray
    q_par: np.ndarray
    q_coeff: np.ndarray
    q_pow: np.ndarray
    turn_slots: np.ndarray  # slots holding CTRV or CTRA
    turn_acc: np.ndarray  # 1.0 for CTRA, 0.0 for CTRV (acceleration terms), per turn slot


@lru_cache(maxsize=None)
def model_plan(models: tuple[int, ...]) -> ModelPlan:
    """The transition and noise template entries of ``models`` (one slot per model), cached per tuple."""
    ph = [(s, *t) for s, m in enumerate(models) for t in _phi_template(m)]
    qq = [(s, *t) for s, m in enumerate(models) for t in _q_template(m)]
    ph_a = np.array(ph, dtype=float).reshape(-1, 5)
    q_a = np.array(qq, dtype=float).reshape(-1, 6)
    turn = [s for s, m in enumerate(models) if m in _TURNING]
    i = np.intp
    return ModelPlan(
        ph_a[:, 0].astype(i), ph_a[:, 1].astype(i), ph_a[:, 2].astype(i), ph_a[:, 3], ph_a[:, 4].astype(i),
        q_a[:, 0].astype(i), q_a[:, 1].astype(i), q_a[:, 2].astype(i), q_a[:, 3].astype(i), q_a[:, 4],
        q_a[:, 5].astype(i),
        np.array(turn, dtype=i), np.array([1.0 if models[s] == _CTRA else 0.0 for s in turn]),
    )


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles to [-pi, pi], ``a - 2 pi round(a / 2 pi)``: bit-exact for angles already in range."""
    return a - _TWO_PI * np.rint(a * (1.0 / _TWO_PI))


def _check(x: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    dt = np.asarray(dt, dtype=float)
    if dt.ndim == 0:
        dt = np.full(x.shape[0], float(dt))
    if x.ndim != 3 or x.shape[2] != STATE_DIM or dt.shape != (x.shape[0],):
        raise ValueError(f"expected x (T, M, {STATE_DIM}) and dt (T,), got {x.shape} and {dt.shape}")
    return x, dt


def _dt_powers(dt: np.ndarray) -> np.ndarray:
    return np.vander(dt, 8, increasing=True)  # (T, 8): dt^0 .. dt^7


# --------------------------------------------------------------------------- batched core


def propagate(x: np.ndarray, dt: np.ndarray, models: tuple[int, ...] = tuple(range(4)),
              ) -> tuple[np.ndarray, np.ndarray]:
    """Predicted means and Jacobians of every model: x (T, M, n), dt (T,) -> (xp, F).

    ``models[m]`` is the model (index into MODEL_NAMES) applied to slot ``m``. Each model's
    f is linear in (p, v, a) for a given omega, ``f(x) = Phi(omega) x``; the Jacobian is
    ``F = Phi + (dPhi/domega x) e_omega^T``. With complex ``v = vx + i vy`` (``J`` = times i):
    ``d(A v + B a)/domega = i (dt^2 E1 v + dt^3 E2 a)``, ``d R u/domega = i dt R u``.
    """
    x, dt = _check(x, dt)
    T, M, n = x.shape
    plan = model_plan(models)
    dtp = _dt_powers(dt)
    F = np.zeros((T, M, n, n))
    F[:, plan.phi_slot, plan.phi_row, plan.phi_col] = plan.phi_coeff * dtp[:, plan.phi_pow]
    ts = plan.turn_slots
    if ts.size:
        xt = x[:, ts]  # (T, S, n) copy
        E = turn_integrals(xt[..., OMEGA] * dt[:, None])  # (4, T, S)
        acc = plan.turn_acc  # (S,) 1 for CTRA, 0 for CTRV
        fac = dtp[:, None, TURN_DTP] * np.where(TURN_ACC > 0, acc[:, None], 1.0)  # (T, S, 5)
        blocks = np.multiply(np.moveaxis(E[TURN_E], 0, -1), fac, order="C").view(float)  # (T, S, 10): a0 b0 a1 b1 ...
        F[:, ts[:, None], TURN_R, TURN_C] = blocks[..., TURN_PICK] * TURN_SIGN
    xp = (F @ x[..., None])[..., 0]  # f(x) = Phi x (Phi's omega column only moves theta)
    xp[..., THETA] = wrap(xp[..., THETA])
    if ts.size:
        v = xt[..., VX:VY + 1].view(complex)[..., 0]
        a = xt[..., AX:AY + 1].view(complex)[..., 0] * acc
        d = dt[:, None]
        Rd = 1j * d * E[3]  # i dt exp(i phi)
        dom = np.stack([1j * (dtp[:, 2, None] * E[1] * v + dtp[:, 3, None] * E[2] * a),  # p
                        Rd * (v + a * d),  # v' = R (v + a dt)
                        Rd * a], axis=-1)  # a' = R a
        F[:, ts[:, None], DOMEGA_ROWS, OMEGA] = dom.view(float)
    return xp, F


def add_process_noise(P: np.ndarray, x: np.ndarray, dt: np.ndarray, q: np.ndarray,
                      models: tuple[int, ...] = tuple(range(4))) -> np.ndarray:
    """``P += Q`` in place for every model (only Q's non-zero entries are touched); returns P.

    ``P (T, M, n, n)``, ``x (T, M, n)`` the state Q is linearised at (the prior), ``dt (T,)``,
    ``q (T, M, NQ)`` each slot's noise parameters (columns :data:`NOISE_PARAMS`), or ``q (T, NQ)`` the
    same for every slot (rows of :func:`noise_table` indexed by label).
    The added Q is symmetric up to rounding (:func:`process_noise` returns it exactly symmetric).
    """
    x, dt = _check(x, dt)
    T, M, n = x.shape
    q = per_model_noise(q, T, M)
    plan = model_plan(models)
    dtp = _dt_powers(dt)
    flat = P.reshape(-1) if P.flags.c_contiguous else None  # np.add.at on flat indices: ~2x faster
    vals = q[:, plan.q_slot, plan.q_par] * plan.q_coeff * dtp[:, plan.q_pow]
    if flat is not None:
        np.add.at(flat, _flat_index(models, T, "q"), vals.ravel())
    else:
        P[:, plan.q_slot, plan.q_row, plan.q_col] += vals
    ts = plan.turn_slots
    if ts.size:
        xt = x[:, ts]
        a = xt[..., AX:AY + 1].view(complex)[..., 0] * plan.turn_acc
        jv = 1j * (xt[..., VX:VY + 1].view(complex)[..., 0] + a * dt[:, None])  # J v1, v1 = v + a dt (end of step)
        ja = 1j * a
        # impulse response of the omega noise u s before the end, on [p_xy, v_xy, a_xy, theta, omega]:
        # g(u) = [J (v1 u^2/2 - a u^3/6), J v1 u, J a u, u, 1] = sum_k C_k u^k  (pairs as complex)
        C = np.zeros((T, ts.size, 4, 8))
        C[..., 0, 7] = 1.0  # omega
        C[..., 1, 6] = 1.0  # theta
        Cc = C.view(complex)  # (T, S, 4, 4): columns p, v, a, (theta, omega)
        Cc[..., 1, 1] = jv
        Cc[..., 1, 2] = ja
        Cc[..., 2, 0] = 0.5 * jv
        Cc[..., 3, 0] = ja * (-1.0 / 6.0)
        # q_omega dt^(k+l+1) / (k+l+1), each turning slot its own q_omega: (T, S, 4, 4)
        Hm = dtp[:, None, _HM_POW] * (q[:, ts, NOISE_INDEX["q_omega"], None, None] / _HM_POW)
        Qw = np.ascontiguousarray(np.swapaxes(C, -1, -2)) @ (Hm @ C)  # q_omega C^T Hm C
        if flat is not None:
            np.add.at(flat, _flat_index(models, T, "omega"), Qw.ravel())
        else:
            P[:, ts[:, None, None], QOMEGA_IDX[:, None], QOMEGA_IDX] += Qw
    return P


def per_model_noise(q: np.ndarray, T: int, M: int) -> np.ndarray:
    """Noise parameters ``q (T, M, NQ)`` (one row per model slot) from ``(T, M, NQ)`` or ``(T, NQ)`` (the same
    row for every slot: a broadcast view)."""
    q = np.asarray(q, dtype=float)
    if q.shape == (T, NQ):
        return np.broadcast_to(q[:, None, :], (T, M, NQ))
    if q.shape != (T, M, NQ):
        raise ValueError(f"expected q ({T}, {M}, {NQ}) or ({T}, {NQ}), got {q.shape}")
    return q


@lru_cache(maxsize=256)
def _flat_index(models: tuple[int, ...], T: int, which: str) -> np.ndarray:
    """Flat indices into a C-contiguous (T, M, n, n) stack of the template ("q") or omega-noise entries."""
    plan, M, n = model_plan(models), len(models), STATE_DIM
    if which == "q":
        base = np.ravel_multi_index((plan.q_slot, plan.q_row, plan.q_col), (M, n, n))
    else:
        ts, idx = plan.turn_slots, QOMEGA_IDX
        shape = (ts.size, idx.size, idx.size)
        base = np.ravel_multi_index((np.broadcast_to(ts[:, None, None], shape), np.broadcast_to(idx[:, None], shape),
                                     np.broadcast_to(idx, shape)), (M, n, n)).ravel()
    return (np.arange(T)[:, None] * (M * n * n) + base).ravel()


def process_noise(x: np.ndarray, dt: np.ndarray, q: np.ndarray,
                  models: tuple[int, ...] = tuple(range(4))) -> np.ndarray:
    """Process noise of every model: x (T, M, n), dt (T,), q (T, M, NQ) or (T, NQ) -> Q (T, M, n, n), symmetric."""
    x = np.asarray(x, dtype=float)
    Q = add_process_noise(np.zeros(x.shape + (x.shape[-1],)), x, dt, q, models)
    Q += np.swapaxes(Q, -1, -2)
    Q *= 0.5
    return Q


# --------------------------------------------------------------------------- per-model API


@dataclass(frozen=True)
class MotionModel:
    """One model on the unified state; batched over tracks (T, n)."""

    name: str

    @property
    def index(self) -> int:
        return MODEL_INDEX[self.name]

    def f(self, x: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """Predicted state: x (T, n), dt (T,) -> (T, n)."""
        return propagate(np.asarray(x)[:, None], dt, (self.index,))[0][:, 0]

    def jacobian(self, x: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """Jacobian df/dx: (T, n, n)."""
        return propagate(np.asarray(x)[:, None], dt, (self.index,))[1][:, 0]

    def Q(self, x: np.ndarray, dt: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Process noise (T, n, n); q (T, NQ) or (NQ,) for all tracks."""
        x = np.asarray(x)
        q = np.broadcast_to(np.asarray(q, dtype=float), (x.shape[0], NQ))
        return process_noise(x[:, None], dt, q, (self.index,))[:, 0]


CV, CA, CTRV, CTRA = (MotionModel(m) for m in MODEL_NAMES)
MODELS: dict[str, MotionModel] = {m.name: m for m in (CV, CA, CTRV, CTRA)}


def measure(x: np.ndarray) -> np.ndarray:
    """h(x) = x[..., MEAS_IDX] (H is a selection)."""
    return np.asarray(x)[..., MEAS_IDX]


def innovation_cov(P: np.ndarray, R: np.ndarray) -> np.ndarray:
    """S = H P H^T + R = P[MEAS_IDX][:, MEAS_IDX] + R, a sub-block of P."""
    return P[..., MEAS_IDX[:, None], MEAS_IDX] + R


__all__ = [
    "MotionNoise", "MeasurementNoise", "NOISE_PARAMS", "NQ", "MEAS_DIM", "default_motion_noise",
    "default_measurement_noise", "noise_table", "initial_covariance_diag", "per_model_noise", "turn_integrals",
    "PHI_SERIES",
    "propagate", "process_noise", "MotionModel", "CV", "CA", "CTRV", "CTRA", "MODELS", "measure", "innovation_cov",
]

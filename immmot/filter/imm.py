"""Interacting Multiple Model filter as pure array functions over (tracks T, models M = 4).

Layout (struct of arrays, model axis in :data:`immmot.state.MODEL_NAMES` order)::

    x (T, M, n)   P (T, M, n, n)   mu (T, M)   PI (T, M, M) rows = "from", rows sum to 1

The functions here, on full ``P``, are the reference: the specification of the IMM cycle and the
public full-layout API. The tracker keeps the covariances in the compact layout of
:mod:`immmot.filter.compact` (per track M core blocks 11 x 11 plus 3 size variances shared by the
models, exact for its states) and runs the cycle through :mod:`immmot.filter.cycle`
(:func:`~immmot.filter.cycle.predict_compact`, :func:`~immmot.filter.cycle.update_compact`): the
compiled kernels of :mod:`immmot.filter.kernels`, the same computation (tests/test_imm_kernels.py
checks them against these functions), or these functions themselves without numba
(``IMMMOT_NUMBA=0``, :mod:`immmot.backend`).

One cycle (Blom & Bar-Shalom)::

    x0, P0, c_bar = mix(x, P, mu, PI)          # c_bar_j = sum_i PI_ij mu_i
    xp, Pp        = predict(x0, P0, dt, q)      # each model its own f, F, Q (q (T, M, NQ): its own noise)
    xf, Pf        = fuse(xp, Pp, c_bar)         # fused prediction for association
    x, P, mu, ll  = update(xp, Pp, c_bar, z, R, rows, log_mu_floor)   # R (K, M, 9, 9): each model its own

Fusing the prediction with ``c_bar`` (the predicted model probabilities) is the textbook
choice; the paper's algorithm 1 and filterpy's ``x_prior`` use ``mu_{t-1}`` instead, which
:func:`fuse` also accepts.

Model masks (single-model mode, the Poly-MOT baseline, or any subset of the four): a masked
model has ``mu = 0`` exactly, a zero column in ``PI`` (so ``c_bar = 0``) and takes no part in
mixing, fusion or the probability floor. Its slot is still propagated (the arrays stay
rectangular) from the mixture of the enabled models, so it stays finite and harmless.
:meth:`IMMConfig.arrays` builds PI, mu0 and the mask in the 4-model layout.

Angles: theta is averaged as wrapped differences to a reference heading,
``theta_bar = theta_ref + sum_i w_i wrap(theta_i - theta_ref)`` (mixing: model j's own
heading; fusion: the heading of the most probable model), and the spread terms use wrapped
differences. Away from +-pi this is exactly the linear weighted mean (so it matches filterpy),
near +-pi it is the circular mean.

Heading flips: a detected yaw more than pi/2 from the predicted heading of the most probable
model is taken as the box seen back to front and replaced by yaw + pi before the update (see
:func:`align_heading`); every model sees the same aligned measurement, so their likelihoods
stay comparable.

Performance notes (numpy on stacks of small matrices): matmul on a transposed view is ~3x
slower than on a contiguous stack, so transposes are materialised; LAPACK ``inv``/``solve`` on
9x9 stacks cost ~4 us per matrix, so S is factorised with ``cholesky`` and inverted by a
vectorised forward substitution; H is a selection, so ``H P`` and ``H P H^T`` are slices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from immmot.config import defaults as _defaults
from immmot.config.yamlio import bad, check_range
from immmot.filter.motion import add_process_noise, propagate, wrap
from immmot.state import MEAS_DIM, MEAS_IDX, MEAS_THETA, MODEL_INDEX, MODEL_NAMES, STATE_DIM, THETA

M_MODELS = len(MODEL_NAMES)
_LOG_2PI = math.log(2.0 * math.pi)

# --------------------------------------------------------------------------- config

_CAR_IMM = _defaults.IMM["car"]  # IMMConfig() is the car's IMM


class IMMArrays(NamedTuple):
    """An :class:`IMMConfig` in the 4-model layout (or stacked over classes, leading axis C)."""

    markov: np.ndarray  # (M, M), zero rows/columns for masked models
    initial: np.ndarray  # (M,), zero for masked models
    mask: np.ndarray  # (M,) bool, True = model enabled
    log_mu_floor: np.ndarray  # () log of the probability floor (-inf for no floor)


@dataclass(frozen=True, kw_only=True)
class IMMConfig:
    """Model set, Markov matrix (rows = from, in ``models`` order), initial probabilities, floor."""

    models: tuple[str, ...] = MODEL_NAMES
    markov: tuple[tuple[float, ...], ...] = _CAR_IMM["markov"]
    initial: tuple[float, ...] = _CAR_IMM["initial"]
    mu_floor: float = 1e-3

    def __post_init__(self) -> None:
        m = len(self.models)
        if m == 0:
            raise bad("models", "must name at least one model")
        for i, name in enumerate(self.models):
            if name not in MODEL_INDEX:
                raise bad(f"models[{i}]", f"unknown model {name!r}; expected one of {', '.join(MODEL_NAMES)}")
        if len(set(self.models)) != m:
            raise bad("models", f"models must be distinct, got {list(self.models)}")
        if len(self.markov) != m:
            raise bad("markov", f"must be {m}x{m} to match models {list(self.models)}, got {len(self.markov)} rows")
        for i, row in enumerate(self.markov):
            if len(row) != m:
                raise bad(f"markov[{i}]", f"must have {m} entries to match models, got {len(row)}")
            for j, v in enumerate(row):
                check_range(f"markov[{i}][{j}]", v, 0.0, 1.0)
            if abs(math.fsum(row) - 1.0) > 1e-9:
                raise bad(f"markov[{i}]", f"row (transitions from {self.models[i]}) must sum to 1, got {math.fsum(row)!r}")
        if len(self.initial) != m:
            raise bad("initial", f"must have {m} entries to match models, got {len(self.initial)}")
        for i, v in enumerate(self.initial):
            check_range(f"initial[{i}]", v, 0.0, 1.0)
        if abs(math.fsum(self.initial) - 1.0) > 1e-9:
            raise bad("initial", f"must sum to 1, got {math.fsum(self.initial)!r}")
        check_range("mu_floor", self.mu_floor, 0.0, 1.0 / m, hi_open=True)

    def arrays(self) -> IMMArrays:
        """PI (4, 4), mu0 (4,), mask (4,) and log floor in the MODEL_NAMES layout."""
        idx = np.array([MODEL_INDEX[m] for m in self.models])
        PI = np.zeros((M_MODELS, M_MODELS))
        PI[np.ix_(idx, idx)] = np.array(self.markov)
        mu0 = np.zeros(M_MODELS)
        mu0[idx] = self.initial
        mask = np.zeros(M_MODELS, dtype=bool)
        mask[idx] = True
        floor = np.array(math.log(self.mu_floor) if self.mu_floor > 0 else -np.inf)
        return IMMArrays(PI, mu0, mask, floor)


def default_imm_config(class_name: str) -> IMMConfig:
    """The class's IMM (:data:`immmot.config.defaults.IMM`): four models for bicycle, bus, car, motorcycle,
    truck; CTRA alone for pedestrian, CA alone for trailer."""
    if class_name not in _defaults.IMM:
        raise KeyError(f"unknown tracking class {class_name!r}")
    return IMMConfig(**_defaults.IMM[class_name])


def stack_arrays(configs: Sequence[IMMConfig]) -> IMMArrays:
    """Per-class arrays stacked on a leading class axis; index them with the track labels."""
    arrs = [c.arrays() for c in configs]
    return IMMArrays(*(np.stack([getattr(a, f) for a in arrs]) for f in IMMArrays._fields))


# --------------------------------------------------------------------------- helpers

# MEAS_IDX = [x, y, z, w, l, h, vx, vy, theta] is a contiguous run plus theta: picking rows or
# columns by two slices is much cheaper than a fancy-index gather on stacked matrices.
_NRUN = int(np.argmax(np.diff(MEAS_IDX) != 1)) + 1 if np.any(np.diff(MEAS_IDX) != 1) else MEAS_DIM
assert np.array_equal(MEAS_IDX[:_NRUN], np.arange(MEAS_IDX[0], MEAS_IDX[0] + _NRUN))


def _meas_rows(A: np.ndarray) -> np.ndarray:
    """``A[..., MEAS_IDX, :]`` (H A)."""
    out = np.empty(A.shape[:-2] + (MEAS_DIM, A.shape[-1]))
    out[..., :_NRUN, :] = A[..., MEAS_IDX[0]:MEAS_IDX[0] + _NRUN, :]
    out[..., _NRUN:, :] = A[..., MEAS_IDX[_NRUN:], :]
    return out


def _meas_cols(A: np.ndarray) -> np.ndarray:
    """``A[..., :, MEAS_IDX]`` (A H^T)."""
    out = np.empty(A.shape[:-1] + (MEAS_DIM,))
    out[..., :_NRUN] = A[..., MEAS_IDX[0]:MEAS_IDX[0] + _NRUN]
    out[..., _NRUN:] = A[..., MEAS_IDX[_NRUN:]]
    return out


def _angle_mean(theta: np.ndarray, w: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean of angles over the last axis, linearised at ``ref``, and the deviations.

    ``mean = ref + sum_i w_i wrap(theta_i - ref)`` (``w`` sums to 1): exactly the linear
    weighted mean when nothing wraps, the circular mean near +-pi (as long as the angles lie
    within a half-turn of ``ref``). Returns ``wrap(mean) (...)`` and ``wrap(theta - mean) (..., M)``.
    """
    d = wrap(theta - ref[..., None])
    off = np.sum(w * d, axis=-1)
    return wrap(ref + off), wrap(d - off[..., None])


def _heaviest(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``v[t, argmax_m w[t, m]]`` for (T, M) arrays."""
    return v[np.arange(v.shape[0]), np.argmax(w, axis=1)]


def align_heading(z_theta: np.ndarray, ref_theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading-flip handling: use ``z_theta + pi`` where it is closer to ``ref_theta``.

    Detectors confuse front and back of near-symmetric boxes; a measured yaw more than pi/2
    away from the track's heading is taken as flipped. Returns (aligned yaw, flipped mask).
    """
    flip = np.abs(wrap(z_theta - ref_theta)) > 0.5 * np.pi
    return np.where(flip, wrap(z_theta + np.pi), z_theta), flip


def floor_probabilities(mu: np.ndarray, floor: np.ndarray | float, active: np.ndarray) -> np.ndarray:
    """Raise active probabilities below ``floor`` to it, rescale the others to keep the sum 1.

    Exact projection: repeated until no rescaled entry falls below the floor (at most M-1
    passes, as ``floor < 1 / #active``). Inactive entries become exactly 0.
    """
    floor = np.asarray(floor, dtype=float)
    floor = floor[:, None] if floor.ndim else floor
    mu = np.where(active, mu, 0.0)
    low = active & (mu < floor)
    if not low.any():
        return mu
    floor = np.broadcast_to(floor, mu.shape)
    for _ in range(mu.shape[1] - 1):
        rest = active & ~low
        budget = 1.0 - np.sum(np.where(low, floor, 0.0), axis=1)
        s = np.sum(np.where(rest, mu, 0.0), axis=1)
        scale = np.divide(budget, s, out=np.ones_like(s), where=s > 0)
        mu = np.where(low, floor, np.where(rest, mu * scale[:, None], 0.0))
        new_low = rest & (mu < floor)
        if not new_low.any():
            break
        low |= new_low
    return mu


# --------------------------------------------------------------------------- IMM steps


def mix(x: np.ndarray, P: np.ndarray, mu: np.ndarray, PI: np.ndarray, mask: np.ndarray | None = None,
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interaction step: mixed initial conditions per model and predicted probabilities.

    ``c_bar_j = sum_i PI_ij mu_i``, ``w_ij = PI_ij mu_i / c_bar_j``,
    ``x0_j = sum_i w_ij x_i`` (theta by wrapped differences),
    ``P0_j = sum_i w_ij (P_i + (x_i - x0_j)(x_i - x0_j)^T)``.
    A model with ``c_bar_j = 0`` (masked) is re-seeded from the posterior mixture (w_ij = mu_i).
    P0 is symmetric up to rounding (:func:`predict` symmetrises its output).
    """
    T, M, n = x.shape
    c_bar = (mu[:, None, :] @ PI)[:, 0]  # (T, M)
    if mask is not None:
        c_bar = np.where(mask, c_bar, 0.0)
    live = c_bar > 0
    Wt = np.swapaxes(PI, 1, 2) * mu[:, None, :]  # Wt[t, j, i] = PI_ij mu_i
    Wt /= np.where(live, c_bar, 1.0)[:, :, None]
    if not live.all():
        Wt = np.where(live[:, :, None], Wt, mu[:, None, :])
    x0 = Wt @ x  # (T, M, n)
    th = x[..., THETA]
    # theta_j0 = theta_j + sum_i w_ij wrap(theta_i - theta_j): linearised at model j's own heading
    th0, dth = _angle_mean(np.broadcast_to(th[:, None, :], (T, M, M)), Wt, th)  # (T, M), (T, j, i)
    x0[..., THETA] = th0
    sw = np.sqrt(Wt)
    d = x[:, None, :, :] - x0[:, :, None, :]  # d[t, j, i] = x_i - x0_j
    d[..., THETA] = dth
    d *= sw[..., None]
    dT = np.swapaxes(x, 1, 2)[:, None, :, :] - x0[:, :, :, None]  # d^T, built contiguous for matmul
    dT[..., THETA, :] = dth
    dT *= sw[:, :, None, :]
    P0 = (Wt @ P.reshape(T, M, n * n)).reshape(T, M, n, n)
    P0 += dT @ d  # spread: sum_i w_ij d d^T
    return x0, P0, c_bar


def predict(x0: np.ndarray, P0: np.ndarray, dt: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each model predicts its own slot: ``xp = f_m(x0)``, ``Pp = F_m P0 F_m^T + Q_m``.

    ``dt (T,)`` seconds since each track's last step, ``q (T, M, NQ)`` noise parameters per track and
    model (each model's Q from its own row), or ``q (T, NQ)`` one row for every model of a track (Q is
    evaluated at the mixed prior ``x0``).
    """
    if x0.shape[1] != M_MODELS:
        raise ValueError(f"expected {M_MODELS} model slots, got {x0.shape[1]}")
    xp, F = propagate(x0, dt)
    Ft = np.ascontiguousarray(np.swapaxes(F, -1, -2))  # matmul on a transposed view is ~3x slower
    Pp = (F @ P0) @ Ft
    add_process_noise(Pp, x0, dt, q)
    return xp, _sym(Pp)


def fuse(x: np.ndarray, P: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Combined estimate ``sum_j w_j x_j`` (theta wrapped), ``sum_j w_j (P_j + d_j d_j^T)``."""
    T, M, n = x.shape
    w = weights / np.sum(weights, axis=1, keepdims=True)
    xf = (w[:, None, :] @ x)[:, 0]
    xf[:, THETA], dth = _angle_mean(x[..., THETA], w, _heaviest(x[..., THETA], w))
    sw = np.sqrt(w)
    d = x - xf[:, None, :]
    d[..., THETA] = dth
    d *= sw[..., None]  # (T, M, n)
    dT = np.swapaxes(x, 1, 2) - xf[:, :, None]
    dT[:, THETA] = dth
    dT *= sw[:, None, :]
    Pf = (w[:, None, :] @ P.reshape(T, M, n * n)).reshape(T, n, n)
    Pf += dT @ d
    return xf, _sym(Pf)


def update(xp: np.ndarray, Pp: np.ndarray, c_bar: np.ndarray, z: np.ndarray, R: np.ndarray, rows: np.ndarray,
           log_mu_floor: np.ndarray | float, mask: np.ndarray | None = None,
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-model Kalman/EKF update of the matched rows, then model probabilities.

    ``z (K, 9)`` measurements of tracks ``rows (K,)`` (distinct), ``R (K, M, 9, 9)`` each model's
    measurement covariance, or ``R (K, 9, 9)`` one for every model of a row.
    Per model j: ``y = z - x[MEAS_IDX]`` (theta wrapped, after heading alignment against the
    predicted heading of the most probable model, so every model sees the same z),
    ``S = P[MEAS][:, MEAS] + R_j = L L^T`` (Cholesky), ``K = P H^T S^-1``, ``x += K y``,
    Joseph form ``P = (I - K H) P (I - K H)^T + K R_j K^T``, evaluated with H a selection as
    ``A = P - K (H P)``, ``P = A - (A H^T - K R_j) K^T``;
    ``log L = -1/2 (|L^-1 y|^2 + 2 sum log diag L + m log 2 pi)`` (m measured components).
    ``mu_j ∝ c_bar_j L_j`` by log-sum-exp, floored at ``exp(log_mu_floor)`` (scalar or (T,)).
    A component whose variance in R is +inf is not measured (an unmeasured velocity): the exact
    limit, its rows drop out of H (and its term out of the likelihood).
    Unmatched tracks keep the prediction and ``mu = c_bar`` (floored the same way; a no-op
    when every Markov entry exceeds the floor). Models with ``c_bar = 0`` or ``mask`` False
    get ``mu = 0`` and ``loglik = -inf``.
    Returns ``x (T, M, n), P (T, M, n, n), mu (T, M), loglik (K, M)``; the inputs are not modified.
    """
    T, M, n = xp.shape
    rows = np.asarray(rows, dtype=np.intp)
    z = np.asarray(z, dtype=float)
    R = np.asarray(R, dtype=float)
    K = rows.shape[0]
    if R.shape == (K, MEAS_DIM, MEAS_DIM):
        R = np.broadcast_to(R[:, None], (K, M, MEAS_DIM, MEAS_DIM))
    if z.shape != (K, MEAS_DIM) or R.shape != (K, M, MEAS_DIM, MEAS_DIM):
        raise ValueError(f"expected z ({K}, {MEAS_DIM}) and R ({K}, {M}, {MEAS_DIM}, {MEAS_DIM}) or "
                         f"({K}, {MEAS_DIM}, {MEAS_DIM}), got {z.shape}, {R.shape}")
    active = c_bar > 0 if mask is None else (c_bar > 0) & mask
    floor = np.exp(np.asarray(log_mu_floor, dtype=float))
    mu = np.where(active, c_bar, 0.0)
    if K == 0:
        return xp.copy(), Pp.copy(), floor_probabilities(mu, floor, active), np.zeros((0, M))
    every = K == T and bool(np.all(rows == np.arange(T)))  # all matched, in order: no gather/scatter
    xs, Ps, wc = (xp, Pp, mu) if every else (xp[rows], Pp[rows], mu[rows])
    act = wc > 0
    # components with R = +inf are not measured (an unmeasured velocity): the exact limit is H without
    # their rows, done here with y = 0, their rows and columns of H P H^T and P H^T zeroed and S_aa = 1
    unmeasured = ~np.isfinite(np.diagonal(R, axis1=2, axis2=3))  # (K, M, 9)
    if unmeasured.any():
        kk, mm, aa = np.nonzero(unmeasured)
        R = np.array(R)
        R[kk, mm, aa, :] = 0.0
        R[kk, mm, :, aa] = 0.0
        R[kk, mm, aa, aa] = 1.0
    # heading flips are decided against the predicted heading of the most probable model
    z = z.copy()
    z[:, MEAS_THETA], _ = align_heading(z[:, MEAS_THETA], _heaviest(xs[..., THETA], wc))
    y = z[:, None, :] - _meas_cols(xs)  # (K, M, 9)
    y[..., MEAS_THETA] = wrap(y[..., MEAS_THETA])
    HP = _meas_rows(Ps)  # H P, (K, M, 9, n)
    PHt = _meas_cols(Ps)  # P H^T, (K, M, n, 9)
    S = _meas_cols(HP)  # H P H^T
    if unmeasured.any():
        um = unmeasured  # (K, M, 9)
        y = np.where(um, 0.0, y)
        HP = np.where(um[..., None], 0.0, HP)
        PHt = np.where(um[:, :, None, :], 0.0, PHt)
        S = np.where(um[..., None] | um[:, :, None, :], 0.0, S)
    S += R
    Li, d = _tri_inv(np.linalg.cholesky(S))  # L^-1, 1 / diag(L)
    Sinv = np.ascontiguousarray(np.swapaxes(Li, -1, -2)) @ Li  # S^-1 = L^-T L^-1
    Kg = PHt @ Sinv  # K = P H^T S^-1, (K, M, n, 9)
    Kt = np.ascontiguousarray(np.swapaxes(Kg, -1, -2))  # K^T
    wy = (Li @ y[..., None])[..., 0]  # whitened innovation L^-1 y
    logdet = -2.0 * np.sum(np.log(d), axis=-1)  # log det S = 2 sum log L_ii
    n_meas = MEAS_DIM - np.count_nonzero(unmeasured, axis=2)  # (K, M)
    ll = -0.5 * (np.sum(wy * wy, axis=-1) + logdet + n_meas * _LOG_2PI)
    xu = xs + (Kg @ y[..., None])[..., 0]
    xu[..., THETA] = wrap(xu[..., THETA])
    A = Kg @ HP
    np.subtract(Ps, A, out=A)  # A = (I - K H) P
    B = _meas_cols(A)
    if not np.any(R.reshape(K, M, -1)[..., MEAS_OFFDIAG]):  # diagonal R (the usual case): K R scales columns
        B -= Kg * np.diagonal(R, axis1=2, axis2=3)[:, :, None, :]
    else:
        B -= Kg @ R  # A H^T - K R
    A -= B @ Kt  # (I - K H) P (I - K H)^T + K R K^T
    Pu = _sym(A)
    if every:
        x, P = xu, Pu
    else:
        x, P = xp.copy(), Pp.copy()
        x[rows] = xu
        P[rows] = Pu
    ll[~act] = -np.inf
    with np.errstate(divide="ignore"):
        lw = np.log(wc) + ll  # log c_bar_j + log L_j (-inf where inactive)
    lw -= np.max(lw, axis=1, keepdims=True)  # log-sum-exp
    w = np.exp(lw)
    w /= np.sum(w, axis=1, keepdims=True)
    if every:
        mu = w
    else:
        mu[rows] = w
    return x, P, floor_probabilities(mu, floor, active), ll


def initial_means(z: np.ndarray, mu0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Means ``x (K, M, n)`` (``x[MEAS_IDX] = z`` in every slot, the rest 0) and renormalised ``mu (K, M)``."""
    z = np.asarray(z, dtype=float)
    K = z.shape[0]
    x1 = np.zeros((K, STATE_DIM))
    x1[:, MEAS_IDX] = z
    x1[:, THETA] = wrap(x1[:, THETA])
    mu = np.asarray(mu0, dtype=float)
    return np.repeat(x1[:, None, :], M_MODELS, axis=1), mu / np.sum(mu, axis=1, keepdims=True)


def init_state(z: np.ndarray, P0_diag: np.ndarray, mu0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """New tracks from measurements: every model starts at ``x[MEAS_IDX] = z`` (others 0), ``P = diag``.

    ``z (K, 9)``, ``P0_diag (K, M, 14)`` each model's initial variances or ``(K, 14)`` the same for every
    model (see :func:`immmot.filter.motion.initial_covariance_diag`), ``mu0 (K, M)`` initial probabilities
    (zeros for masked models). Returns ``x (K, M, n), P (K, M, n, n), mu (K, M)`` with ``mu`` renormalised.
    """
    x, mu = initial_means(z, mu0)
    K = x.shape[0]
    P = np.zeros((K, M_MODELS, STATE_DIM, STATE_DIM))
    P.reshape(K, M_MODELS, STATE_DIM * STATE_DIM)[:, :, :: STATE_DIM + 1] = per_model_diag(P0_diag, K)
    return x, P, mu


def per_model_diag(P0_diag: np.ndarray, K: int) -> np.ndarray:
    """Initial variances ``(K, M, 14)`` from ``(K, M, 14)`` or ``(K, 14)`` (the same for every model: a view)."""
    P0_diag = np.asarray(P0_diag, dtype=float)
    if P0_diag.shape == (K, STATE_DIM):
        return np.broadcast_to(P0_diag[:, None], (K, M_MODELS, STATE_DIM))
    if P0_diag.shape != (K, M_MODELS, STATE_DIM):
        raise ValueError(f"expected P0_diag ({K}, {M_MODELS}, {STATE_DIM}) or ({K}, {STATE_DIM}), got {P0_diag.shape}")
    return P0_diag


def _sym(A: np.ndarray) -> np.ndarray:
    """(A + A^T) / 2."""
    out = A + np.swapaxes(A, -1, -2)
    out *= 0.5
    return out


MEAS_OFFDIAG = np.flatnonzero(~np.eye(MEAS_DIM, dtype=bool))
"""Flat indices of the off-diagonal entries of a measurement-space (9 x 9) matrix."""


def _tri_inv(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of stacked lower-triangular matrices by forward substitution, and ``1 / diag(L)``.

    ``X[i, :i] = -L[i, :i] X[:i, :i] / L_ii``, ``X[i, i] = 1 / L_ii``. (numpy has no batched
    triangular solve; LAPACK ``getrf``-based ``inv``/``solve`` on small stacks is ~5x slower.)
    """
    m = L.shape[-1]
    d = 1.0 / np.diagonal(L, axis1=-2, axis2=-1)
    Ln = L * -d[..., :, None]  # -L[i, k] / L_ii
    X = np.zeros_like(L)
    i = np.arange(m)
    X[..., i, i] = d
    for r in range(1, m):
        np.matmul(Ln[..., r:r + 1, :r], X[..., :r, :r], out=X[..., r:r + 1, :r])
    return X, d

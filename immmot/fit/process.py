"""Process noise per motion model, and the IMM's Markov matrix and initial probabilities, by likelihood.

The tracker's own filter (:func:`immmot.filter.cycle.predict_compact` / :func:`~immmot.filter.cycle.update_compact`,
the same code it tracks with) runs over a class's ground-truth trajectories (:class:`immmot.fit.tracks.Tracks`),
measured as ``z = ground truth + v``, ``v ~ N(0, R)`` with the class's fitted R (seeded; one draw
per step shared by every candidate, so candidates are compared on the same noise). A track starts as
the tracker starts one (:func:`immmot.filter.compact.init_compact`, ``P0`` from the class's priors and R);
every later step is scored by the one-step predictive likelihood of its measurement,

    log L = sum over tracks and steps of log N(z_k ; H x_k|k-1, S_k),    S_k = H P_k|k-1 H^T + R,

for one model the model's own ``log L_j``; for the IMM the mixture ``log sum_j c_bar_j L_j``
(``c_bar`` the predicted model probabilities), exactly the quantities the tracker's update computes.

* **Q of a model** (:func:`fit_model_noise`): the PSDs that model's Q is built from (CV: ``q_acc``,
  CA: ``q_jerk``, CTRV: ``q_acc`` and ``q_omega``, CTRA: ``q_jerk`` and ``q_omega``; every model
  ``q_yaw``) maximise its ``log L`` run alone (a one-model IMM), searched in log space (Nelder-Mead,
  from the base values). The vertical and size PSDs and the priors stay the base's: the annotations
  hardly move in z and the sizes are one filter per track, shared by every model.
* **Markov matrix** (:func:`fit_transitions`): with every model's fitted Q, ``PI = p I + (1 - p) /
  (M - 1) (1 - I)`` over the class's live models, one stay probability ``p`` maximising the IMM's
  ``log L`` (bounded scalar search on its logit); a one-parameter family: transition counts are not
  observed, and a full matrix from a few thousand tracks overfits.
* **Initial probabilities**: the expectation-maximisation fixed point for a hidden Markov chain's
  initial distribution, the mean posterior model probabilities after a track's first update, iterated
  from the base's values (a few rounds converge to 1e-3), floored at the class's ``mu_floor``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from immmot.filter.compact import empty_compact, init_compact
from immmot.filter.cycle import predict_compact, update_compact
from immmot.filter.imm import IMMConfig
from immmot.filter.motion import MeasurementNoise, MotionNoise, initial_covariance_diag, wrap
from immmot.fit.tracks import Tracks
from immmot.state import MEAS_DIM, MEAS_THETA, MODEL_NAMES, STATE_DIM

M = len(MODEL_NAMES)

MODEL_PSDS: dict[str, tuple[str, ...]] = {
    "CV": ("q_acc", "q_yaw"),
    "CA": ("q_jerk", "q_yaw"),
    "CTRV": ("q_acc", "q_omega", "q_yaw"),
    "CTRA": ("q_jerk", "q_omega", "q_yaw"),
}
"""The process-noise PSDs each model's Q is fitted in (immmot/filter/motion.py builds Q from them)."""

PSD_RANGE = (1e-5, 1e5)
"""Bounds of a fitted PSD (the search is in log space, clipped here)."""

MIN_STEPS = 50
"""Fewer predicted steps than this in a class: its Q and Markov matrix keep the base's values."""


@dataclass(frozen=True)
class Pass:
    """One filter pass over the tracks: the summed predictive log-likelihood (mixture for the IMM, per model
    ``model_ll (M,)``), the number of scored steps and the mean posterior model probabilities after each
    track's first update (``mu_first (M,)``)."""

    loglik: float
    model_ll: np.ndarray
    steps: int
    mu_first: np.ndarray


def measurements(tracks: Tracks, meas: MeasurementNoise, seed: int) -> np.ndarray:
    """``z (N, S, 9)``: the ground truth plus N(0, R) (the unmeasured velocity of a class without one: 0)."""
    std = meas.std()
    e = np.random.default_rng(seed).standard_normal(tracks.z.shape)
    z = tracks.z + np.where(np.isfinite(std), std, 0.0) * e
    z[..., MEAS_THETA] = wrap(z[..., MEAS_THETA])
    if not meas.velocity:
        z[..., 6:8] = 0.0
    return np.where(np.isfinite(z), z, 0.0)


def filter_pass(tracks: Tracks, z: np.ndarray, noises: list[MotionNoise], meas: MeasurementNoise,
                imm: IMMConfig) -> Pass:
    """The tracker's filter over every track (see the module docstring); ``noises``: each model slot's
    process noise (MODEL_NAMES order), ``imm``: the models, Markov matrix, initial probabilities, floor."""
    from immmot.filter.imm import stack_arrays
    from immmot.filter.motion import noise_table

    arr = stack_arrays([imm])
    PI, mu0, mask, floor = arr.markov[0], arr.initial[0], arr.mask[0], arr.log_mu_floor[0]
    q_m = noise_table(noises)  # (M, NQ)
    R = np.diagonal(meas.R()).copy()
    P0 = initial_covariance_diag(noises[int(np.argmax(mu0))], meas)
    N, S = tracks.alive.shape
    x = np.zeros((N, M, STATE_DIM))
    C = empty_compact(N)
    mu = np.zeros((N, M))
    prev = np.zeros(N, dtype=bool)
    first = np.zeros(N, dtype=bool)  # tracks whose next update is their first
    total, model_ll, steps = 0.0, np.zeros(M), 0
    mu_first, n_first = np.zeros(M), 0
    live = np.flatnonzero(mask)
    for s in range(S):
        a = tracks.alive[:, s]
        cont = np.flatnonzero(a & prev)
        new = np.flatnonzero(a & ~prev)
        if cont.size:
            T = cont.size
            dt = tracks.t[cont, s] - tracks.t[cont, s - 1]
            xp, Cp, c_bar = predict_compact(x[cont], C, mu[cont], np.broadcast_to(PI, (T, M, M)),
                                            np.broadcast_to(mask, (T, M)), dt, _per_track_q(q_m, live, T), src=cont)
            xu, Cu, mu_u, ll = update_compact(xp, Cp, c_bar, z[cont, s], np.broadcast_to(R, (T, MEAS_DIM)).copy(),
                                              np.arange(T), floor, np.broadcast_to(mask, (T, M)), inplace=True)
            x[cont], C.core[cont], C.size[cont], mu[cont] = xu, Cu.core, Cu.size, mu_u
            with np.errstate(divide="ignore"):
                lc = np.where(c_bar > 0, np.log(np.maximum(c_bar, 1e-300)), -np.inf) + ll
            total += float(np.logaddexp.reduce(lc[:, live], axis=1).sum())
            model_ll[live] += np.where(np.isfinite(ll[:, live]), ll[:, live], 0.0).sum(axis=0)
            steps += T
            f = first[cont]
            if f.any():
                mu_first += mu_u[f].sum(axis=0)
                n_first += int(f.sum())
            first[cont] = False
        if new.size:
            bx, bC, bmu = init_compact(z[new, s], np.broadcast_to(P0, (new.size, STATE_DIM)).copy(),
                                       np.broadcast_to(mu0, (new.size, M)).copy())
            x[new], C.core[new], C.size[new], mu[new] = bx, bC.core, bC.size, bmu
            first[new] = True
        prev = a
    if len(live) == 1:
        total = float(model_ll[live[0]])
    return Pass(total, model_ll, steps, mu_first / max(n_first, 1))


def _per_track_q(q_m: np.ndarray, live: np.ndarray, T: int) -> np.ndarray:
    """Per-track process noise for the filter: ``(T, NQ)`` when one model is live (its own row), else the
    per-model table ``(T, M, NQ)``."""
    if len(live) == 1:
        return np.broadcast_to(q_m[live[0]], (T, q_m.shape[1])).copy()
    return np.broadcast_to(q_m, (T, *q_m.shape)).copy()


def single(model: str, floor: float = 0.0) -> IMMConfig:
    """A one-model IMM (the tracker's single-model mode)."""
    return IMMConfig(models=(model,), markov=((1.0,),), initial=(1.0,), mu_floor=floor)


@dataclass(frozen=True)
class ModelFit:
    noise: MotionNoise  # the base's noise with the model's PSDs replaced
    psds: dict[str, float]  # the fitted PSDs
    loglik: float
    base_loglik: float
    steps: int


def fit_model_noise(tracks: Tracks, z: np.ndarray, model: str, base: MotionNoise, meas: MeasurementNoise, *,
                    max_evals: int = 60) -> ModelFit:
    """The PSDs of ``model`` (:data:`MODEL_PSDS`) maximising its one-step predictive likelihood alone."""
    names = MODEL_PSDS[model]
    slot = MODEL_NAMES.index(model)
    imm = single(model)
    lo, hi = (math.log(v) for v in PSD_RANGE)

    def noise_of(theta: np.ndarray) -> MotionNoise:
        vals = {n: float(math.exp(min(hi, max(lo, t)))) for n, t in zip(names, theta)}
        return dataclasses.replace(base, **vals)

    def nll(theta: np.ndarray) -> float:
        noises = [base] * M
        noises[slot] = noise_of(theta)
        ll = filter_pass(tracks, z, noises, meas, imm).loglik
        return -ll if math.isfinite(ll) else 1e300

    theta0 = np.array([math.log(getattr(base, n)) for n in names])
    base_ll = -nll(theta0)
    r = minimize(nll, theta0, method="Nelder-Mead",
                 options={"maxfev": max_evals, "xatol": 0.02, "fatol": 1e-3 * max(1.0, abs(base_ll)),
                          "initial_simplex": theta0 + np.vstack([np.zeros(len(names)), np.eye(len(names))])})
    best = r.x if -r.fun >= base_ll else theta0
    noise = noise_of(best)
    return ModelFit(noise, {n: getattr(noise, n) for n in names}, float(-min(r.fun, -base_ll)), base_ll,
                    tracks.steps)


@dataclass(frozen=True)
class TransitionFit:
    imm: IMMConfig
    p_stay: float
    loglik: float
    base_loglik: float


def uniform_markov(p: float, models: tuple[str, ...]) -> tuple[tuple[float, ...], ...]:
    """``p`` on the diagonal, ``(1 - p) / (k - 1)`` elsewhere, over the ``k`` models of the IMM (its order)."""
    k = len(models)
    return tuple(tuple(p if i == j else (1.0 - p) / (k - 1) for j in range(k)) for i in range(k))


def fit_transitions(tracks: Tracks, z: np.ndarray, noises: list[MotionNoise], meas: MeasurementNoise,
                    base: IMMConfig, *, em_rounds: int = 3) -> TransitionFit:
    """The stay probability and the initial probabilities of a multi-model IMM (module docstring)."""
    models = base.models
    base_ll = filter_pass(tracks, z, noises, meas, base).loglik
    initial = tuple(base.initial)

    def with_(p: float, init: tuple[float, ...]) -> IMMConfig:
        return dataclasses.replace(base, markov=uniform_markov(p, models), initial=init)

    def nll(logit: float, init: tuple[float, ...]) -> float:
        p = 1.0 / (1.0 + math.exp(-logit))
        ll = filter_pass(tracks, z, noises, meas, with_(p, init)).loglik
        return -ll if math.isfinite(ll) else 1e300

    p_stay = float(np.mean(np.diag(np.asarray(base.markov))))
    for _ in range(em_rounds):
        r = minimize_scalar(lambda t: nll(t, initial), bounds=(math.log(1.0), math.log(0.9999 / 0.0001)),
                            method="bounded", options={"xatol": 0.02})
        p_stay = 1.0 / (1.0 + math.exp(-r.x))
        post = filter_pass(tracks, z, noises, meas, with_(p_stay, initial)).mu_first
        order = [MODEL_NAMES.index(m) for m in models]
        new = np.maximum(post[order], base.mu_floor)
        new = tuple(float(v) for v in new / new.sum())
        converged = max(abs(a - b) for a, b in zip(new, initial)) < 1e-3
        initial = new
        if converged:
            break
    fitted = with_(p_stay, initial)
    ll = filter_pass(tracks, z, noises, meas, fitted).loglik
    if not ll >= base_ll:  # never worse than the base on its own data
        return TransitionFit(base, float(np.mean(np.diag(np.asarray(base.markov)))), base_ll, base_ll)
    return TransitionFit(fitted, p_stay, ll, base_ll)

"""The vectorised IMM: against filterpy step by step, batching, invariants, manoeuvres, masks, angles."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import IMMEstimator, KalmanFilter

from immmot.filter import imm
from immmot.filter import motion as mo
from immmot.config.yamlio import from_mapping
from immmot.errors import ConfigError
from immmot.state import (
    AX, AY, MEAS_DIM, MEAS_IDX, MEAS_THETA, MODEL_INDEX, MODEL_NAMES, OMEGA, STATE_DIM, THETA, VX, VY, W, X, Y,
    wrap_angle,
)

CLASSES = ("bicycle", "bus", "car", "motorcycle", "pedestrian", "trailer", "truck")
H_SEL = np.zeros((MEAS_DIM, STATE_DIM))
H_SEL[np.arange(MEAS_DIM), MEAS_IDX] = 1.0


def close(a: np.ndarray, b: np.ndarray, rtol: float = 1e-8) -> None:
    """Elementwise relative agreement; zeros compared against the array's scale."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * 1e-3 * max(1.0, float(np.abs(b).max())))


def spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    A = rng.normal(size=(n, n)) * 0.3
    return scale * (A @ A.T + np.diag(rng.uniform(0.2, 1.0, n)))


class EKF(KalmanFilter):
    """filterpy's KalmanFilter (its update, likelihood, Joseph form) with one of our models' EKF predict."""

    def __init__(self, model: mo.MotionModel, q: np.ndarray, R: np.ndarray) -> None:
        super().__init__(dim_x=STATE_DIM, dim_z=MEAS_DIM)
        self.model, self.q, self.dt = model, q, 0.5
        self.H, self.R = H_SEL.copy(), R.copy()

    def predict(self, u=None, B=None, F=None, Q=None) -> None:  # noqa: ARG002 - filterpy's signature
        x, dt = self.x[:, 0][None], np.array([self.dt])
        Fj, Qm = self.model.jacobian(x, dt)[0], self.model.Q(x, dt, self.q)[0]
        self.x = self.model.f(x, dt)[0][:, None]
        self.P = Fj @ self.P @ Fj.T + Qm
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()


def straight_then_manoeuvre(rng: np.random.Generator, n: int, dt: np.ndarray) -> np.ndarray:
    """A CTRA truth trajectory with piecewise-constant acceleration and turn rate, heading in (-2, 2)."""
    s = np.zeros(STATE_DIM)
    s[[W, W + 1, W + 2]] = [1.9, 4.6, 1.7]
    s[[VX, VY]] = [6.0, 1.0]
    s[THETA] = np.arctan2(1.0, 6.0)
    out = []
    for k in range(n):
        if k % 8 == 0:
            s[OMEGA] = rng.uniform(-0.15, 0.15)
            s[[AX, AY]] = rng.normal(0, 0.5, 2)
        s = mo.CTRA.f(s[None], dt[k:k + 1])[0]
        s[THETA] = np.clip(s[THETA], -2.0, 2.0)
        out.append(s.copy())
    return np.array(out)


def per_model_noise(k: int) -> tuple[mo.MotionNoise, mo.MeasurementNoise]:
    """Noise of model slot ``k``: its own Q and core R (sizes the same in every slot), up to 4x apart."""
    f = (1.0, 2.5, 0.4, 4.0)[k]
    return (mo.MotionNoise(q_acc=0.8 * f, q_jerk=1.5 / f, q_omega=0.08 * f, q_yaw=0.02 / f, std_acc=1.0 + f),
            mo.MeasurementNoise(std_xy=0.3 * f, std_z=0.2 / f, std_w=0.15, std_l=0.25, std_h=0.1, std_vxy=0.4 / f,
                                std_theta=0.08 * f))


def run_against_filterpy(models: tuple[str, ...], steps: int = 30, seed: int = 0, per_model: bool = False) -> None:
    """Our IMM (4 slots, the others masked) against filterpy's IMMEstimator, every step. ``per_model``: each
    model its own Q and R (filterpy: each KalmanFilter its own ``R`` and its model's ``Q``; ours: ``q (T, M, NQ)``,
    ``R (K, M, 9, 9)``), else one Q and R for every model (the per-track shapes ``q (T, NQ)``, ``R (K, 9, 9)``)."""
    rng = np.random.default_rng(seed)
    me = mo.MeasurementNoise(std_xy=0.3, std_z=0.2, std_w=0.15, std_l=0.25, std_h=0.1, std_vxy=0.4, std_theta=0.08)
    R = me.R()
    q = mo.MotionNoise(q_acc=0.8, q_jerk=1.5, q_omega=0.08, q_yaw=0.02).as_array()
    if per_model:
        q_in = np.stack([per_model_noise(k)[0].as_array() for k in range(4)])[None]  # (1, M, NQ)
        R_in = np.stack([per_model_noise(k)[1].R() for k in range(4)])[None]  # (1, M, 9, 9)
    else:
        q_in, R_in = q[None], R[None]
    m = len(models)
    PIm = rng.uniform(0.02, 1.0, (m, m)) + 4 * np.eye(m)
    PIm /= PIm.sum(axis=1, keepdims=True)
    mu0 = rng.dirichlet(np.ones(m))
    slots = [MODEL_INDEX[n] for n in models]
    dts = rng.uniform(0.2, 1.5, steps)
    truth = straight_then_manoeuvre(rng, steps, dts)
    zs = truth[:, MEAS_IDX] + rng.normal(size=(steps, MEAS_DIM)) * me.std()

    base = truth[0].copy()
    x = np.repeat(base[None, None], 4, axis=1)
    P = np.repeat(np.eye(STATE_DIM)[None, None], 4, axis=1)
    filters = []
    for i, name in enumerate(models):
        xi = base + rng.normal(size=STATE_DIM) * 0.2
        xi[THETA] = base[THETA] + rng.normal() * 0.05
        Pi = spd(rng, STATE_DIM)
        x[0, slots[i]], P[0, slots[i]] = xi, Pi
        f = EKF(mo.MODELS[name], q_in[0, slots[i]], R_in[0, slots[i]]) if per_model else EKF(mo.MODELS[name], q, R)
        f.x, f.P = xi[:, None].copy(), Pi.copy()
        filters.append(f)
    PI = np.zeros((1, 4, 4))
    PI[0][np.ix_(slots, slots)] = PIm
    mu = np.zeros((1, 4))
    mu[0, slots] = mu0
    bank = IMMEstimator(filters, mu0.copy(), PIm.copy())

    for k in range(steps):
        for f in filters:
            f.dt = dts[k]
        mu_prev = mu.copy()
        x0, P0, cb = imm.mix(x, P, mu, PI)
        close(cb[0, slots], bank.cbar)
        xp, Pp = imm.predict(x0, P0, dts[k:k + 1], q_in)
        bank.predict()
        for i, f in enumerate(filters):
            close(xp[0, slots[i]], f.x[:, 0])
            close(Pp[0, slots[i]], f.P)
        xf, Pf = imm.fuse(xp, Pp, mu_prev)  # filterpy fuses the prior with the previous mu
        close(xf[0], bank.x_prior[:, 0])
        close(Pf[0], bank.P_prior)
        x, P, mu, ll = imm.update(xp, Pp, cb, zs[k:k + 1], R_in, np.array([0]), -np.inf)
        bank.update(zs[k])
        for i, f in enumerate(filters):
            close(x[0, slots[i]], f.x[:, 0])
            close(P[0, slots[i]], f.P)
            close(ll[0, slots[i]], f.log_likelihood)
        close(mu[0, slots], bank.mu)
        assert np.all(mu[0, [s for s in range(4) if s not in slots]] == 0.0)
        xf, Pf = imm.fuse(x, P, mu)
        close(xf[0], bank.x_post[:, 0])
        close(Pf[0], bank.P_post)


# ----------------------------------------------------------------------------- filterpy oracle


def test_linear_two_model_imm_matches_filterpy_kalman() -> None:
    """CV + CA are linear on the unified state: filterpy's own KalmanFilter.predict (F, Q matrices)."""
    rng = np.random.default_rng(11)
    me = mo.default_measurement_noise("car")
    q = mo.default_motion_noise("car").as_array()
    steps = 30
    dts = rng.uniform(0.2, 1.5, steps)
    truth = straight_then_manoeuvre(rng, steps, dts)
    zs = truth[:, MEAS_IDX] + rng.normal(size=(steps, MEAS_DIM)) * me.std()
    PIm = np.array([[0.9, 0.1], [0.2, 0.8]])
    filters = []
    x = np.repeat(truth[:1, None], 4, axis=1)
    P = np.repeat(np.eye(STATE_DIM)[None, None], 4, axis=1)
    for i in range(2):
        kf = KalmanFilter(dim_x=STATE_DIM, dim_z=MEAS_DIM)
        kf.H, kf.R = H_SEL.copy(), me.R()
        xi = truth[0] + rng.normal(size=STATE_DIM) * 0.3
        xi[THETA] = truth[0, THETA] + 0.02 * i
        Pi = spd(rng, STATE_DIM, 2.0)
        kf.x, kf.P = xi[:, None].copy(), Pi.copy()
        x[0, i], P[0, i] = xi, Pi
        filters.append(kf)
    bank = IMMEstimator(filters, np.array([0.3, 0.7]), PIm.copy())
    PI = np.zeros((1, 4, 4))
    PI[0, :2, :2] = PIm
    mu = np.array([[0.3, 0.7, 0.0, 0.0]])
    one = np.zeros((1, STATE_DIM))
    for k in range(steps):
        d = np.array([dts[k]])
        for i, model in enumerate((mo.CV, mo.CA)):  # linear: F and Q do not depend on x
            filters[i].F = model.jacobian(one, d)[0]
            filters[i].Q = model.Q(one, d, q)[0]
        x0, P0, cb = imm.mix(x, P, mu, PI)
        xp, Pp = imm.predict(x0, P0, d, q[None])
        bank.predict()
        for i in range(2):
            close(xp[0, i], filters[i].x[:, 0])
            close(Pp[0, i], filters[i].P)
        x, P, mu, ll = imm.update(xp, Pp, cb, zs[k:k + 1], me.R()[None], np.array([0]), -np.inf)
        bank.update(zs[k])
        for i in range(2):
            close(x[0, i], filters[i].x[:, 0])
            close(P[0, i], filters[i].P)
            close(ll[0, i], filters[i].log_likelihood)
        close(mu[0, :2], bank.mu)
        xf, Pf = imm.fuse(x, P, mu)
        close(xf[0], bank.x_post[:, 0])
        close(Pf[0], bank.P_post)


@pytest.mark.parametrize("seed", [0, 1])
def test_four_model_imm_matches_filterpy_imm(seed: int) -> None:
    run_against_filterpy(MODEL_NAMES, seed=seed)


@pytest.mark.parametrize("models", [("CV", "CTRA"), ("CA", "CTRV", "CTRA")])
def test_model_subsets_match_filterpy_imm(models: tuple[str, ...]) -> None:
    run_against_filterpy(models, seed=3)


@pytest.mark.parametrize("models", [MODEL_NAMES, ("CV", "CTRA")])
def test_per_model_noise_matches_filterpy_imm(models: tuple[str, ...]) -> None:
    """Each filterpy filter with its own R and Q: the same IMM as ours with per-model q and R."""
    run_against_filterpy(models, seed=5, per_model=True)


# ----------------------------------------------------------------------------- per-model R: closed forms


def kalman(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """One plain Kalman update from the definitions (H the selection, theta innovation wrapped, Joseph form):
    the posterior mean, covariance and log N(y; 0, S)."""
    y = z - H_SEL @ x
    y[MEAS_THETA] = wrap_angle(y[MEAS_THETA])
    S = H_SEL @ P @ H_SEL.T + R
    K = P @ H_SEL.T @ np.linalg.inv(S)
    IKH = np.eye(STATE_DIM) - K @ H_SEL
    ll = -0.5 * (y @ np.linalg.solve(S, y) + np.linalg.slogdet(S)[1] + MEAS_DIM * np.log(2 * np.pi))
    return x + K @ y, IKH @ P @ IKH.T + K @ R @ K.T, float(ll)


def shared_size_states(rng: np.random.Generator, T: int) -> tuple[np.ndarray, np.ndarray]:
    """Predicted states of the tracker's kind: sizes equal in every model, their variances equal and decoupled."""
    x = rng.normal(0, 2, (T, 4, STATE_DIM))
    x[..., THETA] = rng.uniform(-2.0, 2.0, (T, 1)) + rng.normal(0, 0.05, (T, 4))
    x[..., W:W + 3] = rng.uniform(1, 5, (T, 1, 3))
    P = np.stack([[spd(rng, STATE_DIM) for _ in range(4)] for _ in range(T)])
    P[:, :, W:W + 3, :] = 0.0
    P[:, :, :, W:W + 3] = 0.0
    P[:, :, [W, W + 1, W + 2], [W, W + 1, W + 2]] = rng.uniform(0.05, 1.0, (T, 1, 3))
    return x, P


def per_model_update(path: str, xp, Pp, cb, z, Rd4, rows, mask=None):
    """``update`` with each model's R as diagonals ``Rd4 (K, M, 9)``: the reference (full R), the compiled kernel or
    the compact numpy path."""
    from immmot.filter import compact, cycle

    R4 = np.zeros(Rd4.shape + (MEAS_DIM,))
    R4[..., np.arange(MEAS_DIM), np.arange(MEAS_DIM)] = Rd4
    if path == "reference":
        return imm.update(xp, Pp, cb, z, R4, rows, -np.inf, mask)
    x, cov, mu, ll = cycle.update_compact(xp.copy(), compact.pack_cov(Pp, cb), cb, z, Rd4, rows, -np.inf, mask,
                                          use_numba=path == "kernel")
    return x, compact.unpack_cov(cov), mu, ll


PATHS = ["reference", "kernel", "compact-numpy"]


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("model", MODEL_NAMES)
def test_one_model_update_with_its_own_R_is_a_plain_kalman_update(path: str, model: str) -> None:
    """A one-model IMM whose slot has its own R (the other slots' R are different and must not matter): the
    posterior and likelihood are those of a plain Kalman update with that R."""
    rng = np.random.default_rng(MODEL_INDEX[model])
    T, s = 6, MODEL_INDEX[model]
    xp, Pp = shared_size_states(rng, T)
    cb = np.zeros((T, 4))
    cb[:, s] = 1.0
    mask = cb > 0
    Rd4 = np.stack([per_model_noise(k)[1].std() ** 2 for k in range(4)])[None].repeat(T, 0)
    Rd4[:, s, [0, 1, 8]] *= rng.uniform(0.1, 10.0, (T, 3))  # its own
    z = xp[:, s][:, MEAS_IDX] + rng.normal(0, 0.4, (T, MEAS_DIM))
    rows = np.arange(T)
    x, P, mu, ll = per_model_update(path, xp, Pp, cb, z, Rd4, rows, mask)
    for t in range(T):
        xk, Pk, llk = kalman(xp[t, s], Pp[t, s], z[t], np.diag(Rd4[t, s]))
        xk[THETA] = wrap_angle(xk[THETA])
        close(x[t, s], xk)
        close(P[t, s], Pk)
        close(ll[t, s], llk)
    np.testing.assert_array_equal(mu, cb)


@pytest.mark.parametrize("path", PATHS)
def test_two_models_with_different_R_update_each_with_its_own(path: str) -> None:
    """CV and CTRA live with different R (core components; sizes the same): each model's posterior is the plain
    Kalman posterior with its own R, each likelihood uses its own S, and mu_j ∝ c_bar_j L_j."""
    rng = np.random.default_rng(21)
    T = 8
    slots = [MODEL_INDEX["CV"], MODEL_INDEX["CTRA"]]
    xp, Pp = shared_size_states(rng, T)
    cb = np.zeros((T, 4))
    cb[:, slots] = rng.dirichlet([2.0, 2.0], T)
    mask = cb > 0
    Rd4 = np.stack([per_model_noise(k)[1].std() ** 2 for k in range(4)])[None].repeat(T, 0)
    Rd4[:, slots[1], [0, 1, 2, 6, 7, 8]] = Rd4[:, slots[0], [0, 1, 2, 6, 7, 8]] * 30.0
    z = xp[:, slots[0]][:, MEAS_IDX] + rng.normal(0, 0.5, (T, MEAS_DIM))
    z[:, MEAS_THETA] = xp[:, slots[0], THETA] + rng.normal(0, 0.05, T)  # no heading flips
    rows = np.arange(T)
    x, P, mu, ll = per_model_update(path, xp, Pp, cb, z, Rd4, rows, mask)
    for t in range(T):
        lls = []
        for s in slots:
            xk, Pk, llk = kalman(xp[t, s], Pp[t, s], z[t], np.diag(Rd4[t, s]))
            xk[THETA] = wrap_angle(xk[THETA])
            close(x[t, s], xk)
            close(P[t, s], Pk)
            close(ll[t, s], llk)
            lls.append(llk)
        w = cb[t, slots] * np.exp(np.array(lls) - max(lls))
        close(mu[t, slots], w / w.sum())
    # with one R for both (CV's) the likelihoods and probabilities differ: the own R is what is used
    same = Rd4.copy()
    same[:, slots[1]] = same[:, slots[0]]
    _, _, mu1, ll1 = per_model_update(path, xp, Pp, cb, z, same, rows, mask)
    assert np.all(np.abs(ll1[:, slots[1]] - ll[:, slots[1]]) > 1e-3)
    np.testing.assert_allclose(ll1[:, slots[0]], ll[:, slots[0]], rtol=1e-12)


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_single_model_mask_equals_plain_filter(model: str) -> None:
    rng = np.random.default_rng(12)
    cfg = imm.IMMConfig(models=(model,), markov=((1.0,),), initial=(1.0,))
    arr = cfg.arrays()
    me, mn = mo.default_measurement_noise("car"), mo.default_motion_noise("car")
    steps = 30
    dts = rng.uniform(0.2, 1.5, steps)
    truth = straight_then_manoeuvre(rng, steps, dts)
    zs = truth[:, MEAS_IDX] + rng.normal(size=(steps, MEAS_DIM)) * me.std()
    P0d = mo.initial_covariance_diag(mn, me)
    x, P, mu = imm.init_state(zs[:1], P0d[None], arr.initial[None])
    ekf = EKF(mo.MODELS[model], mn.as_array(), me.R())
    ekf.x, ekf.P = x[0, 0][:, None].copy(), P[0, 0].copy()
    s = MODEL_INDEX[model]
    for k in range(1, steps):
        x0, P0, cb = imm.mix(x, P, mu, arr.markov[None])
        xp, Pp = imm.predict(x0, P0, dts[k:k + 1], mn.as_array()[None])
        ekf.dt = dts[k]
        ekf.predict()
        close(xp[0, s], ekf.x[:, 0])
        close(Pp[0, s], ekf.P)
        x, P, mu, ll = imm.update(xp, Pp, cb, zs[k:k + 1], me.R()[None], np.array([0]), arr.log_mu_floor)
        ekf.update(zs[k])
        close(x[0, s], ekf.x[:, 0])
        close(P[0, s], ekf.P)
        close(ll[0, s], ekf.log_likelihood)
        np.testing.assert_array_equal(mu[0], np.eye(4)[s])
        assert np.all(np.isneginf(np.delete(ll[0], s)))
        xf, Pf = imm.fuse(x, P, mu)
        close(xf[0], ekf.x[:, 0])
        close(Pf[0], ekf.P)


def test_update_with_correlated_measurement_noise_matches_filterpy() -> None:
    """A full R (position-velocity correlation) takes the general K R path of the Joseph form."""
    rng = np.random.default_rng(16)
    A = rng.normal(size=(MEAS_DIM, MEAS_DIM)) * 0.1
    R = A @ A.T + np.diag(mo.default_measurement_noise("car").std() ** 2)
    mn = mo.default_motion_noise("car")
    x = rng.normal(size=(1, 4, STATE_DIM))
    x[..., THETA] = 0.3
    P = np.stack([spd(rng, STATE_DIM) for _ in range(4)])[None]
    cb = np.array([[0.1, 0.2, 0.3, 0.4]])
    z = x[0, 0, MEAS_IDX][None] + rng.normal(size=(1, MEAS_DIM)) * 0.3
    z[0, MEAS_THETA] = 0.35
    xu, Pu, mu, ll = imm.update(x, P, cb, z, R[None], np.array([0]), -np.inf)
    for m in range(4):
        f = EKF(mo.CV, mn.as_array(), R)
        f.x, f.P = x[0, m][:, None].copy(), P[0, m].copy()
        f.update(z[0])
        close(xu[0, m], f.x[:, 0])
        close(Pu[0, m], f.P)
        close(ll[0, m], f.log_likelihood)


# ----------------------------------------------------------------------------- batching


def class_arrays(labels: np.ndarray):
    arrs = imm.stack_arrays([imm.default_imm_config(c) for c in CLASSES])
    q = mo.noise_table([mo.default_motion_noise(c) for c in CLASSES])
    R = np.stack([mo.default_measurement_noise(c).R() for c in CLASSES])
    P0 = np.stack([mo.initial_covariance_diag(mo.default_motion_noise(c), mo.default_measurement_noise(c))
                   for c in CLASSES])
    return arrs.markov[labels], arrs.initial[labels], arrs.mask[labels], arrs.log_mu_floor[labels], \
        q[labels], R[labels], P0[labels]


def test_batched_equals_loop_over_single_tracks() -> None:
    rng = np.random.default_rng(13)
    T = 9
    labels = np.array([2, 2, 1, 4, 5, 3, 6, 0, 2])
    PI, mu0, mask, floor, q, R, P0d = class_arrays(labels)
    z0 = np.zeros((T, MEAS_DIM))
    z0[:, :2] = rng.uniform(-40, 40, (T, 2))
    z0[:, 3:6] = [2.0, 4.5, 1.7]
    z0[:, 6:8] = rng.normal(0, 5, (T, 2))
    z0[:, 8] = rng.uniform(-3.1, 3.1, T)
    x, P, mu = imm.init_state(z0, P0d, mu0)
    xs = [v[t:t + 1] for v, t in ((x, t) for t in range(T))]
    Ps = [P[t:t + 1] for t in range(T)]
    mus = [mu[t:t + 1] for t in range(T)]
    for step in range(20):
        dt = rng.uniform(0.1, 2.0, T)
        matched = np.flatnonzero(rng.random(T) < 0.7)
        rng.shuffle(matched)
        z = z0[matched] + rng.normal(size=(matched.size, MEAS_DIM)) * 0.3 + step * np.r_[np.ones(2), np.zeros(7)]
        x0, PP0, cb = imm.mix(x, P, mu, PI, mask)
        xp, Pp = imm.predict(x0, PP0, dt, q)
        xf, Pf = imm.fuse(xp, Pp, cb)
        x, P, mu, ll = imm.update(xp, Pp, cb, z, R[matched], matched, floor, mask)
        for t in range(T):
            a0, b0, c0 = imm.mix(xs[t], Ps[t], mus[t], PI[t:t + 1], mask[t:t + 1])
            ap, bp = imm.predict(a0, b0, dt[t:t + 1], q[t:t + 1])
            af, bf = imm.fuse(ap, bp, c0)
            k = np.flatnonzero(matched == t)
            xs[t], Ps[t], mus[t], l1 = imm.update(ap, bp, c0, z[k], R[matched][k], np.zeros(k.size, int),
                                                 floor[t:t + 1], mask[t:t + 1])
            # numpy's matmul takes batch-size-dependent paths (BLAS or its own loop, by operand
            # layout), so the two differ by rounding, which 20 filter steps amplify to ~1e-12;
            # an indexing mistake would show as O(1)
            close(xf[t], af[0], 1e-10)
            close(Pf[t], bf[0], 1e-10)
            close(x[t], xs[t][0], 1e-10)
            close(P[t], Ps[t][0], 1e-10)
            close(mu[t], mus[t][0], 1e-10)
            if k.size:
                np.testing.assert_allclose(ll[k[0]], l1[0], rtol=1e-10)


# ----------------------------------------------------------------------------- invariants


def test_long_random_run_keeps_covariances_pd_and_probabilities_valid() -> None:
    rng = np.random.default_rng(14)
    T, steps = 24, 1000
    labels = rng.integers(0, len(CLASSES), T)
    PI, mu0, mask, floor, q, R, P0d = class_arrays(labels)
    truth = np.zeros((T, STATE_DIM))
    truth[:, [X, Y]] = rng.uniform(-50, 50, (T, 2))
    truth[:, [W, W + 1, W + 2]] = [2.0, 4.5, 1.7]
    truth[:, [VX, VY]] = rng.normal(0, 6, (T, 2))
    truth[:, THETA] = np.arctan2(truth[:, VY], truth[:, VX])
    std = np.sqrt(np.diagonal(R, axis1=1, axis2=2))
    z = truth[:, MEAS_IDX] + rng.normal(size=(T, MEAS_DIM)) * std
    x, P, mu = imm.init_state(z, P0d, mu0)
    low = np.exp(floor)[:, None] * (1 - 1e-12)
    for k in range(steps):
        dt = np.where(rng.random(T) < 0.9, 0.5, rng.uniform(0.05, 3.0, T))
        if k % 10 == 0:
            truth[:, OMEGA] = rng.normal(0, 0.3, T) * (rng.random(T) < 0.5)
            truth[:, [AX, AY]] = rng.normal(0, 1.0, (T, 2)) * (rng.random((T, 1)) < 0.5)
        truth = mo.CTRA.f(truth, dt)
        truth[:, [AX, AY]] = np.clip(truth[:, [AX, AY]], -3, 3)
        sp = np.hypot(truth[:, VX], truth[:, VY])
        fast = sp > 25
        truth[fast, VX:VY + 1] *= (25 / sp[fast])[:, None]
        matched = np.flatnonzero(rng.random(T) < 0.75)  # random missed updates
        z = truth[matched][:, MEAS_IDX] + rng.normal(size=(matched.size, MEAS_DIM)) * std[matched]
        flip = rng.random(matched.size) < 0.1  # heading flips
        z[flip, MEAS_THETA] = wrap_angle(z[flip, MEAS_THETA] + np.pi)
        big = rng.random(matched.size) < 0.03  # big innovations
        z[big, :2] += rng.normal(0, 15, (big.sum(), 2))
        z[big, 6:8] += rng.normal(0, 8, (big.sum(), 2))
        x0, P0, cb = imm.mix(x, P, mu, PI, mask)
        xp, Pp = imm.predict(x0, P0, dt, q)
        xf, Pf = imm.fuse(xp, Pp, cb)
        x, P, mu, ll = imm.update(xp, Pp, cb, z, R[matched], matched, floor, mask)
        for C in (P, Pp, Pf):
            np.testing.assert_array_equal(C, np.swapaxes(C, -1, -2))
            np.linalg.cholesky(C)  # raises unless positive definite
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(xf))
        np.testing.assert_allclose(mu.sum(axis=1), 1.0, rtol=0, atol=1e-12)
        assert np.all(np.where(mask, mu >= low, mu == 0.0))
        assert np.all(np.abs(x[..., THETA]) <= np.pi)


def test_unmatched_tracks_keep_prediction_and_c_bar() -> None:
    rng = np.random.default_rng(15)
    T = 5
    PI, mu0, mask, floor, q, R, P0d = class_arrays(np.full(T, 2))
    z0 = rng.normal(size=(T, MEAS_DIM))
    x, P, mu = imm.init_state(z0, P0d, mu0)
    x0, P0, cb = imm.mix(x, P, mu, PI)
    xp, Pp = imm.predict(x0, P0, np.full(T, 0.5), q)
    rows = np.array([3, 1])
    xu, Pu, mu1, ll = imm.update(xp, Pp, cb, z0[rows], R[rows], rows, floor)
    for t in (0, 2, 4):
        np.testing.assert_array_equal(xu[t], xp[t])
        np.testing.assert_array_equal(Pu[t], Pp[t])
        np.testing.assert_allclose(mu1[t], cb[t], rtol=1e-15)
    assert not np.allclose(xu[rows], xp[rows])
    assert ll.shape == (2, 4)


def test_probability_floor_is_an_exact_projection() -> None:
    mu = np.array([[0.9985, 0.0010005, 0.0005, 0.0], [0.25, 0.25, 0.25, 0.25], [1.0, 0.0, 0.0, 0.0]])
    active = np.array([[True, True, True, True], [True, True, True, True], [True, False, True, False]])
    out = imm.floor_probabilities(mu, np.full(3, 1e-3), active)
    np.testing.assert_allclose(out.sum(axis=1), 1.0, atol=1e-15)
    assert np.all(out[active] >= 1e-3 - 1e-18)
    np.testing.assert_array_equal(out[~active], 0.0)
    np.testing.assert_allclose(out[1], 0.25)
    np.testing.assert_allclose(out[2], [0.999, 0, 0.001, 0])


# ----------------------------------------------------------------------------- manoeuvres


def simulate_turn(cls: str, speed: float, omega: float, seed: int, n1: int = 20, n2: int = 12, n3: int = 20,
                  noise: float = 0.25) -> np.ndarray:
    """Straight, constant-rate turn, straight; exact CTRV kinematics, 2 Hz. Returns P(CTRV)+P(CTRA) per frame."""
    rng = np.random.default_rng(seed)
    dt = 0.5
    s = np.zeros(STATE_DIM)
    s[[W, W + 1, W + 2]] = [1.9, 4.6, 1.7]
    h0 = rng.uniform(-np.pi, np.pi)
    s[[VX, VY]] = speed * np.array([np.cos(h0), np.sin(h0)])
    s[THETA] = h0
    truth = [s.copy()]
    for nfr, w in ((n1, 0.0), (n2, omega), (n3, 0.0)):
        for _ in range(nfr):
            s[OMEGA] = w
            s = mo.CTRV.f(s[None], np.array([dt]))[0]
            truth.append(s.copy())
    truth = np.array(truth)
    arr = imm.default_imm_config(cls).arrays()
    mn, me = mo.default_motion_noise(cls), mo.default_measurement_noise(cls)
    z = truth[:, MEAS_IDX] + rng.normal(size=(len(truth), MEAS_DIM)) * me.std() * noise  # small noise
    x, P, mu = imm.init_state(z[:1], mo.initial_covariance_diag(mn, me)[None], arr.initial[None])
    turning = []
    for k in range(1, len(truth)):
        x0, P0, cb = imm.mix(x, P, mu, arr.markov[None])
        xp, Pp = imm.predict(x0, P0, np.array([dt]), mn.as_array()[None])
        x, P, mu, _ = imm.update(xp, Pp, cb, z[k:k + 1], me.R()[None], np.array([0]), arr.log_mu_floor)
        turning.append(mu[0, MODEL_INDEX["CTRV"]] + mu[0, MODEL_INDEX["CTRA"]])
    return np.array(turning)  # turning[k - 1] after frame k; the turn is frames n1+1 .. n1+n2


@pytest.mark.parametrize("cls,speed,omega", [
    ("car", 10.0, 0.3), ("car", 5.0, 0.4), ("bus", 8.0, 0.2), ("truck", 8.0, 0.2),
    ("bicycle", 5.0, 0.4), ("bicycle", 10.0, 0.3), ("motorcycle", 10.0, 0.3),
])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_turning_models_take_over_during_a_turn(cls: str, speed: float, omega: float, seed: int) -> None:
    n1, n2, n3 = 20, 12, 20
    p = simulate_turn(cls, speed, omega, seed, n1, n2, n3)
    before, turn, after = p[n1 - 6:n1], p[n1:n1 + n2], p[n1 + n2:]
    assert before.max() < 0.5, f"turning models already dominate on the straight: {np.round(before, 2)}"
    rise = int(np.argmax(turn > 0.5)) if np.any(turn > 0.5) else None
    assert rise is not None and rise <= 3, f"turn not recognised within 4 frames: {np.round(turn, 2)}"
    assert np.all(turn[rise + 2:] > 0.5), f"turning models lost the turn: {np.round(turn, 2)}"
    fall = int(np.argmax(after < 0.5)) if np.any(after < 0.5) else None
    assert fall is not None and fall <= 6, f"turning models still dominate after the turn: {np.round(after, 2)}"
    assert after[-8:].max() < 0.5


# ----------------------------------------------------------------------------- angles


def test_fusion_and_mixing_average_headings_on_the_circle() -> None:
    x = np.zeros((1, 4, STATE_DIM))
    x[0, :, THETA] = [np.pi - 0.1, -np.pi + 0.1, np.pi - 0.1, -np.pi + 0.1]
    P = np.repeat(np.eye(STATE_DIM)[None, None] * 0.01, 4, axis=1)
    xf, Pf = imm.fuse(x, P, np.array([[0.5, 0.5, 0.0, 0.0]]))
    assert abs(wrap_angle(xf[0, THETA] - np.pi)) < 1e-12, xf[0, THETA]
    np.testing.assert_allclose(Pf[0, THETA, THETA], 0.01 + 0.1 ** 2, rtol=1e-12)  # spread 0.1^2, not ~pi^2
    xf, _ = imm.fuse(x, P, np.array([[0.75, 0.25, 0.0, 0.0]]))
    np.testing.assert_allclose(wrap_angle(xf[0, THETA] - (np.pi - 0.05)), 0.0, atol=1e-12)
    PI = np.full((1, 4, 4), 0.25)
    x0, P0, cb = imm.mix(x, P, np.full((1, 4), 0.25), PI)
    np.testing.assert_allclose(wrap_angle(x0[0, :, THETA] - np.pi), 0.0, atol=1e-12)
    np.testing.assert_allclose(P0[0, :, THETA, THETA], 0.01 + 0.1 ** 2, rtol=1e-12)
    assert np.all(np.abs(x0[0, :, THETA]) <= np.pi)


def test_heading_flip_and_wrapped_innovation() -> None:
    arr = imm.default_imm_config("car").arrays()
    mn, me = mo.default_motion_noise("car"), mo.default_measurement_noise("car")
    z = np.array([[1.0, 2.0, 0.5, 1.9, 4.6, 1.7, 5.0, 0.1, np.pi - 0.02]])
    x, P, mu = imm.init_state(z, mo.initial_covariance_diag(mn, me)[None], arr.initial[None])
    x0, P0, cb = imm.mix(x, P, mu, arr.markov[None])
    xp, Pp = imm.predict(x0, P0, np.array([0.5]), mn.as_array()[None])
    z1 = z.copy()
    z1[0, :2] += z[0, 6:8] * 0.5
    z1[0, MEAS_THETA] = np.pi + 0.01  # a raw yaw just past +pi ...
    z_across = z1.copy()
    z_across[0, MEAS_THETA] = -np.pi + 0.01  # ... the same yaw across the cut: innovation 0.03, not 0.03 - 2 pi
    z_flipped = z1.copy()
    z_flipped[0, MEAS_THETA] = 0.01  # the box seen back to front
    R1 = me.R()[None]
    ref = imm.update(xp, Pp, cb, z1, R1, np.array([0]), arr.log_mu_floor)
    acr = imm.update(xp, Pp, cb, z_across, R1, np.array([0]), arr.log_mu_floor)
    flp = imm.update(xp, Pp, cb, z_flipped, R1, np.array([0]), arr.log_mu_floor)
    for out in (acr, flp):
        d = wrap_angle(out[0][..., THETA] - ref[0][..., THETA])
        np.testing.assert_allclose(d, 0.0, atol=1e-9)
        np.testing.assert_allclose(out[3], ref[3], rtol=1e-9)
    # the update moved the heading towards pi + 0.01 from pi - 0.02, by less than the innovation
    moved = wrap_angle(flp[0][0, :, THETA] - (np.pi - 0.02))
    assert np.all((moved > 0) & (moved < 0.03)), moved
    za, flipped = imm.align_heading(np.array([0.1, 0.1 + np.pi, 3.0, -3.0]), np.array([0.0, 0.0, -3.0, -3.0]))
    np.testing.assert_array_equal(flipped, [False, True, False, False])
    np.testing.assert_allclose(wrap_angle(za - [0.1, 0.1, 3.0, -3.0]), 0.0, atol=1e-15)


# ----------------------------------------------------------------------------- config


def test_default_configs_follow_design_section_4() -> None:
    for c in CLASSES:
        cfg = imm.default_imm_config(c)
        a = cfg.arrays()
        np.testing.assert_allclose(a.markov.sum(axis=1)[a.mask], 1.0, atol=1e-12)
        assert np.all(a.markov[~a.mask] == 0) and np.all(a.markov[:, ~a.mask] == 0)
        np.testing.assert_allclose(a.initial.sum(), 1.0)
    assert imm.default_imm_config("pedestrian").models == ("CTRA",)
    assert imm.default_imm_config("trailer").models == ("CA",)
    np.testing.assert_array_equal(imm.default_imm_config("trailer").arrays().mask, [False, True, False, False])
    assert imm.default_imm_config("car").initial == (0.04, 0.04, 0.12, 0.80)
    assert imm.default_imm_config("truck").initial == (0.04, 0.04, 0.42, 0.5)
    assert imm.default_imm_config("motorcycle").markov[2] == (0.05, 0.05, 0.8, 0.1)
    assert imm.default_imm_config("bus").markov[1] == (0.02, 0.95, 0.01, 0.02)


@pytest.mark.parametrize("data,key", [
    ({"models": ["CV", "XX"]}, "imm.models[1]"),
    ({"models": ["CV", "CV"], "markov": [[1, 0], [0, 1]], "initial": [0.5, 0.5]}, "imm.models"),
    ({"models": ["CV", "CA"], "markov": [[1.0]], "initial": [0.5, 0.5]}, "imm.markov"),
    ({"models": ["CV", "CA"], "markov": [[0.5, 0.4], [0.5, 0.5]], "initial": [0.5, 0.5]}, "imm.markov[0]"),
    ({"models": ["CV", "CA"], "markov": [[1.2, -0.2], [0.5, 0.5]], "initial": [0.5, 0.5]}, "imm.markov[0][0]"),
    ({"models": ["CV", "CA"], "markov": [[1, 0], [0, 1]], "initial": [0.5]}, "imm.initial"),
    ({"models": ["CV", "CA"], "markov": [[1, 0], [0, 1]], "initial": [0.6, 0.6]}, "imm.initial"),
    ({"mu_floor": 0.3}, "imm.mu_floor"),
])
def test_imm_config_validation_names_the_key(data: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        from_mapping(imm.IMMConfig, data, "imm")


def test_imm_config_from_mapping() -> None:
    cfg = from_mapping(imm.IMMConfig, {"models": ["CA", "CTRV"], "markov": [[0.9, 0.1], [0.2, 0.8]],
                                       "initial": [0.5, 0.5], "mu_floor": 0.0})
    a = cfg.arrays()
    np.testing.assert_array_equal(a.mask, [False, True, True, False])
    assert a.markov[1, 2] == 0.1 and a.markov[2, 1] == 0.2 and np.isneginf(a.log_mu_floor)

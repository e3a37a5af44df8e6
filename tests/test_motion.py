"""Motion models on the unified state: limits, exactness, Jacobians, process noise, configs."""

from __future__ import annotations

import numpy as np
import pytest

from immmot.filter import motion as mo
from immmot.config.yamlio import from_mapping
from immmot.errors import ConfigError
from immmot.state import (
    AX, AY, AZ, MEAS_IDX, OMEGA, STATE_DIM, THETA, VX, VY, VZ, W, X, Y, Z, wrap_angle,
)

ALL = list(mo.MODELS.values())
Q_PARAMS = mo.MotionNoise().as_array()


def random_states(rng: np.random.Generator, T: int, omega: np.ndarray | None = None) -> np.ndarray:
    x = np.zeros((T, STATE_DIM))
    x[:, [X, Y]] = rng.uniform(-50, 50, (T, 2))
    x[:, Z] = rng.uniform(-1, 2, T)
    x[:, [W, W + 1, W + 2]] = rng.uniform(0.5, 5, (T, 3))
    x[:, [VX, VY]] = rng.normal(0, 6, (T, 2))
    x[:, VZ] = rng.normal(0, 0.3, T)
    x[:, [AX, AY]] = rng.normal(0, 2, (T, 2))
    x[:, AZ] = rng.normal(0, 0.2, T)
    x[:, THETA] = rng.uniform(-2.5, 2.5, T)  # away from +-pi: finite differences do not cross the wrap
    x[:, OMEGA] = rng.normal(0, 0.8, T) if omega is None else omega
    return x


def num_jacobian(model: mo.MotionModel, x: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Central differences, step scaled to each component."""
    J = np.zeros((x.shape[0], STATE_DIM, STATE_DIM))
    for k in range(STATE_DIM):
        h = 1e-6 * np.maximum(1.0, np.abs(x[:, k]))
        e = np.zeros_like(x)
        e[:, k] = h
        d = model.f(x + e, dt) - model.f(x - e, dt)
        d[:, THETA] = wrap_angle(d[:, THETA])
        J[:, :, k] = d / (2 * h[:, None])
    return J


# ----------------------------------------------------------------------------- limits


@pytest.mark.parametrize("omega", [0.0, 1e-9, -1e-9])
def test_ctrv_straight_limit_equals_cv(omega: float) -> None:
    rng = np.random.default_rng(0)
    x = random_states(rng, 50, omega=np.full(50, omega))
    dt = rng.uniform(0.05, 3.0, 50)
    fv, fc = mo.CTRV.f(x, dt), mo.CV.f(x, dt)
    keep = np.array([i for i in range(STATE_DIM) if i != OMEGA])
    # CV holds omega at 0; CTRV keeps it. Everything else agrees (to O(omega) for omega != 0).
    tol = 0.0 if omega == 0.0 else 1e-7
    np.testing.assert_allclose(fv[:, keep], fc[:, keep], rtol=0, atol=tol)
    assert np.all(fv[:, OMEGA] == omega) and np.all(fc[:, OMEGA] == 0.0)
    Fv, Fc = mo.CTRV.jacobian(x, dt), mo.CV.jacobian(x, dt)
    np.testing.assert_allclose(Fv[:, keep][:, :, keep], Fc[:, keep][:, :, keep], rtol=0, atol=tol)
    # the omega column is the straight-line limit: p += J v dt^2/2, v += J v dt, theta += dt
    Jv = np.stack([-x[:, VY], x[:, VX]], axis=1)
    np.testing.assert_allclose(Fv[:, [X, Y], OMEGA], Jv * dt[:, None] ** 2 / 2, rtol=1e-15, atol=tol)
    np.testing.assert_allclose(Fv[:, [VX, VY], OMEGA], Jv * dt[:, None], rtol=1e-15, atol=tol)
    np.testing.assert_allclose(Fv[:, THETA, OMEGA], dt, rtol=1e-15)


def test_ctra_without_acceleration_equals_ctrv() -> None:
    rng = np.random.default_rng(1)
    x = random_states(rng, 60)
    x[:, [AX, AY, AZ]] = 0.0
    dt = rng.uniform(0.05, 3.0, 60)
    np.testing.assert_allclose(mo.CTRA.f(x, dt), mo.CTRV.f(x, dt), rtol=1e-14, atol=1e-12)
    keep = np.array([i for i in range(STATE_DIM) if i not in (AX, AY, AZ)])
    np.testing.assert_allclose(mo.CTRA.jacobian(x, dt)[:, keep][:, :, keep],
                               mo.CTRV.jacobian(x, dt)[:, keep][:, :, keep], rtol=1e-14, atol=1e-12)


def test_ca_without_acceleration_equals_cv() -> None:
    rng = np.random.default_rng(2)
    x = random_states(rng, 60)
    x[:, [AX, AY, AZ]] = 0.0
    dt = rng.uniform(0.05, 3.0, 60)
    np.testing.assert_allclose(mo.CA.f(x, dt), mo.CV.f(x, dt), rtol=0, atol=0)
    keep = np.array([i for i in range(STATE_DIM) if i not in (AX, AY, AZ)])
    np.testing.assert_array_equal(mo.CA.jacobian(x, dt)[:, keep][:, :, keep], mo.CV.jacobian(x, dt)[:, keep][:, :, keep])


def test_cv_and_ca_hold_unmodelled_components_at_zero() -> None:
    rng = np.random.default_rng(3)
    x = random_states(rng, 10)
    dt = np.full(10, 0.5)
    assert np.all(mo.CV.f(x, dt)[:, [AX, AY, AZ, OMEGA]] == 0)
    assert np.all(mo.CA.f(x, dt)[:, OMEGA] == 0)
    assert np.all(mo.CTRV.f(x, dt)[:, [AX, AY, AZ]] == 0)
    np.testing.assert_array_equal(mo.CV.f(x, dt)[:, THETA], x[:, THETA])
    np.testing.assert_allclose(mo.CTRA.f(x, dt)[:, THETA], wrap_angle(x[:, THETA] + x[:, OMEGA] * dt), atol=1e-15)


# ----------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_one_step_equals_two_half_steps(model: mo.MotionModel) -> None:
    rng = np.random.default_rng(4)
    x = random_states(rng, 80, omega=np.concatenate([rng.normal(0, 1.0, 60), np.zeros(10), rng.normal(0, 1e-4, 10)]))
    dt = rng.uniform(0.05, 4.0, 80)
    one = model.f(x, dt)
    two = model.f(model.f(x, dt / 2), dt / 2)
    d = one - two
    d[:, THETA] = wrap_angle(d[:, THETA])
    np.testing.assert_allclose(d, 0.0, atol=1e-10)


def test_ctrv_reproduces_a_circle_exactly() -> None:
    c = np.array([12.0, -7.0])
    r, omega, alpha, dt = 23.0, -0.37, 0.8, 0.5
    speed = r * abs(omega)

    def on_circle(t: float) -> np.ndarray:
        ph = alpha + omega * t
        s = np.zeros(STATE_DIM)
        s[[X, Y]] = c + r * np.array([np.cos(ph), np.sin(ph)])
        s[[VX, VY]] = r * omega * np.array([-np.sin(ph), np.cos(ph)])
        s[Z], s[[W, W + 1, W + 2]] = 0.8, [1.9, 4.5, 1.6]
        s[THETA] = wrap_angle(np.arctan2(s[VY], s[VX]))
        s[OMEGA] = omega
        return s

    s = on_circle(0.0)[None]
    assert np.isclose(np.hypot(s[0, VX], s[0, VY]), speed)
    for k in range(1, 101):  # 50 s, almost three laps
        s = mo.CTRV.f(s, np.array([dt]))
        ref = on_circle(k * dt)
        d = s[0] - ref
        d[THETA] = wrap_angle(d[THETA])
        np.testing.assert_allclose(d, 0.0, atol=1e-9)


def test_turn_integrals_match_quadrature_and_are_continuous() -> None:
    phis = np.array([0.0, 1e-12, 1e-6, 1e-3, 0.1, mo.PHI_SERIES * (1 - 1e-12), mo.PHI_SERIES * (1 + 1e-12),
                     0.5, 1.0, 2.5, -0.2, -3.0, 7.0])
    got = mo.turn_integrals(phis)
    # 40-point Gauss-Legendre on [0, 1]: exact to rounding for these entire integrands
    u, wq = np.polynomial.legendre.leggauss(40)
    u, wq = 0.5 * (u + 1), 0.5 * wq
    for n in range(3):
        c = (wq * u ** n * np.cos(phis[:, None] * u)).sum(axis=1)
        s = (wq * u ** n * np.sin(phis[:, None] * u)).sum(axis=1)
        np.testing.assert_allclose(got[n].real, c, rtol=1e-13, atol=1e-17)
        np.testing.assert_allclose(got[n].imag, s, rtol=1e-12, atol=1e-17)
    np.testing.assert_allclose(got[3], np.exp(1j * phis), rtol=1e-15)
    # continuity across the series threshold, from both sides
    lo, hi = mo.turn_integrals(np.array([mo.PHI_SERIES * (1 - 1e-13), mo.PHI_SERIES * (1 + 1e-13)])).T
    np.testing.assert_allclose(lo, hi, rtol=1e-12)


def test_f_and_jacobian_continuous_across_threshold() -> None:
    rng = np.random.default_rng(5)
    dt = np.full(2, 0.5)
    base = random_states(rng, 1)
    om = mo.PHI_SERIES / 0.5 * np.array([1 - 1e-12, 1 + 1e-12])
    x = np.repeat(base, 2, axis=0)
    x[:, OMEGA] = om
    for model in (mo.CTRV, mo.CTRA):
        f, F = model.f(x, dt), model.jacobian(x, dt)
        np.testing.assert_allclose(f[0], f[1], rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(F[0], F[1], rtol=1e-10, atol=1e-11)


# ----------------------------------------------------------------------------- Jacobians


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_jacobian_matches_central_differences(model: mo.MotionModel) -> None:
    rng = np.random.default_rng(6)
    dt = np.concatenate([np.full(40, 0.5), rng.uniform(0.05, 3.0, 40)])
    omega = np.concatenate([
        rng.normal(0, 1.5, 30),  # large
        rng.normal(0, 1e-3, 10),  # small
        np.zeros(5),
        # |omega dt| just below and above the series threshold
        mo.PHI_SERIES / dt[45:80] * rng.choice([-1, 1], 35) * (1 + rng.uniform(-1e-3, 1e-3, 35)),
    ])
    x = random_states(rng, 80, omega=omega)
    Fa = model.jacobian(x, dt)
    Fn = num_jacobian(model, x, dt)
    np.testing.assert_allclose(Fa, Fn, rtol=1e-6, atol=1e-6)


def test_jacobian_omega_column_is_nonzero_where_it_should_be() -> None:
    # guards against a "Jacobian" that silently drops d/domega (finite differences would catch
    # it too; this names the failure)
    x = random_states(np.random.default_rng(7), 5)
    F = mo.CTRA.jacobian(x, np.full(5, 0.5))
    assert np.all(np.abs(F[:, [X, Y, VX, VY], OMEGA]).sum(axis=1) > 0)


# ----------------------------------------------------------------------------- process noise


def straight_line_reference_Q(model: mo.MotionModel, x0: np.ndarray, dt: float, q: np.ndarray) -> np.ndarray:
    """Q = int_0^dt Phi(dt, s) L q L^T Phi(dt, s)^T ds by 12-point Gauss-Legendre, omega = 0.

    ``Phi(dt, s)`` is the model's own Jacobian from the state reached at ``s`` over ``dt - s``;
    plus the prior-variance resets of the held-at-zero components (not a continuous noise).
    """
    p = dict(zip(mo.NOISE_PARAMS, q))
    jerk = model.name in ("CA", "CTRA")
    turn = model.name in ("CTRV", "CTRA")
    chans = []  # (state index the white noise drives, PSD)
    for ax_, vx_, qa, qj in ((AX, VX, "q_acc", "q_jerk"), (AY, VY, "q_acc", "q_jerk"), (AZ, VZ, "q_acc_z", "q_jerk_z")):
        chans.append((ax_, p[qj]) if jerk else (vx_, p[qa]))
    chans.append((THETA, p["q_yaw"]))
    chans += [(W, p["q_size"]), (W + 1, p["q_size"]), (W + 2, p["q_size"])]
    if turn:
        chans.append((OMEGA, p["q_omega"]))
    nodes, weights = np.polynomial.legendre.leggauss(12)
    s_nodes = 0.5 * dt * (nodes + 1)
    Q = np.zeros((STATE_DIM, STATE_DIM))
    for s, wgt in zip(s_nodes, 0.5 * dt * weights):
        xs = model.f(x0[None], np.array([s]))
        Phi = model.jacobian(xs, np.array([dt - s]))[0]
        for idx, psd in chans:
            g = Phi[:, idx]
            Q += wgt * psd * np.outer(g, g)
    if not jerk:
        Q[AX, AX] += p["var_acc"]
        Q[AY, AY] += p["var_acc"]
        Q[AZ, AZ] += p["var_acc_z"]
    if not turn:
        Q[OMEGA, OMEGA] += p["var_omega"]
    return Q


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_Q_is_the_integrated_white_noise_on_a_straight_line(model: mo.MotionModel) -> None:
    rng = np.random.default_rng(8)
    q = mo.MotionNoise(q_acc=0.7, q_acc_z=0.2, q_jerk=1.3, q_jerk_z=0.3, q_omega=0.11, q_yaw=0.02,
                       q_size=0.05, std_acc=1.5, std_acc_z=0.4, std_omega=0.6).as_array()
    for dt in (0.1, 0.5, 2.0):
        x = random_states(rng, 1, omega=np.zeros(1))[0]
        Q = model.Q(x[None], np.array([dt]), q)[0]
        np.testing.assert_allclose(Q, straight_line_reference_Q(model, x, dt, q), rtol=1e-11, atol=1e-13)


def test_each_model_slot_takes_its_own_noise_row() -> None:
    """``q (T, M, NQ)``: slot m's Q is its model's integrated white noise with row m's parameters (on a straight
    line, the quadrature reference; turning, the model alone with that row); ``q (T, NQ)`` is every slot's."""
    rng = np.random.default_rng(13)
    T = 4
    rows = [mo.MotionNoise(q_acc=0.3 * f, q_acc_z=0.1 * f, q_jerk=2.0 / f, q_jerk_z=0.2 / f, q_omega=0.05 * f,
                           q_yaw=0.03 / f, q_size=0.02, std_acc=0.5 * f, std_acc_z=0.2 * f,
                           std_omega=0.4 / f).as_array() for f in (1.0, 3.0, 0.5, 6.0)]
    q4 = np.broadcast_to(np.stack(rows), (T, 4, mo.NQ))
    x = random_states(rng, T, omega=np.zeros(T))
    Q = mo.process_noise(np.repeat(x[:, None], 4, axis=1), np.full(T, 0.5), q4)
    for m, model in enumerate(ALL):
        for t in range(T):
            np.testing.assert_allclose(Q[t, m], straight_line_reference_Q(model, x[t], 0.5, rows[m]),
                                       rtol=1e-11, atol=1e-13)
    x = random_states(rng, T)  # turning
    dt = rng.uniform(0.1, 2.0, T)
    x4 = np.repeat(x[:, None], 4, axis=1)
    Q = mo.process_noise(x4, dt, q4)
    for m, model in enumerate(ALL):
        np.testing.assert_allclose(Q[:, m], model.Q(x, dt, rows[m]), rtol=1e-12, atol=1e-14)
    Pv = rng.normal(size=(T, 4, STATE_DIM, STATE_DIM)).transpose(0, 1, 3, 2)  # not C-contiguous: the other branch
    before = Pv.copy()
    mo.add_process_noise(Pv, x4, dt, q4)
    np.testing.assert_allclose(Pv - before, Q, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(mo.process_noise(x4, dt, q4[:, 1]),
                                  mo.process_noise(x4, dt, np.repeat(q4[:, 1:2], 4, 1)))
    with pytest.raises(ValueError, match="expected q"):
        mo.process_noise(x4, dt, q4[:, :3])


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_Q_symmetric_psd(model: mo.MotionModel) -> None:
    rng = np.random.default_rng(9)
    x = random_states(rng, 200)
    dt = rng.choice([0.05, 0.5, 1.0, 3.0, 10.0], 200)
    q = np.stack([mo.default_motion_noise(c).as_array() for c in rng.choice(
        ["car", "bus", "pedestrian", "bicycle", "truck", "trailer", "motorcycle"], 200)])
    Q = model.Q(x, dt, q)
    np.testing.assert_array_equal(Q, np.swapaxes(Q, 1, 2))
    ev = np.linalg.eigvalsh(Q)
    assert np.all(ev >= -1e-12 * ev.max(axis=1, keepdims=True))
    assert np.all(ev > 0), "every component gets some process noise or prior variance"


def test_Q_grows_with_dt_and_speed() -> None:
    x = np.zeros((2, STATE_DIM))
    x[:, VX] = [1.0, 10.0]
    Q = mo.CTRV.Q(x, np.full(2, 0.5), Q_PARAMS)
    assert Q[1, VY, VY] > Q[0, VY, VY]  # turn-rate noise widens the lateral velocity with speed
    assert np.isclose(Q[1, VX, VX], Q[0, VX, VX])  # not along the track
    Q2 = mo.CA.Q(x[:1], np.array([1.0]), Q_PARAMS)
    Q1 = mo.CA.Q(x[:1], np.array([0.5]), Q_PARAMS)
    assert np.all(np.diag(Q2[0]) >= np.diag(Q1[0]))


# ----------------------------------------------------------------------------- measurement, configs


def test_innovation_cov_is_sub_block() -> None:
    rng = np.random.default_rng(10)
    A = rng.normal(size=(3, STATE_DIM, STATE_DIM))
    P = A @ A.transpose(0, 2, 1)
    H = np.zeros((9, STATE_DIM))
    H[np.arange(9), MEAS_IDX] = 1
    R = mo.MeasurementNoise().R()
    np.testing.assert_allclose(mo.innovation_cov(P, R), H @ P @ H.T + R, rtol=1e-15)
    x = rng.normal(size=(3, STATE_DIM))
    np.testing.assert_array_equal(mo.measure(x), (H @ x[..., None])[..., 0])


def test_default_noise_per_class_and_validation() -> None:
    for cls in ("bicycle", "bus", "car", "motorcycle", "pedestrian", "trailer", "truck"):
        n, m = mo.default_motion_noise(cls), mo.default_measurement_noise(cls)
        assert np.all(n.as_array() > 0) and np.all(m.std() > 0)
        d = mo.initial_covariance_diag(n, m)
        assert d.shape == (STATE_DIM,) and np.all(d > 0)
    with pytest.raises(KeyError):
        mo.default_motion_noise("tram")
    with pytest.raises(ConfigError, match="motion.q_omega"):
        from_mapping(mo.MotionNoise, {"q_omega": 0.0}, "motion")
    with pytest.raises(ConfigError, match="std_vxy"):
        from_mapping(mo.MeasurementNoise, {"std_vxy": -1})
    with pytest.raises(ConfigError, match="unknown key"):
        from_mapping(mo.MotionNoise, {"q_accel": 1.0})
    assert from_mapping(mo.MotionNoise, {"q_acc": 3}).q_acc == 3.0
    table = mo.noise_table([mo.default_motion_noise("car"), mo.default_motion_noise("bus")])
    assert table.shape == (2, mo.NQ)

"""The compiled IMM kernels (numba) against the numpy reference functions, to 1e-10.

``cycle.predict_step`` / ``cycle.update_step`` run the kernels; ``use_numba=False`` runs the
reference (``imm.mix`` -> ``imm.predict``, ``imm.update``), which tests/test_imm.py checks against filterpy.
"""

from __future__ import annotations

import numpy as np
import pytest

from immmot import backend
from immmot.filter import compact, cycle, imm, kernels
from immmot.filter import motion as mo
from immmot.classes import TRACKING_CLASSES
from immmot.config.tree import TrackerConfig
from immmot.frames import Detections, Frame
from immmot.state import MEAS_DIM, MEAS_IDX, STATE_DIM, THETA
from immmot.tracker import Tracker

pytest.importorskip("numba")  # a declared dependency; the reference path needs no compiler

TOL = 1e-10


def close(a: np.ndarray, b: np.ndarray, tol: float = TOL) -> None:
    """Same shape, same non-finite entries, finite entries within ``tol`` relative to the largest
    magnitude of their trailing matrix / vector (entries of a covariance differ by many decades)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    fin = np.isfinite(b)
    np.testing.assert_array_equal(np.isfinite(a), fin)
    np.testing.assert_array_equal(a[~fin], b[~fin])
    axes = tuple(range(max(b.ndim - 2, 1), b.ndim)) if b.ndim > 1 else None
    scale = np.maximum(1.0, np.max(np.abs(np.where(fin, b, 0.0)), axis=axes, keepdims=True, initial=0.0))
    err = np.abs(np.where(fin, a, 0.0) - np.where(fin, b, 0.0)) / scale
    assert err.max(initial=0.0) <= tol, f"max relative error {err.max():.3e}"


def _class_tables() -> tuple[np.ndarray, ...]:
    cfg = TrackerConfig()
    arr = imm.stack_arrays([cfg.motion.imm_for(c) for c in TRACKING_CLASSES])
    cm = [cfg.motion.classes[c] for c in TRACKING_CLASSES]
    q = mo.noise_table([c.noise for c in cm])
    R = np.stack([c.measurement.R() for c in cm])
    return arr.markov, arr.initial, arr.mask, arr.log_mu_floor, q, R


def _states(T: int, seed: int, shared_sizes: bool = False) -> dict:
    """Random IMM states of every class (single-model and 4-model masks), headings near +-pi,
    turn rates on both sides of the series threshold, covariances with all correlations
    (``shared_sizes``: except the size block, decoupled and equal in every model, as the tracker's)."""
    rng = np.random.default_rng(seed)
    PI_c, mu0_c, mask_c, floor_c, q_c, R_c = _class_tables()
    lab = rng.integers(0, len(TRACKING_CLASSES), T)
    x = np.zeros((T, 4, STATE_DIM))
    x[..., :3] = rng.uniform(-80, 80, (T, 1, 3)) + rng.normal(0, 0.5, (T, 4, 3))
    x[..., 3:6] = rng.uniform(0.5, 10, (T, 1, 3))
    x[..., 6:12] = rng.normal(0, 4, (T, 4, 6))
    x[..., THETA] = rng.uniform(-np.pi, np.pi, (T, 1)) + rng.normal(0, 0.2, (T, 4))
    x[: T // 4, :, THETA] = np.pi - 0.05 + rng.normal(0, 0.08, (T // 4, 4))  # headings straddling +-pi
    x[..., THETA] = mo.wrap(x[..., THETA])
    x[..., 13] = rng.normal(0, 0.5, (T, 4)) * rng.choice([0.0, 0.1, 1.0, 3.0], (T, 1))  # |omega dt| < and > 0.3
    A = rng.normal(0, 1, (T, 4, STATE_DIM, STATE_DIM)) * rng.uniform(0.05, 2, (T, 4, 1, STATE_DIM))
    P = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(STATE_DIM)
    if shared_sizes:
        P[:, :, 3:6, :] = 0.0
        P[:, :, :, 3:6] = 0.0
        P[:, :, [3, 4, 5], [3, 4, 5]] = rng.uniform(0.01, 2.0, (T, 1, 3))
    mask = mask_c[lab]
    mu = rng.dirichlet(np.ones(4), T) * mask
    mu /= mu.sum(axis=1, keepdims=True)
    mu[: T // 8] = mu0_c[lab[: T // 8]]
    return dict(x=x, P=P, mu=mu, PI=PI_c[lab], mask=mask, q=q_c[lab], lab=lab, floor=floor_c[lab], R_c=R_c, rng=rng)


@pytest.mark.parametrize("dt", [0.5, 0.05, 1.7])
@pytest.mark.parametrize("shared", [True, False])
def test_predict_step_matches_mix_then_predict(dt: float, shared: bool) -> None:
    """The tracker's kind of state (sizes shared and decoupled) runs the compiled kernel; any other
    state (random correlations everywhere) the reference. Both equal mix -> predict."""
    s = _states(90, seed=int(dt * 100), shared_sizes=shared)
    T = len(s["x"])
    assert compact.shared_size_structure(s["x"], s["P"], s["mu"]).all() == shared
    assert not compact.shared_size_structure(s["x"], s["P"], s["mu"]).any() or shared
    dts = np.full(T, dt)
    dts[::7] = 0.25  # per-track dt
    ref = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], dts, s["q"], use_numba=False)
    got = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], dts, s["q"], use_numba=True)
    for g, r in zip(got, ref):
        close(g, r)
    np.testing.assert_array_equal(got[1], np.swapaxes(got[1], -1, -2))  # symmetric by construction
    np.testing.assert_array_equal(got[2] == 0, ref[2] == 0)  # masked models: c_bar exactly 0 in both
    if shared:  # the kernel keeps the structure exactly (the reference only to rounding)
        assert compact.shared_size_structure(got[0], got[1], got[2]).all()
        assert not compact.shared_size_structure(ref[0], ref[1], ref[2]).all()


def test_predict_step_src_rows_and_out_buffer() -> None:
    s = _states(40, seed=3, shared_sizes=True)
    T = len(s["x"])
    dt = np.full(T, 0.5)
    src = np.random.default_rng(0).permutation(T + 7)[:T]
    Pbig = np.zeros((T + 7, 4, STATE_DIM, STATE_DIM))
    Pbig[src] = s["P"]
    out = np.full((T + 5, 4, STATE_DIM, STATE_DIM), 7.0)
    ref = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], dt, s["q"], use_numba=False)
    for use in (True, False):
        buf = out.copy()
        got = cycle.predict_step(s["x"], Pbig, s["mu"], s["PI"], s["mask"], dt, s["q"], src=src, out=buf, use_numba=use)
        assert np.shares_memory(got[1], buf) and got[1].shape[0] == T
        np.testing.assert_array_equal(buf[T:], 7.0)  # rows behind Pp untouched
        for g, r in zip(got, ref):
            close(g, r)


def test_compact_layout_round_trip_and_init() -> None:
    """pack/unpack are exact on the shared structure; init_compact is init_state packed."""
    s = _states(30, seed=4, shared_sizes=True)
    cov = compact.pack_cov(s["P"], s["mu"])
    assert cov.core.shape == (30, 4, 11, 11) and cov.size.shape == (30, 3)
    np.testing.assert_array_equal(compact.unpack_cov(cov), s["P"])
    np.testing.assert_array_equal(compact.CORE, [0, 1, 2, 6, 7, 8, 9, 10, 11, 12, 13])
    z = s["rng"].normal(0, 3, (5, MEAS_DIM))
    z[:, 3:6] = np.abs(z[:, 3:6]) + 0.5
    P0 = s["rng"].uniform(0.1, 3.0, (5, STATE_DIM))
    mu0 = s["mu"][:5]
    xf, Pf, muf = imm.init_state(z, P0, mu0)
    xc, cc, muc = compact.init_compact(z, P0, mu0)
    np.testing.assert_array_equal(xc, xf)
    np.testing.assert_array_equal(muc, muf)
    np.testing.assert_array_equal(compact.unpack_cov(cc), Pf)
    # correlated sizes are not the structure: packing would drop them, so the full API never packs them
    g = _states(30, seed=5)
    assert not compact.shared_size_structure(g["x"], g["P"], g["mu"]).any()


@pytest.mark.parametrize("use", [True, False])
def test_predict_and_update_compact_match_the_reference(use: bool) -> None:
    """The compact entry points the tracker calls, with ``src`` rows and ``out`` buffers, on both paths."""
    s = _states(70, seed=9, shared_sizes=True)
    T = len(s["x"])
    dt = np.full(T, 0.5)
    dt[::5] = 0.1
    ref_x, ref_P, ref_c = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], dt, s["q"], use_numba=False)
    src = np.random.default_rng(1).permutation(T + 4)[:T]
    big = compact.empty_compact(T + 4)
    packed = compact.pack_cov(s["P"], s["mu"])
    big.core[src], big.size[src] = packed.core, packed.size
    out = compact.empty_compact(T + 3)
    out.core[T:], out.size[T:] = 5.0, 5.0
    xp, cp, cb = cycle.predict_compact(s["x"], big, s["mu"], s["PI"], s["mask"], dt, s["q"], src=src, out=out,
                                     use_numba=use)
    assert np.shares_memory(cp.core, out.core) and np.shares_memory(cp.size, out.size)
    np.testing.assert_array_equal(out.core[T:], 5.0)
    np.testing.assert_array_equal(out.size[T:], 5.0)
    close(xp, ref_x)
    close(cb, ref_c)
    close(compact.unpack_cov(cp), ref_P)
    rows = np.sort(s["rng"].choice(T, 50, replace=False))
    z = xp[rows, 0][:, MEAS_IDX] + s["rng"].normal(0, 0.5, (len(rows), MEAS_DIM))
    z[::4, 8] = mo.wrap(z[::4, 8] + np.pi)  # heading flips
    R = s["R_c"][s["lab"][rows]]
    ref = imm.update(ref_x, ref_P, ref_c, z, R, rows, s["floor"], s["mask"])
    x, cu, mu, ll = cycle.update_compact(xp, cp, cb, z, R, rows, s["floor"], s["mask"], inplace=True, use_numba=use)
    assert x is xp and cu.core is cp.core
    live = (cb > 0) & s["mask"]
    close(x[live], ref[0][live])
    close(compact.unpack_cov(cu)[live], ref[1][live])
    close(mu, ref[2])
    close(ll, ref[3])
    # R given as its diagonals: the same update
    xd, cd, mud, lld = cycle.update_compact(ref_x.copy(), compact.pack_cov(ref_P, ref_c), ref_c, z,
                                          np.diagonal(R, axis1=1, axis2=2).copy(), rows, s["floor"], s["mask"],
                                          use_numba=use)
    close(xd[live], ref[0][live])
    close(mud, ref[2])
    close(lld, ref[3])
    Rc = R.copy()
    Rc[:, 0, 1] = Rc[:, 1, 0] = 0.01
    with pytest.raises(ValueError, match="diagonal"):
        cycle.update_compact(xp, cp, cb, z, Rc, rows, s["floor"], s["mask"], use_numba=use)


def _update_inputs(seed: int, general_R: bool = False, shared: bool = True) -> tuple:
    s = _states(80, seed=seed, shared_sizes=shared)
    rng = s["rng"]
    T = len(s["x"])
    xp, Pp, cb = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], np.full(T, 0.5), s["q"],
                                    use_numba=True)
    rows = np.sort(rng.choice(T, 55, replace=False))
    z = xp[rows, 0][:, MEAS_IDX] + rng.normal(0, 0.5, (len(rows), MEAS_DIM))
    z[::3, 8] += np.pi  # heading flips
    z[:, 8] = mo.wrap(z[:, 8])
    R = s["R_c"][s["lab"][rows]]
    if general_R:
        B = rng.normal(0, 0.05, (len(rows), MEAS_DIM, MEAS_DIM))
        R = R + B @ np.swapaxes(B, -1, -2)
    return xp, Pp, cb, z, R, rows, s["floor"], s["mask"]


def _live_slots_close(got: tuple, ref: tuple, c_bar: np.ndarray, rows: np.ndarray | None = None) -> None:
    """``got`` equals the reference on the live slots (c_bar > 0); on dead slots only the means
    (predict) or nothing (update: the dead slots keep their prediction) are compared."""
    live = c_bar > 0
    close(got[0][live], ref[0][live])
    close(got[1][live], ref[1][live])
    for g, r in zip(got[2:], ref[2:]):
        close(g, r)


@pytest.mark.parametrize("shared", [True, False])
def test_predict_step_dead_slots(shared: bool) -> None:
    """Dead slots (masked models) get the reference mean and a copy of the heaviest live covariance."""
    s = _states(90, seed=21, shared_sizes=shared)
    T = len(s["x"])
    x0, P0, cb = imm.mix(s["x"], s["P"], s["mu"], s["PI"], s["mask"])
    xr, Pr = imm.predict(x0, P0, np.full(T, 0.5), s["q"])
    for use in (True, False):
        xp, Pp, c_bar = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], np.full(T, 0.5), s["q"],
                                         use_numba=use)
        close(xp, xr)
        _live_slots_close((xp, Pp, c_bar), (xr, Pr, cb), cb)
        dead = ~(cb > 0)
        assert dead.any()
        top = np.argmax(cb, axis=1)
        t, j = np.nonzero(dead)
        np.testing.assert_array_equal(Pp[t, j], Pp[t, top[t]])


@pytest.mark.parametrize("general_R,shared", [(False, True), (True, True), (False, False)])
def test_update_step_matches_update(general_R: bool, shared: bool) -> None:
    """The kernel (diagonal R, shared sizes: the tracker's case) and the reference fallback (a correlated R,
    correlated sizes) both equal :func:`imm.update` on the live slots; dead slots keep the prediction."""
    xp, Pp, cb, z, R, rows, floor, mask = _update_inputs(5, general_R, shared)
    ref = cycle.update_step(xp, Pp, cb, z, R, rows, floor, mask, use_numba=False)
    xp0, Pp0 = xp.copy(), Pp.copy()
    got = cycle.update_step(xp, Pp, cb, z, R, rows, floor, mask, use_numba=True)
    np.testing.assert_array_equal(xp, xp0)  # not in place unless asked
    np.testing.assert_array_equal(Pp, Pp0)
    for g, r in zip(got, ref):
        close(g, r)
    assert np.isneginf(got[3]).any()  # masked models: loglik -inf, like the reference
    np.testing.assert_array_equal(got[1], np.swapaxes(got[1], -1, -2))
    # against the plain reference: the same on live slots, mu and loglik; dead slots keep the prediction
    pure = imm.update(xp, Pp, cb, z, R, rows, floor, mask)
    live = (cb > 0) & mask
    close(got[0][live], pure[0][live])
    close(got[1][live], pure[1][live])
    close(got[2], pure[2])
    close(got[3], pure[3])
    np.testing.assert_array_equal(got[0][~live], xp[~live])
    np.testing.assert_array_equal(got[1][~live], Pp[~live])
    if shared and not general_R:
        assert compact.shared_size_structure(got[0], got[1], got[2]).all()


def test_update_step_inplace_and_edge_cases() -> None:
    xp, Pp, cb, z, R, rows, floor, mask = _update_inputs(8)
    ref = cycle.update_step(xp, Pp, cb, z, R, rows, floor, mask, use_numba=False)
    for use in (True, False):
        xb, Pb = xp.copy(), Pp.copy()
        got = cycle.update_step(xb, Pb, cb, z, R, rows, floor, mask, inplace=True, use_numba=use)
        assert got[0] is xb and got[1] is Pb
        for g, r in zip(got, ref):
            close(g, r)
    # every track matched, in order (the reference's no-gather branch)
    T = len(xp)
    every = np.arange(T)
    ze = xp[:, 0][:, MEAS_IDX] + 0.1
    Re = np.broadcast_to(R[:1], (T, MEAS_DIM, MEAS_DIM))
    for g, r in zip(cycle.update_step(xp, Pp, cb, ze, Re, every, floor, mask, use_numba=True),
                    cycle.update_step(xp, Pp, cb, ze, Re, every, floor, mask, use_numba=False)):
        close(g, r)
    # nothing matched
    none = np.zeros(0, np.intp)
    z0, R0 = np.zeros((0, 9)), np.zeros((0, 9, 9))
    for g, r in zip(cycle.update_step(xp, Pp, cb, z0, R0, none, floor, mask, use_numba=True),
                    imm.update(xp, Pp, cb, z0, R0, none, floor, mask)):
        close(g, r)
    # a non positive definite innovation covariance is an error in both
    Rbad = R.copy()
    Rbad[0] = -1e9 * np.eye(MEAS_DIM)
    with pytest.raises(np.linalg.LinAlgError):
        imm.update(xp, Pp, cb, z, Rbad, rows, floor, mask)
    with pytest.raises(np.linalg.LinAlgError):
        cycle.update_step(xp, Pp, cb, z, Rbad, rows, floor, mask, use_numba=True)


def test_repeated_cycles_stay_close() -> None:
    """Ten full cycles fed back into themselves: the two paths do not drift apart."""
    s = _states(60, seed=11, shared_sizes=True)
    T = len(s["x"])
    rng = np.random.default_rng(2)
    state = {True: (s["x"], s["P"], s["mu"]), False: (s["x"], s["P"], s["mu"])}
    for _ in range(10):
        rows = np.sort(rng.choice(T, 40, replace=False))
        noise = rng.normal(0, 0.3, (len(rows), MEAS_DIM))
        for use in (True, False):
            x, P, mu = state[use]
            xp, Pp, cb = cycle.predict_step(x, P, mu, s["PI"], s["mask"], np.full(T, 0.5), s["q"], use_numba=use)
            z = xp[rows, 0][:, MEAS_IDX] + noise
            R = s["R_c"][s["lab"][rows]]
            x, P, mu, _ = cycle.update_step(xp, Pp, cb, z, R, rows, s["floor"], s["mask"], use_numba=use)
            state[use] = (x, P, mu)
    for g, r in zip(state[True], state[False]):
        close(g, r, 1e-9)


def test_tracker_reports_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """The tracker on kernels and on the numpy reference: same ids, matches, events; boxes to 1e-9."""
    rng = np.random.default_rng(4)
    n, K = 25, 12
    xy = rng.uniform(-60, 60, (n, 2))
    vel = rng.normal(0, 5, (n, 2))
    lab = rng.integers(0, len(TRACKING_CLASSES), n)
    frames = []
    for k in range(K):
        seen = rng.random(n) > 0.15
        m = int(seen.sum())
        boxes = np.zeros((m, 7))
        boxes[:, :2] = xy[seen] + k * 0.5 * vel[seen] + rng.normal(0, 0.2, (m, 2))
        boxes[:, 2] = 0.8
        boxes[:, 3:6] = (1.9, 4.5, 1.6)
        boxes[:, 6] = np.arctan2(vel[seen, 1], vel[seen, 0]) + rng.normal(0, 0.05, m)
        det = Detections(boxes, vel[seen] + rng.normal(0, 0.3, (m, 2)), rng.uniform(0.3, 0.9, m), lab[seen])
        frames.append(Frame("s", k, 0.5 * k, f"s-{k}", np.eye(4), np.eye(4), det))
    import immmot.tracker as tracker_module

    def plain_predict(x, C, mu, PI, mask, dt, q, *, src=None, out=None):
        x0, P0, c_bar = imm.mix(x, compact.unpack_cov(C.take(src)), mu, PI, mask)
        xp, Pp = imm.predict(x0, P0, dt, q)
        packed = compact.pack_cov(Pp, c_bar)
        T = len(xp)
        out.core[:T], out.size[:T] = packed.core, packed.size
        return xp, compact.CompactCov(out.core[:T], out.size[:T]), c_bar

    def plain_update(xp, Cp, c_bar, z, R, rows, floor, mask, *, inplace):
        assert R.shape == (len(rows), 4, MEAS_DIM)  # the tracker passes each model's R as its diagonal
        Rf = np.zeros(R.shape + (MEAS_DIM,))
        Rf[..., np.arange(MEAS_DIM), np.arange(MEAS_DIM)] = R
        R = Rf
        x, P, mu, ll = imm.update(xp, compact.unpack_cov(Cp), c_bar, z, R, rows, floor, mask)
        packed = compact.pack_cov(P, c_bar)
        xp[...], Cp.core[...], Cp.size[...] = x, packed.core, packed.size
        return xp, Cp, mu, ll

    reports = {}
    for use in (True, False, "plain"):
        monkeypatch.setattr(backend, "USE_NUMBA", use is True)
        if use == "plain":  # mix -> predict -> update as they are, dead slots included
            monkeypatch.setattr(tracker_module, "predict_compact", plain_predict)
            monkeypatch.setattr(tracker_module, "update_compact", plain_update)
        tr = Tracker()
        reports[use] = [tr.step(f) for f in frames]
    for a, b, c in zip(reports[True], reports[False], reports["plain"]):
        for name in ("track_id", "matched_det", "track_status", "pred_box", "pred_model_box", "track_box", "mu_post",
                     "loglik", "died_box"):
            close(getattr(b, name), getattr(c, name), 1e-12)
        np.testing.assert_array_equal(a.track_id, b.track_id)
        np.testing.assert_array_equal(a.matched_det, b.matched_det)
        np.testing.assert_array_equal(a.track_status, b.track_status)
        np.testing.assert_array_equal(a.events.track_id, b.events.track_id)
        assert a.events.kind == b.events.kind and a.events.reason == b.events.reason
        close(a.track_box, b.track_box, 1e-9)
        close(a.pred_model_box, b.pred_model_box, 1e-9)
        close(a.track_mu, b.track_mu, 1e-9)
        close(a.loglik, b.loglik, 1e-9)


def test_fused_mean_matches_fuse() -> None:
    """The compiled fused mean, its numpy path and the means of :func:`imm.fuse` agree (headings straddling
    +-pi included); weights need not be normalised; the heading is wrapped to [-pi, pi)."""
    s = _states(80, seed=13, shared_sizes=True)
    w = s["mu"] * np.random.default_rng(3).uniform(0.5, 3.0, (80, 1))
    ref, _ = imm.fuse(s["x"], s["P"], w)
    for use in (True, False):
        got = cycle.fused_mean(s["x"], w, use_numba=use)
        close(got[:, :THETA], ref[:, :THETA], 1e-12)
        np.testing.assert_allclose(mo.wrap(got[:, THETA] - ref[:, THETA]), 0.0, atol=1e-12)
        assert np.all((got[:, THETA] >= -np.pi) & (got[:, THETA] < np.pi))
    assert cycle.fused_mean(np.zeros((0, 4, STATE_DIM)), np.zeros((0, 4))).shape == (0, STATE_DIM)


def test_floor_kernel_matches_floor_probabilities() -> None:
    """The compiled floor (rows with an entry below the floor, masked entries, several passes) equals the
    numpy projection; rows already above the floor are left as they are."""
    rng = np.random.default_rng(17)
    T = 400
    mu = rng.dirichlet(np.full(4, 0.3), T)
    mu[::5, 0] = 0.0
    active = rng.random((T, 4)) > 0.2
    active[:, 1] = True
    mu = np.where(active, mu, 0.0)
    mu /= mu.sum(axis=1, keepdims=True)
    floor = rng.choice([1e-3, 0.05, 0.2], T)
    ref = imm.floor_probabilities(mu, floor, active)
    got = mu.copy()
    kernels.floor_kernel(got, floor, active)
    close(got, ref, 1e-14)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-14)
    assert np.all(got[active] >= floor[np.nonzero(active)[0]] * (1 - 1e-14)) and np.all(got[~active] == 0)
    ok = np.all(np.where(active, mu >= floor[:, None], True), axis=1)
    assert ok.any() and (~ok).any()
    np.testing.assert_array_equal(got[ok], mu[ok])


@pytest.mark.parametrize("use", [True, False])
def test_unmeasured_velocity_is_the_limit_of_a_huge_variance(use: bool) -> None:
    """R_vv = +inf (a detector without velocity): the kernel and the reference agree with each other and with
    the limit R_vv -> large (1e10 m^2/s^2) on states, covariances and model probabilities; the
    likelihood has 7 measured dimensions (9 - 2: the huge-variance run carries the two velocity terms)."""
    s = _states(60, seed=23, shared_sizes=True)
    T = len(s["x"])
    xp, Pp, cb = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], np.full(T, 0.5), s["q"],
                                    use_numba=True)
    rows = np.sort(s["rng"].choice(T, 40, replace=False))
    z = xp[rows, 0][:, MEAS_IDX] + s["rng"].normal(0, 0.5, (len(rows), MEAS_DIM))
    z[:, 6:8] = 0.0  # what such a detector reports: nothing
    R = s["R_c"][s["lab"][rows]].copy()
    R_inf, R_big = R.copy(), R.copy()
    R_inf[:, [6, 7], [6, 7]] = np.inf
    R_big[:, [6, 7], [6, 7]] = 1e10
    got = cycle.update_step(xp, Pp, cb, z, R_inf, rows, s["floor"], s["mask"], use_numba=use)
    ref = cycle.update_step(xp, Pp, cb, z, R_inf, rows, s["floor"], s["mask"], use_numba=not use)
    big = cycle.update_step(xp, Pp, cb, z, R_big, rows, s["floor"], s["mask"], use_numba=False)
    for g, r in zip(got, ref):
        close(g, r)
    live = (cb > 0) & s["mask"]
    close(got[0][live], big[0][live], 1e-6)
    close(got[1][live], big[1][live], 1e-6)
    close(got[2], big[2], 1e-6)
    fin = np.isfinite(got[3])
    # the huge-variance run adds, per velocity component, -0.5 (v^2 / S + log S + log 2 pi) with S ~ 1e10
    extra = big[3][fin] - got[3][fin]
    np.testing.assert_allclose(extra, -(np.log(1e10) + np.log(2 * np.pi)), atol=1e-6)
    assert compact.shared_size_structure(got[0], got[1], got[2]).all()
    # the measured-velocity update moves the velocity towards z's 0; the unmeasured one does not see it
    moved = cycle.update_step(xp, Pp, cb, z, R, rows, s["floor"], s["mask"], use_numba=use)[0]
    assert not np.allclose(moved[rows][..., 6:8], got[0][rows][..., 6:8])


# ----------------------------------------------------------------------------- per-model noise

SIZE_Q = mo.NOISE_INDEX["q_size"]
SIZE_Z = np.array([3, 4, 5])  # w, l, h in the measurement


def _per_model_q(q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``q (T, NQ)`` made per model: every parameter but q_size scaled per (track, model) by 0.2 .. 5."""
    q4 = np.repeat(q[:, None], 4, axis=1) * rng.uniform(0.2, 5.0, (len(q), 4, mo.NQ))
    q4[:, :, SIZE_Q] = q[:, None, SIZE_Q]  # shared: the sizes are one filter per track
    return q4


def _per_model_R(Rd: np.ndarray, rng: np.random.Generator, velocity: bool = True) -> np.ndarray:
    """Diagonals ``Rd (K, 9)`` made per model ``(K, 4, 9)``: core variances scaled per model by 0.05 .. 20, the size
    variances shared; ``velocity=False``: vx, vy unmeasured (+inf) in every model."""
    R4 = np.repeat(Rd[:, None], 4, axis=1) * rng.uniform(0.05, 20.0, (len(Rd), 4, MEAS_DIM))
    R4[:, :, SIZE_Z] = Rd[:, None, SIZE_Z]
    if not velocity:
        R4[:, :, [6, 7]] = np.inf
    return R4


def _full(Rd: np.ndarray) -> np.ndarray:
    """Diagonal matrices from diagonals (..., 9)."""
    R = np.zeros(Rd.shape + (MEAS_DIM,))
    R[..., np.arange(MEAS_DIM), np.arange(MEAS_DIM)] = Rd
    return R


@pytest.mark.parametrize("shared", [True, False])
def test_predict_with_per_model_noise_matches_the_reference(shared: bool) -> None:
    """Each model's own process noise row: the kernel (shared sizes) and the reference (any state) equal
    mix -> predict with the per-model q, which differs from the prediction with one q per track."""
    s = _states(90, seed=31, shared_sizes=shared)
    T = len(s["x"])
    q4 = _per_model_q(s["q"], s["rng"])
    dt = np.full(T, 0.5)
    dt[::6] = 1.3
    x0, P0, cb = imm.mix(s["x"], s["P"], s["mu"], s["PI"], s["mask"])
    xr, Pr = imm.predict(x0, P0, dt, q4)
    for use in (True, False):
        got = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], dt, q4, use_numba=use)
        _live_slots_close(got, (xr, Pr, cb), cb)
    one = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], dt, s["q"], use_numba=True)
    live = cb > 0
    assert not np.allclose(one[1][live], got[1][live])  # the per-model rows were used
    if shared:
        packed = compact.pack_cov(s["P"], s["mu"])
        for use in (True, False):
            xp, cp, c = cycle.predict_compact(s["x"], packed, s["mu"], s["PI"], s["mask"], dt, q4, use_numba=use)
            _live_slots_close((xp, compact.unpack_cov(cp), c), (xr, Pr, cb), cb)
            if use:  # the kernel keeps the structure exactly (the reference's mixing only to rounding)
                assert compact.shared_size_structure(xp, compact.unpack_cov(cp), c).all()
        # a q_size that differs between models breaks the shared size filter: refused by the compact layout,
        # and the full-layout call takes the reference for those tracks
        qb = q4.copy()
        qb[::3, 1, SIZE_Q] *= 2.0
        with pytest.raises(ValueError, match="q_size"):
            cycle.predict_compact(s["x"], packed, s["mu"], s["PI"], s["mask"], dt, qb, use_numba=True)
        xb, Pb = imm.predict(x0, P0, dt, qb)
        _live_slots_close(cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], dt, qb, use_numba=True),
                          (xb, Pb, cb), cb)


@pytest.mark.parametrize("velocity", [True, False])
def test_update_with_per_model_R_matches_the_reference(velocity: bool) -> None:
    """Each model's core update and likelihood with its own R (several models live, random states), with and
    without a measured velocity: the kernel, the compact numpy path and :func:`imm.update` agree, and differ
    from the update with one R per row."""
    xp, Pp, cb, z, R, rows, floor, mask = _update_inputs(37)
    rng = np.random.default_rng(37)
    Rd4 = _per_model_R(np.diagonal(R, axis1=1, axis2=2), rng, velocity)
    R4 = _full(Rd4)
    live = (cb > 0) & mask
    assert (live[rows].sum(axis=1) >= 3).sum() > 10  # many rows with several live models
    ref = imm.update(xp, Pp, cb, z, R4, rows, floor, mask)
    for use in (True, False):
        got = cycle.update_step(xp, Pp, cb, z, R4, rows, floor, mask, use_numba=use)
        close(got[0][live], ref[0][live])
        close(got[1][live], ref[1][live])
        close(got[2], ref[2])
        close(got[3], ref[3])
        for Rarg in (Rd4, R4):  # diagonals or matrices
            x, cu, mu, ll = cycle.update_compact(xp.copy(), compact.pack_cov(Pp, cb), cb, z, Rarg, rows, floor, mask,
                                                 use_numba=use)
            close(x[live], ref[0][live])
            close(compact.unpack_cov(cu)[live], ref[1][live])
            close(mu, ref[2])
            close(ll, ref[3])
            assert compact.shared_size_structure(x, compact.unpack_cov(cu), mu).all()
    if not velocity:  # 7 measured dimensions in each model's likelihood: the limit of a huge R_vv
        big = Rd4.copy()
        big[:, :, [6, 7]] = 1e10
        gb = imm.update(xp, Pp, cb, z, _full(big), rows, floor, mask)
        fin = np.isfinite(ref[3])
        np.testing.assert_allclose(gb[3][fin] - ref[3][fin], -(np.log(1e10) + np.log(2 * np.pi)), atol=1e-6)
    one = imm.update(xp, Pp, cb, z, R4[:, 0], rows, floor, mask)  # model 0's R for every model
    assert not np.allclose(one[3][np.isfinite(one[3])], ref[3][np.isfinite(ref[3])])
    # size variances that differ between models: refused by the compact layout, the reference elsewhere
    Rb = Rd4.copy()
    Rb[::2, 2, 4] *= 3.0
    with pytest.raises(ValueError, match="size variances"):
        cycle.update_compact(xp.copy(), compact.pack_cov(Pp, cb), cb, z, Rb, rows, floor, mask, use_numba=True)
    gb, rb = (cycle.update_step(xp, Pp, cb, z, _full(Rb), rows, floor, mask, use_numba=True),
              imm.update(xp, Pp, cb, z, _full(Rb), rows, floor, mask))
    close(gb[2], rb[2])
    close(gb[0][live], rb[0][live])


def test_old_per_track_shapes_are_every_model_the_same() -> None:
    """``q (T, NQ)``, ``R (K, 9)`` / ``(K, 9, 9)``, ``P0 (B, 14)`` mean the same row for every model."""
    s = _states(40, seed=41, shared_sizes=True)
    T = len(s["x"])
    q4 = np.repeat(s["q"][:, None], 4, axis=1)
    a = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], np.full(T, 0.5), s["q"], use_numba=True)
    b = cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], np.full(T, 0.5), q4, use_numba=True)
    for g, r in zip(a, b):
        np.testing.assert_array_equal(g, r)
    xp, Pp, cb, z, R, rows, floor, mask = _update_inputs(42)
    R4 = np.repeat(R[:, None], 4, axis=1)
    for use in (True, False):
        for g, r in zip(cycle.update_step(xp, Pp, cb, z, R, rows, floor, mask, use_numba=use),
                        cycle.update_step(xp, Pp, cb, z, R4, rows, floor, mask, use_numba=use)):
            np.testing.assert_array_equal(g, r)
    P0 = s["rng"].uniform(0.1, 3.0, (5, STATE_DIM))
    zb = z[:5]
    for g, r in zip(imm.init_state(zb, P0, s["mu"][:5]), imm.init_state(zb, np.repeat(P0[:, None], 4, 1), s["mu"][:5])):
        np.testing.assert_array_equal(g, r)
    with pytest.raises(ValueError, match="expected q"):
        cycle.predict_step(s["x"], s["P"], s["mu"], s["PI"], s["mask"], np.full(T, 0.5), q4[:, :3], use_numba=True)
    with pytest.raises(ValueError, match="expected R"):
        cycle.update_compact(xp, compact.pack_cov(Pp, cb), cb, z, R4[:, :2], rows, floor, mask)


def test_births_with_per_model_P0() -> None:
    """Each model slot starts with its own initial variances; the sizes, shared, must agree."""
    rng = np.random.default_rng(43)
    B = 6
    z = rng.normal(0, 3, (B, MEAS_DIM))
    z[:, 3:6] = np.abs(z[:, 3:6]) + 0.5
    P0 = rng.uniform(0.1, 3.0, (B, 4, STATE_DIM))
    P0[:, :, 3:6] = P0[:, :1, 3:6]
    mu0 = rng.dirichlet(np.ones(4), B)
    x, P, mu = imm.init_state(z, P0, mu0)
    for m in range(4):  # the definition: P_m = diag(P0_m)
        np.testing.assert_array_equal(P[:, m], np.stack([np.diag(d) for d in P0[:, m]]))
    xc, cc, muc = compact.init_compact(z, P0, mu0)
    np.testing.assert_array_equal(xc, x)
    np.testing.assert_array_equal(compact.unpack_cov(cc), P)
    P0[1, 2, 4] += 1.0
    with pytest.raises(ValueError, match="size variances"):
        compact.init_compact(z, P0, mu0)

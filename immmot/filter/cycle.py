"""One IMM cycle over every track: the compiled kernels or the numpy reference.

What the tracker calls: :func:`predict_compact` (mixing and every model's prediction) and
:func:`update_compact` (the matched rows) on covariances in the compact layout
(:mod:`immmot.filter.compact`), and :func:`fused_mean` for the fused boxes. Each runs the compiled
kernel of :mod:`immmot.filter.kernels` when :func:`immmot.backend.use_numba` says so, and otherwise the
numpy reference of :mod:`immmot.filter.imm` (through the full layout); the two agree to rounding.
:func:`predict_step` / :func:`update_step` are the same cycle on the full layout ``P (T, M, 14, 14)``,
packed and unpacked around the kernels (tracks without the shared size structure, never the
tracker's, take the reference).

Dead slots (``c_bar = 0``: the masked models of single-model classes) get their mean prediction only
and keep their prediction through the update: nothing reads their covariance (``mu = 0``, no part in
mixing, fusion or the update, and the next mixing re-seeds them from the live slots).
"""

from __future__ import annotations

import numpy as np

from immmot import backend
from immmot.filter.compact import (
    N_CORE, N_SIZE, SIZE_FIRST, SIZE_LAST, CompactCov, empty_compact, pack_cov, shared_size_structure, unpack_cov,
)
from immmot.filter.imm import M_MODELS, MEAS_OFFDIAG, mix, predict, update
from immmot.filter.kernels import floor_kernel, fused_mean_kernel, predict_kernel, update_kernel
from immmot.filter.motion import NOISE_INDEX, per_model_noise
from immmot.state import MEAS_DIM, MEAS_IDX, STATE_DIM, THETA

_Q_SIZE = NOISE_INDEX["q_size"]
_MEAS_SIZE = np.flatnonzero((MEAS_IDX >= SIZE_FIRST) & (MEAS_IDX <= SIZE_LAST))  # w, l, h in the measurement
_MSZ = slice(int(_MEAS_SIZE[0]), int(_MEAS_SIZE[-1]) + 1)
assert np.array_equal(_MEAS_SIZE, np.arange(_MSZ.start, _MSZ.stop))


def _same_size_noise(q: np.ndarray, per_track: bool = False) -> np.ndarray | bool:
    """Whether ``q (T, M, NQ)`` has the same ``q_size`` in every model (the shared size filter); ``per_track``:
    per track, (T,)."""
    if q.strides[1] == 0:  # one row broadcast to every model
        return np.ones(q.shape[0], bool) if per_track else True
    same = q[:, 1:, _Q_SIZE] == q[:, :1, _Q_SIZE]
    return same.all(axis=1) if per_track else bool(same.all())


def _same_size_meas(Rd: np.ndarray) -> bool:
    """Whether the diagonals ``Rd (K, M, 9)`` have the same size variances in every model of every row."""
    return Rd.strides[1] == 0 or bool((Rd[:, 1:, _MSZ] == Rd[:, :1, _MSZ]).all())


def _meas_diagonals(R: np.ndarray, K: int) -> np.ndarray | None:
    """``R`` as per-model diagonals ``(K, M, 9)`` (a view where possible) from ``(K, 9)`` / ``(K, M, 9)``
    diagonals or ``(K, 9, 9)`` / ``(K, M, 9, 9)`` matrices; None for a matrix with off-diagonal entries.
    ValueError for any other shape."""
    m, M = MEAS_DIM, M_MODELS
    if R.shape == (K, m):
        return np.broadcast_to(R[:, None], (K, M, m))
    if R.shape == (K, M, m):
        return R
    if R.shape == (K, m, m):
        R = R[:, None]
    elif R.shape != (K, M, m, m):
        raise ValueError(f"expected R ({K}, {M}, {m}) or ({K}, {m}) diagonals, or ({K}, {M}, {m}, {m}) or ({K}, {m}, "
                         f"{m}) matrices; got {R.shape}")
    if np.any(R.reshape(K, R.shape[1], m * m)[..., MEAS_OFFDIAG]):
        return None
    return np.broadcast_to(np.diagonal(R, axis1=2, axis2=3), (K, M, m))


def fused_mean(x: np.ndarray, w: np.ndarray, *, use_numba: bool | None = None) -> np.ndarray:
    """Combined mean ``sum_j w_j x_j / sum_j w_j`` of ``x (T, M, n)`` with weights ``w (T, M)`` (not
    necessarily normalised; all-zero rows give 0), theta averaged by differences wrapped to [-pi, pi)
    from the heading of the heaviest model, the result wrapped to [-pi, pi): the means of
    :func:`immmot.filter.imm.fuse`."""
    x = np.asarray(x, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    T = x.shape[0]
    if x.ndim != 3 or w.shape != x.shape[:2]:
        raise ValueError(f"fused_mean: expected x (T, M, n) and w (T, M), got {x.shape}, {w.shape}")
    if T == 0:
        return np.zeros((0, x.shape[2]))
    if backend.use_numba(use_numba):
        out = np.empty((T, x.shape[2]))
        fused_mean_kernel(np.ascontiguousarray(x), np.ascontiguousarray(w), out)
        return out
    wn = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300)
    xf = np.einsum("tj,tjn->tn", wn, x)
    th = x[..., THETA]
    ref = np.take_along_axis(th, np.argmax(w, axis=1)[:, None], axis=1)  # (T, 1)
    d = np.mod(th - ref + np.pi, 2.0 * np.pi) - np.pi
    xf[:, THETA] = np.mod(ref[:, 0] + np.einsum("tj,tj->t", wn, d) + np.pi, 2.0 * np.pi) - np.pi
    return xf


def _flat(a: np.ndarray, dtype: type) -> np.ndarray:
    """``a`` as a writeable C-contiguous 1-D array of ``dtype`` (a view when it already is one):
    one compiled signature per kernel, whatever the callers pass."""
    a = np.asarray(a)
    if a.dtype != dtype or not a.flags.c_contiguous or not a.flags.writeable:
        a = np.array(a, dtype=dtype, order="C")
    return a.reshape(-1)


def _check_cov(cov: CompactCov, name: str) -> None:
    if not isinstance(cov, CompactCov) or cov.core.ndim != 4 or cov.core.shape[1:] != (M_MODELS, N_CORE, N_CORE) \
            or cov.size.shape != (cov.core.shape[0], N_SIZE):
        raise ValueError(f"{name} must be a CompactCov of core (N, {M_MODELS}, {N_CORE}, {N_CORE}) and size "
                         f"(N, {N_SIZE})")


def predict_compact(x: np.ndarray, cov: CompactCov, mu: np.ndarray, PI: np.ndarray, mask: np.ndarray | None,
                    dt: np.ndarray, q: np.ndarray, *, src: np.ndarray | None = None, out: CompactCov | None = None,
                    use_numba: bool | None = None) -> tuple[np.ndarray, CompactCov, np.ndarray]:
    """:func:`~immmot.filter.imm.mix` then :func:`~immmot.filter.imm.predict` in the compact layout:
    ``xp (T, M, n)``, the predicted :class:`CompactCov` and ``c_bar (T, M)``.

    The compiled kernel when numba is available (``use_numba`` None: :data:`immmot.backend.USE_NUMBA`),
    the numpy reference otherwise (through the full layout); they agree to rounding. Dead slots
    (``c_bar = 0``: masked models) get their mean prediction only; their core block is a copy of that of
    the most probable slot (:func:`~immmot.filter.imm.predict` would propagate it too, but nothing reads it:
    such a slot has ``mu = 0``, takes no part in mixing, fusion or the update, and is re-seeded from the
    live slots by the next mixing). ``src (T,)``: track t's covariances are rows ``src[t]`` of ``cov`` (default: exactly
    the T rows, in order), so a caller can drop rows without copying. ``out``: C-contiguous float64
    buffers of at least T rows; the result is then their first T rows (a caller can append rows behind).
    ``q (T, M, NQ)``: each model's noise parameters (its Q from its own row; the size noise ``q_size``, shared,
    must be the same in every row: ValueError otherwise), or ``q (T, NQ)`` the same for every model."""
    x = np.asarray(x)
    T, M, n = x.shape
    _check_cov(cov, "cov")
    N = cov.core.shape[0]
    if M != M_MODELS or n != STATE_DIM or np.shape(mu) != (T, M) or np.shape(PI) != (T, M, M) \
            or (src is None and N != T):
        raise ValueError(f"expected x (T, {M_MODELS}, {STATE_DIM}), cov of T rows, mu (T, M), PI (T, M, M); got "
                         f"{x.shape}, {N}, {np.shape(mu)}, {np.shape(PI)}")
    if src is not None:
        src = np.asarray(src, dtype=np.int64)
        if src.shape != (T,) or (T and (src.min() < 0 or src.max() >= N)):
            raise ValueError(f"src must be ({T},) row indices into cov ({N} rows)")
    if out is not None:
        _check_cov(out, "out")
        if out.core.shape[0] < T or not all(a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
                                            for a in out):
            raise ValueError(f"out must hold writeable C-contiguous float64 buffers of >= {T} rows")
    q = per_model_noise(q, T, M)
    if not _same_size_noise(q):
        raise ValueError("predict_compact: q_size must be the same in every model of a track (the sizes are one "
                         "filter per track; use predict_step)")
    mask = np.ones((T, M), bool) if mask is None else np.broadcast_to(mask, (T, M))
    dt = np.broadcast_to(np.asarray(dt, np.float64), (T,))
    res = empty_compact(T) if out is None else CompactCov(out.core[:T], out.size[:T])
    if not backend.use_numba(use_numba):
        xp, Pp, c_bar = predict_step(x, unpack_cov(cov if src is None else cov.take(src)), mu, PI, mask, dt, q,
                                     use_numba=False)
        packed = pack_cov(Pp, c_bar)
        res.core[...] = packed.core
        res.size[...] = packed.size
        return xp, res, c_bar
    xp = np.empty((T, M, n))
    c_bar = np.empty((T, M))
    if T:
        f8 = np.float64
        src = np.arange(T, dtype=np.int64) if src is None else src
        predict_kernel(_flat(x, f8), _flat(cov.core, f8), _flat(cov.size, f8), src, _flat(mu, f8), _flat(PI, f8),
                       _flat(mask, np.bool_), _flat(dt, f8), _flat(q, f8),
                       xp.reshape(-1), res.core.reshape(-1), res.size.reshape(-1), c_bar.reshape(-1))
    return xp, res, c_bar


def update_compact(xp: np.ndarray, cov: CompactCov, c_bar: np.ndarray, z: np.ndarray, R: np.ndarray,
                   rows: np.ndarray, log_mu_floor: np.ndarray | float, mask: np.ndarray | None = None, *,
                   inplace: bool = False, use_numba: bool | None = None,
                   ) -> tuple[np.ndarray, CompactCov, np.ndarray, np.ndarray]:
    """:func:`~immmot.filter.imm.update` in the compact layout (R must be diagonal): ``x (T, M, n)``, the
    updated :class:`CompactCov`, ``mu (T, M)``, ``loglik (K, M)``. ``R``: each model's measurement noise,
    ``(K, M, 9)`` diagonals or ``(K, M, 9, 9)`` diagonal matrices (each model's core update and likelihood
    with its own R; the size variances, shared, must be the same in every model: ValueError otherwise), or
    ``(K, 9)`` / ``(K, 9, 9)`` the same for every model. Dead slots (``c_bar = 0`` or masked: ``mu = 0``,
    ``loglik = -inf``) keep their prediction. ``inplace``: the updated rows are written into ``xp`` and ``cov``
    (when C-contiguous writeable float64) instead of into copies."""
    T, M, n = xp.shape
    _check_cov(cov, "cov")
    rows = np.asarray(rows, dtype=np.int64)
    K = rows.shape[0]
    R = np.asarray(R, dtype=np.float64)
    if np.shape(z) != (K, MEAS_DIM):
        raise ValueError(f"expected z ({K}, {MEAS_DIM}), got {np.shape(z)}")
    Rd = _meas_diagonals(R, K)
    if K and (rows.min() < 0 or rows.max() >= T or np.bincount(rows).max() > 1):
        raise ValueError("update: rows must be distinct track indices")
    if Rd is None:
        raise ValueError("update_compact: R must be diagonal (a correlated R couples the sizes; use update_step)")
    if not _same_size_meas(Rd):
        raise ValueError("update_compact: the size variances of R (w, l, h) must be the same in every model of a "
                         "row (the sizes are one filter per track; use update_step)")
    own = inplace and all(a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
                          for a in (xp, cov.core, cov.size))
    if not backend.use_numba(use_numba):
        R = np.zeros((K, M, MEAS_DIM, MEAS_DIM))
        R[..., np.arange(MEAS_DIM), np.arange(MEAS_DIM)] = Rd
        x, P, mu, ll = update_step(xp, unpack_cov(cov), c_bar, z, R, rows, log_mu_floor, mask, use_numba=False)
        packed = pack_cov(P, c_bar)
        if own:
            xp[...] = x
            cov.core[...] = packed.core
            cov.size[...] = packed.size
            return xp, cov, mu, ll
        return x, packed, mu, ll
    active = c_bar > 0 if mask is None else (c_bar > 0) & mask
    floor = np.broadcast_to(np.exp(np.asarray(log_mu_floor, dtype=float)), (T,))
    mu = np.where(active, c_bar, 0.0)
    x = xp if own else np.array(xp, dtype=np.float64, order="C")
    res = cov if own else CompactCov(np.array(cov.core, dtype=np.float64, order="C"),
                                     np.array(cov.size, dtype=np.float64, order="C"))
    ll = np.empty((K, M))
    if K:
        w = np.empty((K, M))
        bad_row = update_kernel(x.reshape(-1), res.core.reshape(-1), res.size.reshape(-1), rows,
                                _flat(mu[rows], np.float64), _flat(z, np.float64), _flat(Rd, np.float64),
                                ll.reshape(-1), w.reshape(-1))
        if bad_row >= 0:
            raise np.linalg.LinAlgError(f"innovation covariance of track row {rows[bad_row]} is not positive definite")
        mu[rows] = w
    floor_kernel(mu, np.ascontiguousarray(floor), np.ascontiguousarray(active))
    return x, res, mu, ll


def predict_step(x: np.ndarray, P: np.ndarray, mu: np.ndarray, PI: np.ndarray, mask: np.ndarray | None,
                 dt: np.ndarray, q: np.ndarray, *, src: np.ndarray | None = None, out: np.ndarray | None = None,
                 use_numba: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~immmot.filter.imm.mix` then :func:`~immmot.filter.imm.predict` in one call, full layout:
    ``xp (T, M, n), Pp (T, M, n, n), c_bar (T, M)``.

    With numba, tracks with the shared size structure (:func:`shared_size_structure`, every track
    of the tracker) and the same ``q_size`` in every model run the compiled kernel of
    :func:`predict_compact` (packed and unpacked around it), the others the numpy reference; without,
    all take the reference. Dead slots as in :func:`predict_compact` (their covariance: a copy of the most
    probable slot's). ``q (T, M, NQ)`` or ``(T, NQ)``, ``src``, ``out``: as there, for the full layout."""
    x = np.asarray(x)
    T, M, n = x.shape
    Pshape = np.shape(P)
    if M != M_MODELS or n != STATE_DIM or len(Pshape) != 4 or Pshape[1:] != (M, n, n) or np.shape(mu) != (T, M) \
            or np.shape(PI) != (T, M, M) or (src is None and Pshape[0] != T):
        raise ValueError(f"expected x (T, {M_MODELS}, {STATE_DIM}), P (T, M, n, n), mu (T, M), PI (T, M, M); got "
                         f"{x.shape}, {Pshape}, {np.shape(mu)}, {np.shape(PI)}")
    if src is not None:
        src = np.asarray(src, dtype=np.int64)
        if src.shape != (T,) or (T and (src.min() < 0 or src.max() >= Pshape[0])):
            raise ValueError(f"src must be ({T},) row indices into P ({Pshape[0]} rows)")
    if out is not None and (out.shape[0] < T or out.shape[1:] != (M, n, n) or out.dtype != np.float64
                            or not out.flags.c_contiguous or not out.flags.writeable):
        raise ValueError(f"out must be a writeable C-contiguous float64 (>= {T}, {M}, {n}, {n}) array")
    q = per_model_noise(q, T, M)
    mask = np.ones((T, M), bool) if mask is None else np.broadcast_to(mask, (T, M))
    dt = np.broadcast_to(np.asarray(dt, np.float64), (T,))
    Pt = np.asarray(P) if src is None else np.asarray(P)[src]
    Pp = np.empty((T, M, n, n)) if out is None else out[:T]
    fast = shared_size_structure(x, Pt, mu) & _same_size_noise(q, per_track=True) if backend.use_numba(use_numba) \
        else np.zeros(T, bool)
    xp = np.empty((T, M, n))
    c_bar = np.empty((T, M))
    if fast.any():
        f = np.flatnonzero(fast)
        xp[f], cp, c_bar[f] = predict_compact(x[f], pack_cov(Pt[f], np.asarray(mu)[f]), np.asarray(mu)[f],
                                              np.asarray(PI)[f], mask[f], dt[f], q[f], use_numba=True)
        Pp[f] = unpack_cov(cp)
    if not fast.all():
        g = np.flatnonzero(~fast)
        x0, P0, cb = mix(x[g], Pt[g], np.asarray(mu)[g], np.asarray(PI)[g], mask[g])
        xg, Pg = predict(x0, P0, dt[g], q[g])
        dead_t, dead_j = np.nonzero(~(cb > 0))
        if dead_t.size:  # the convention of the kernel for dead slots
            Pg[dead_t, dead_j] = Pg[dead_t, np.argmax(cb, axis=1)[dead_t]]
        xp[g], Pp[g], c_bar[g] = xg, Pg, cb
    return xp, Pp, c_bar


def update_step(xp: np.ndarray, Pp: np.ndarray, c_bar: np.ndarray, z: np.ndarray, R: np.ndarray, rows: np.ndarray,
                log_mu_floor: np.ndarray | float, mask: np.ndarray | None = None, *, inplace: bool = False,
                use_numba: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~immmot.filter.imm.update`, full layout, except that dead slots (``c_bar = 0`` or masked:
    ``mu = 0``, ``loglik = -inf`` in both) keep their prediction instead of being updated (see
    :func:`predict_step`).

    ``R (K, M, 9, 9)`` each model's measurement covariance or ``(K, 9, 9)`` one for every model. With
    numba, when R is diagonal with the same size variances in every model and every track has the shared
    size structure, the compiled kernel of :func:`update_compact` (packed and unpacked around it);
    otherwise the numpy reference. ``inplace`` writes the results into ``xp`` and ``Pp`` (when writeable);
    the returned ``x, P`` are then those arrays."""
    xp_a, Pp_a = np.asarray(xp), np.asarray(Pp)
    R_a = np.asarray(R, dtype=float)
    rows_a = np.asarray(rows, dtype=np.intp)
    K = rows_a.shape[0]
    if R_a.shape not in ((K, MEAS_DIM, MEAS_DIM), (K, M_MODELS, MEAS_DIM, MEAS_DIM)):
        raise ValueError(f"expected R ({K}, {M_MODELS}, {MEAS_DIM}, {MEAS_DIM}) or ({K}, {MEAS_DIM}, {MEAS_DIM}), "
                         f"got {R_a.shape}")
    Rd = _meas_diagonals(R_a, K)
    diag = Rd is not None and _same_size_meas(Rd)
    if backend.use_numba(use_numba) and diag and shared_size_structure(xp_a, Pp_a, c_bar).all():
        x, cov, mu, ll = update_compact(np.array(xp_a, dtype=np.float64, order="C"), pack_cov(Pp_a, c_bar), c_bar, z,
                                        R_a, rows_a, log_mu_floor, mask, inplace=True, use_numba=True)
        P = unpack_cov(cov)
        live = c_bar > 0 if mask is None else (c_bar > 0) & mask
        P[~live] = Pp_a[~live]  # dead slots keep their covariance (the compact layout shares one per track)
    else:
        x, P, mu, ll = update(xp_a, Pp_a, c_bar, z, R_a, rows_a, log_mu_floor, mask)
        live = (c_bar > 0) if mask is None else (c_bar > 0) & mask
        dead_r, dead_m = np.nonzero(~live[rows_a])
        if dead_r.size:  # the convention of the kernel: dead slots keep their prediction
            x[rows_a[dead_r], dead_m] = xp_a[rows_a[dead_r], dead_m]
            P[rows_a[dead_r], dead_m] = Pp_a[rows_a[dead_r], dead_m]
    if inplace and xp_a.flags.writeable and Pp_a.flags.writeable:
        xp_a[...] = x
        Pp_a[...] = P
        x, P = xp_a, Pp_a
    return x, P, mu, ll


__all__ = ["predict_compact", "update_compact", "fused_mean", "predict_step", "update_step"]

"""The compact covariance layout of the IMM state: per track M core blocks plus 3 shared size variances.

The size block (w, l, h) of a track's covariances is decoupled from the other 11 components
("core", :data:`CORE`) and shared by its live models, exactly: newborn tracks have it, F is the
identity on the sizes, Q adds the same ``q_size dt`` to every model, R is diagonal with the same size
variances in every model, and the mixture of equal sizes with weights summing to 1 is that size (each
model's own Q, R and newborn variances, :mod:`immmot.filter.motion`, differ only in the core). So a
track's covariances are kept as M core blocks (11 x 11) plus 3 size variances: 487 numbers instead of
the 784 of the full layout
``P (T, M, 14, 14)``, read and written contiguously (the compiled cycle, :mod:`immmot.filter.kernels`,
is bound by moving covariances through the caches as much as by arithmetic)::

    CompactCov.core (N, M, 11, 11)   the core blocks of every model slot
    CompactCov.size (N, 3)           var(w), var(l), var(h), the same in every live slot

:func:`pack_cov` / :func:`unpack_cov` convert from / to the full layout (exact for states with
:func:`shared_size_structure`, which every track of the tracker has); :func:`init_compact` starts
tracks in this layout directly.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from immmot.filter.imm import M_MODELS, initial_means, per_model_diag
from immmot.state import H, STATE_DIM, W

SIZE_FIRST, SIZE_LAST = W, H
"""The size block: state components ``SIZE_FIRST .. SIZE_LAST`` (w, l, h), both included."""
assert (SIZE_FIRST, SIZE_LAST) == (3, 5)
N_SIZE = SIZE_LAST - SIZE_FIRST + 1

CORE: np.ndarray = np.array([k for k in range(STATE_DIM) if not SIZE_FIRST <= k <= SIZE_LAST], np.int64)
"""State components of the core blocks of :class:`CompactCov` (all but the sizes)."""
N_CORE = len(CORE)


class CompactCov(NamedTuple):
    """IMM covariances in the compact layout: ``core (N, M, 11, 11)`` over the components :data:`CORE`
    (every model), ``size (N, 3)`` the variances of (w, l, h), shared by the models and uncorrelated
    with everything else."""

    core: np.ndarray
    size: np.ndarray

    def take(self, rows: np.ndarray) -> "CompactCov":
        return CompactCov(self.core[rows], self.size[rows])


def empty_compact(N: int) -> CompactCov:
    """An uninitialised buffer of N tracks."""
    return CompactCov(np.empty((N, M_MODELS, N_CORE, N_CORE)), np.empty((N, N_SIZE)))


def pack_cov(P: np.ndarray, mu: np.ndarray | None = None) -> CompactCov:
    """Full covariances ``(N, M, 14, 14)`` to :class:`CompactCov`: the core blocks of every slot and the
    size variances of the most probable slot (``mu``; slot 0 without it). Exact for covariances with the
    shared size structure (:func:`shared_size_structure`); otherwise it drops their size cross terms."""
    P = np.asarray(P, dtype=np.float64)
    core = np.ascontiguousarray(P[:, :, CORE[:, None], CORE])
    top = np.zeros(P.shape[0], np.intp) if mu is None else np.argmax(np.asarray(mu), axis=1)
    sz = slice(SIZE_FIRST, SIZE_LAST + 1)
    size = np.ascontiguousarray(np.diagonal(P[np.arange(P.shape[0]), top][:, sz, sz], axis1=1, axis2=2))
    return CompactCov(core, size)


def unpack_cov(cov: CompactCov) -> np.ndarray:
    """:class:`CompactCov` to full covariances ``(N, M, 14, 14)`` (the same size variances in every slot)."""
    N = cov.core.shape[0]
    P = np.zeros((N, M_MODELS, STATE_DIM, STATE_DIM))
    P[:, :, CORE[:, None], CORE] = cov.core
    s = np.arange(SIZE_FIRST, SIZE_LAST + 1)
    P[:, :, s, s] = cov.size[:, None, :]
    return P


def shared_size_structure(x: np.ndarray, P: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Per track (T,): its live slots (``mu > 0``) have equal sizes (w, l, h), equal size variances and
    no covariance between a size and any other component: what :class:`CompactCov` stores exactly."""
    x, P, mu = np.asarray(x), np.asarray(P), np.asarray(mu)
    live = mu > 0
    sz = slice(SIZE_FIRST, SIZE_LAST + 1)
    top = np.argmax(mu, axis=1)
    r = np.arange(x.shape[0])
    same_x = np.all((x[:, :, sz] == x[r, top][:, None, sz]) | ~live[..., None], axis=(1, 2))
    var = np.diagonal(P[:, :, sz, sz], axis1=2, axis2=3)
    same_var = np.all((var == var[r, top][:, None]) | ~live[..., None], axis=(1, 2))
    rows = P[:, :, sz, :].copy()
    rows[:, :, np.arange(N_SIZE), np.arange(SIZE_FIRST, SIZE_LAST + 1)] = 0.0
    cols = P[:, :, :, sz].copy()
    cols[:, :, np.arange(SIZE_FIRST, SIZE_LAST + 1), np.arange(N_SIZE)] = 0.0
    decoupled = np.all(((rows == 0).all(axis=(2, 3)) & (cols == 0).all(axis=(2, 3))) | ~live, axis=1)
    return same_x & same_var & decoupled


def init_compact(z: np.ndarray, P0_diag: np.ndarray, mu0: np.ndarray) -> tuple[np.ndarray, CompactCov, np.ndarray]:
    """:func:`immmot.filter.imm.init_state` in the compact layout: ``x (K, M, n)``, :class:`CompactCov`,
    ``mu (K, M)``. ``P0_diag (K, M, 14)`` each model's initial variances (its core block; the size
    variances, shared, must be the same in every model: ValueError otherwise) or ``(K, 14)`` the same for
    every model."""
    x, mu = initial_means(z, mu0)
    K = x.shape[0]
    P0 = per_model_diag(P0_diag, K)
    sz = slice(SIZE_FIRST, SIZE_LAST + 1)
    if P0.strides[1] and not (P0[:, 1:, sz] == P0[:, :1, sz]).all():
        raise ValueError("init_compact: the initial size variances (P0_diag[..., 3:6]) must be the same in every "
                         "model (the sizes are one filter per track)")
    core = np.zeros((K, M_MODELS, N_CORE, N_CORE))
    core.reshape(K, M_MODELS, N_CORE * N_CORE)[:, :, :: N_CORE + 1] = P0[:, :, CORE]
    return x, CompactCov(core, np.ascontiguousarray(P0[:, 0, sz])), mu


__all__ = ["CompactCov", "CORE", "N_CORE", "SIZE_FIRST", "SIZE_LAST", "N_SIZE", "empty_compact", "pack_cov",
           "unpack_cov", "shared_size_structure", "init_compact"]

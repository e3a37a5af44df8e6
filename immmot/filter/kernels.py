"""The compiled IMM cycle (numba): the tracker's hot path.

One call mixes and predicts every model of every track (:func:`_k_predict`), one updates the matched
rows (:func:`_k_update`); :func:`_k_floor` and :func:`_k_fused_mean` are the probability floor and the
fused mean. They compute what :func:`immmot.filter.imm.mix` -> :func:`~immmot.filter.imm.predict` and
:func:`~immmot.filter.imm.update` compute (same formulas, same order of the steps; results agree to
rounding, tests/test_imm_kernels.py checks 1e-10), per track in small scratch arrays instead of numpy
passes over (T, M, 14, 14) stacks, and with structure the numpy code cannot use cheaply:

* compact covariances (:mod:`immmot.filter.compact`): M core blocks (11 x 11) and 3 size variances
  shared by the models, read and written contiguously (the kernels are bound by moving covariances
  through the caches as much as by arithmetic: 6.3 kB per track in the full layout);
* F is sparse: kept as CSR (13 / 22 / 37 / 40 non-zeros for CV / CA / CTRV / CTRA instead of 196),
  so F P F^T costs 2 nnz(F) 11 multiply-adds instead of 2 x 14^3, and f(x) = Phi x too;
* H is a selection (H P is a row pick, S a sub-block); with R diagonal (the tracker's R always is)
  the update splits into a 6-D core update (x, y, z, vx, vy, theta) per model, with that model's own
  R, and three scalar updates of the shared sizes, computed once per track (their R, like their
  process noise ``q_size``, is the same in every model);
* dead slots (c_bar = 0: the masked models of single-model classes, a quarter of the tracks with the
  default config) get their mean only (see :func:`immmot.filter.cycle.predict_compact`) and no update.

F and Q come from the same templates as :func:`immmot.filter.motion.propagate` /
:func:`~immmot.filter.motion.add_process_noise` (passed in as arrays). :mod:`immmot.filter.cycle`
chooses between these kernels and the numpy reference and checks the arguments; the entry points
here (:func:`predict_kernel`, :func:`update_kernel`, :func:`floor_kernel`, :func:`fused_mean_kernel`)
take flat C-contiguous arrays and check nothing. numba is imported and the kernels compiled (or
loaded from numba's cache) on first use only (:func:`immmot.backend.njit`).
"""

from __future__ import annotations

import math

import numpy as np

from immmot import backend
from immmot.filter.compact import CORE, N_CORE, N_SIZE, SIZE_FIRST, SIZE_LAST
from immmot.filter.imm import M_MODELS
from immmot.filter.motion import (
    DOMEGA_ROWS, NOISE_INDEX, NQ, PHI_SERIES, QOMEGA_IDX, SERIES_RI, TURN_ACC, TURN_C, TURN_DTP, TURN_E, TURN_PICK,
    TURN_R, TURN_SIGN, model_plan,
)
from immmot.state import AX, AY, MEAS_DIM, MEAS_IDX, OMEGA, STATE_DIM, THETA, VX, VY

# --------------------------------------------------------------------------- tables


def _kernel_tables() -> tuple:
    """Template arrays of the four models for :func:`_k_predict`: ``(ti, tf, series)``.

    Each model's Jacobian F is kept as a sparse matrix (CSR: ``rp`` row pointers per model into
    one ``col`` array) whose pattern is the union of the transition template, the turn blocks and
    the omega column of the turning models; ``*_pos`` map every entry source to its CSR slot."""
    models = tuple(range(M_MODELS))
    plan = model_plan(models)
    n = STATE_DIM
    turn_acc = np.full(M_MODELS, -1.0)  # -1: straight model; else the acceleration factor (0 CTRV, 1 CTRA)
    turn_acc[plan.turn_slots] = plan.turn_acc
    rp = np.zeros((M_MODELS, n + 1), np.int64)
    cols: list[int] = []
    phi_pos = np.zeros(len(plan.phi_slot), np.int64)
    turn_pos = np.zeros((M_MODELS, len(TURN_R)), np.int64)
    om_pos = np.zeros((M_MODELS, len(DOMEGA_ROWS)), np.int64)
    for j in models:
        ph = np.flatnonzero(plan.phi_slot == j)
        entries = {(int(plan.phi_row[e]), int(plan.phi_col[e])) for e in ph}
        if turn_acc[j] >= 0:
            entries |= {(int(r), int(c)) for r, c in zip(TURN_R, TURN_C)}
            entries |= {(int(r), OMEGA) for r in DOMEGA_ROWS}
        ordered = sorted(entries)
        base = len(cols)
        where = {rc: base + k for k, rc in enumerate(ordered)}
        cols += [c for _, c in ordered]
        rows = np.array([r for r, _ in ordered], np.int64)
        rp[j] = base + np.searchsorted(rows, np.arange(n + 1))
        for e in ph:
            phi_pos[e] = where[(int(plan.phi_row[e]), int(plan.phi_col[e]))]
        if turn_acc[j] >= 0:
            turn_pos[j] = [where[(int(r), int(c))] for r, c in zip(TURN_R, TURN_C)]
            om_pos[j] = [where[(int(r), OMEGA)] for r in DOMEGA_ROWS]
    phi_off = np.searchsorted(plan.phi_slot, np.arange(M_MODELS + 1))
    blk = TURN_PICK // 2  # turn entry k is part (re / im) of block blk[k] times sign
    q_off = np.searchsorted(plan.q_slot, np.arange(M_MODELS + 1))
    assert np.all(np.diff(plan.phi_slot) >= 0) and np.all(np.diff(plan.q_slot) >= 0)

    def i64(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.int64)

    def f8(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.float64)

    ti = (i64(rp).ravel(), i64(cols), i64(phi_off), i64(phi_pos), i64(plan.phi_pow), i64(turn_pos).ravel(),
          i64(om_pos).ravel(),
          i64(TURN_E[blk]), i64(TURN_PICK % 2), i64(TURN_DTP[blk]),
          i64(q_off), i64(plan.q_par), i64(plan.q_pow))
    tf = (f8(plan.phi_coeff), turn_acc, f8(TURN_SIGN), f8(TURN_ACC[blk]), f8(plan.q_coeff),
          np.array([PHI_SERIES]))
    return ti, tf, f8(SERIES_RI).ravel()


_TABLES = _kernel_tables()
_N_TURN = len(TURN_R)
_N_OMEGA_ROWS = len(DOMEGA_ROWS)
_Q_OMEGA = NOISE_INDEX["q_omega"]
# the size block (w, l, h) and the other 11 components ("core") of the compact layout, as the kernels name them
_SZ0, _SZ1, _NSIZE = SIZE_FIRST, SIZE_LAST, N_SIZE
_CORE, _NCORE = CORE, N_CORE
_CTHETA = int(np.flatnonzero(_CORE == THETA)[0])
_CCOL = np.searchsorted(_CORE, _TABLES[0][1]).astype(np.int64)  # F's CSR columns in core numbering


def _check_size_rows() -> None:
    """F is the identity on the sizes and never mixes them with the core (what the kernel relies on)."""
    rp, col = _TABLES[0][0].reshape(M_MODELS, STATE_DIM + 1), _TABLES[0][1]
    for j in range(M_MODELS):
        for r in range(STATE_DIM):
            c = col[rp[j, r]:rp[j, r + 1]]
            assert np.array_equal(c, [r]) if _SZ0 <= r <= _SZ1 else np.all((c < _SZ0) | (c > _SZ1))


_check_size_rows()


def _compact_tables() -> tuple:
    """Index tables of the compact layout for the kernels: ``(q_cflat, qw_core, mc, mz)``.

    ``q_cflat[e]``: the flat core index (row * 11 + col) of process-noise template entry e, or
    ``-1 - s`` for the variance of size s (the template has no size cross terms, and its size
    entries are the same in every model: checked here); ``qw_core``: core indices of the omega
    noise block; ``mc``: core indices of the core measurement components (x, y, z, vx, vy,
    theta), ``mz`` their positions in the measurement vector."""
    plan = model_plan(tuple(range(M_MODELS)))
    pos = {int(k): i for i, k in enumerate(_CORE)}
    q_cflat = np.empty(len(plan.q_row), np.int64)
    size_entries: list[set] = [set() for _ in range(M_MODELS)]
    for e, (r, c) in enumerate(zip(plan.q_row.tolist(), plan.q_col.tolist())):
        if r in pos and c in pos:
            q_cflat[e] = pos[r] * _NCORE + pos[c]
        else:
            assert r == c and _SZ0 <= r <= _SZ1, "process noise couples a size with another component"
            q_cflat[e] = -1 - (r - _SZ0)
            size_entries[plan.q_slot[e]].add((r, int(plan.q_par[e]), float(plan.q_coeff[e]), int(plan.q_pow[e])))
    assert all(s == size_entries[0] for s in size_entries), "size noise differs between models"
    mz = np.array([k for k in range(MEAS_DIM) if not _SZ0 <= MEAS_IDX[k] <= _SZ1], np.int64)
    mc = np.array([pos[int(MEAS_IDX[k])] for k in mz], np.int64)
    qw_core = np.array([pos[int(k)] for k in QOMEGA_IDX], np.int64)
    return q_cflat, qw_core, mc, mz


_CTABLES = _compact_tables()
_MZ_SIZE = np.array([k for k in range(MEAS_DIM) if _SZ0 <= MEAS_IDX[k] <= _SZ1], np.int64)
assert np.array_equal(MEAS_IDX[_MZ_SIZE], np.arange(_SZ0, _SZ1 + 1))
_NMC = len(_CTABLES[2])  # 6 core measurement components
_MC_THETA = int(np.flatnonzero(MEAS_IDX[_CTABLES[3]] == THETA)[0])


# --------------------------------------------------------------------------- kernels

_JIT: dict | None = None


def _compiled() -> dict:
    """The kernels, compiled (or loaded from numba's on-disk cache) on first use.

    The first process that needs them compiles the two large ones (see benchmarks/bench_tracker.py),
    every later one loads them from the cache, which an edit of this file invalidates."""
    global _JIT, _k_wrap
    if _JIT is None:
        # reassociation and fused multiply-adds (not the no-NaN/no-inf flags: -inf log-likelihoods are
        # values here): a faster predict kernel, results within rounding of the reference
        fast = {"reassoc", "contract"}
        _k_wrap = backend.njit(_k_wrap)  # the kernels call it through the module globals
        _JIT = {"predict": backend.njit(_k_predict, fastmath=fast), "update": backend.njit(_k_update, fastmath=fast),
                "fuse": backend.njit(_k_fused_mean), "floor": backend.njit(_k_floor)}
    return _JIT


def _k_wrap(a):  # pragma: no cover - compiled
    return a - 2.0 * math.pi * np.rint(a * (1.0 / (2.0 * math.pi)))


# Kernel style: two flat functions on 1-D arrays (row-major offsets written out), in real
# arithmetic (the (x, y) pairs motion.py treats as complex numbers are written out: numba's complex
# arithmetic costs compile time). numba's compile time grows with the number of statements, so
# per-track bookkeeping is kept generic (template tables) rather than unrolled by hand. Dimensions are compile-time
# constants so that LLVM unrolls the small fixed loops (2x faster than run-time trip counts).


def _k_predict(x, C, S, src, mu, PI, mask, dt, q, ti, tf, series, tc, xp, Co, So, c_bar):  # pragma: no cover
    """mix + predict of every track, compact layout, all arrays flattened (row-major): ``x, xp (T M n)``,
    ``mu, mask, c_bar (T M)``, ``PI (T M M)``, ``dt (T)``, ``q (T M NQ)`` (each model's Q from its own row;
    ``q_size`` the same in every row); track t's covariances are rows
    ``src[t]`` of ``C (N M 11 11)`` and ``S (N 3)``, its predicted ones rows t of ``Co``, ``So``.

    The weights of a live model's mixture sum to 1 and its members share the sizes, so the mixed
    sizes are copied (not re-summed), the mixed size variances are ``S`` and the spread has no size
    part; F is the identity on the sizes, so ``So = S + q_size dt``."""
    (rp, col, phi_off, phi_pos, phi_pow, turn_pos, om_pos, turn_e, turn_im, turn_dtp,
     q_off, q_par, q_pow) = ti
    (phi_coeff, turn_acc, turn_sign, turn_accf, q_coeff, phi_series) = tf
    (q_cflat, qw_core, mc, mz) = tc
    M = M_MODELS
    n = STATE_DIM
    nc = _NCORE
    cc = _NCORE * _NCORE
    core = _CORE
    ccol = _CCOL
    nq = NQ
    nt = _N_TURN
    no = _N_OMEGA_ROWS
    ns = _NSIZE
    T = dt.shape[0]
    W = np.empty(M * M)
    x0 = np.empty(M * n)
    off = np.empty(M)
    dv = np.empty(nc)
    P0 = np.empty(cc)
    FP = np.empty(cc)
    GT = np.empty(cc)
    Pc = np.empty(cc)
    vals = np.empty(col.shape[0])
    dtp = np.empty(8)
    Er = np.empty(4)  # E0, E1, E2, exp(i phi) of motion.turn_integrals: real and imaginary parts
    Ei = np.empty(4)
    Cw = np.empty(32)  # (4, 8)
    HC = np.empty(32)
    hm = np.empty(7)
    for t in range(T):
        bm = t * M
        bx = bm * n
        bs = src[t] * M * cc  # first core block of the track's covariances
        first = 0  # the first live slot: the shared sizes
        for i in range(M):
            if mu[bm + i] > 0:
                first = i
                break
        # ---- mixing weights: c_bar_j = sum_i PI_ij mu_i, W[j, i] = PI_ij mu_i / c_bar_j (mu_i if 0)
        for j in range(M):
            s = 0.0
            for i in range(M):
                s += mu[bm + i] * PI[(bm + i) * M + j]
            if not mask[bm + j]:
                s = 0.0
            c_bar[bm + j] = s
            for i in range(M):
                W[j * M + i] = PI[(bm + i) * M + j] * mu[bm + i] / s if s > 0 else mu[bm + i]
        # ---- mixed means (theta linearised at model j's own heading); live slots keep the shared sizes
        for j in range(M):
            for k in range(n):
                s = 0.0
                for i in range(M):
                    s += W[j * M + i] * x[bx + i * n + k]
                x0[j * n + k] = s
            thj = x[bx + j * n + THETA]
            o = 0.0
            for i in range(M):
                o += W[j * M + i] * _k_wrap(x[bx + i * n + THETA] - thj)
            off[j] = o
            x0[j * n + THETA] = _k_wrap(thj + o)
            if c_bar[bm + j] > 0:  # sum_i W_ji = 1: the mixture of equal sizes is that size
                for k in range(_SZ0, _SZ1 + 1):
                    x0[j * n + k] = x[bx + first * n + k]
        d = dt[t]
        dtp[0] = 1.0
        for k in range(1, 8):
            dtp[k] = dtp[k - 1] * d
        top = 0
        for j in range(1, M):
            if c_bar[bm + j] > c_bar[bm + top]:
                top = j
        for j in range(M):
            bj = j * n
            bo = (bm + j) * n
            bq = (bm + j) * cc
            r0 = j * (n + 1)
            # ---- transition Phi of model j (sparse, CSR): template entries, then the turn blocks
            for e in range(phi_off[j], phi_off[j + 1]):
                vals[phi_pos[e]] = phi_coeff[e] * dtp[phi_pow[e]]
            acc = turn_acc[j]
            turning = acc >= 0.0
            if turning:
                phi = x0[bj + OMEGA] * d
                Er[3] = math.cos(phi)
                Ei[3] = math.sin(phi)
                if abs(phi) < phi_series[0]:  # Taylor series
                    for c in range(3):
                        sr = 0.0
                        si = 0.0
                        pk = 1.0
                        for k in range(series.shape[0] // 6):
                            sr += pk * series[k * 6 + c]
                            si += pk * series[k * 6 + 3 + c]
                            pk *= phi
                        Er[c] = sr
                        Ei[c] = si
                else:  # E0 = sinc(phi/2) exp(i phi/2), E_n = (exp(i phi) - n E_{n-1}) / (i phi)
                    h = 0.5 * phi
                    sc = math.sin(h) / h
                    Er[0] = sc * math.cos(h)
                    Ei[0] = sc * math.sin(h)
                    for c in range(1, 3):
                        Er[c] = (Ei[3] - c * Ei[c - 1]) / phi
                        Ei[c] = -(Er[3] - c * Er[c - 1]) / phi
                for k in range(nt):
                    eb = Ei[turn_e[k]] if turn_im[k] else Er[turn_e[k]]
                    vals[turn_pos[j * nt + k]] = eb * (dtp[turn_dtp[k]] * (acc if turn_accf[k] > 0 else 1.0)) * turn_sign[k]
                for k in range(no):
                    vals[om_pos[j * no + k]] = 0.0
            # ---- mean: f(x0) = Phi x0 (Phi's omega column only moves theta)
            for a in range(n):
                s = 0.0
                for e in range(rp[r0 + a], rp[r0 + a + 1]):
                    s += vals[e] * x0[bj + col[e]]
                xp[bo + a] = s
            xp[bo + THETA] = _k_wrap(xp[bo + THETA])
            if turning:  # Jacobian, omega column: i (dt^2 E1 v + dt^3 E2 a), i dt R (v + a dt), i dt R a
                vx = x0[bj + VX]
                vy = x0[bj + VY]
                ax = x0[bj + AX] * acc
                ay = x0[bj + AY] * acc
                ur = dtp[2] * (Er[1] * vx - Ei[1] * vy) + dtp[3] * (Er[2] * ax - Ei[2] * ay)
                ui = dtp[2] * (Er[1] * vy + Ei[1] * vx) + dtp[3] * (Er[2] * ay + Ei[2] * ax)
                rr = -d * Ei[3]  # i dt exp(i phi)
                ri = d * Er[3]
                wr = vx + ax * d
                wi = vy + ay * d
                bo6 = j * no
                vals[om_pos[bo6]] = -ui
                vals[om_pos[bo6 + 1]] = ur
                vals[om_pos[bo6 + 2]] = rr * wr - ri * wi
                vals[om_pos[bo6 + 3]] = rr * wi + ri * wr
                vals[om_pos[bo6 + 4]] = rr * ax - ri * ay
                vals[om_pos[bo6 + 5]] = rr * ay + ri * ax
            if not c_bar[bm + j] > 0:
                continue  # a dead slot (masked model): mean only, covariance filled in below
            # ---- mixed core covariance P0 = sum_i W_ji (P_i + d d^T), d = x_i - x0_j (full squares)
            for a in range(cc):
                P0[a] = 0.0
            thj = x[bx + bj + THETA]
            for i in range(M):
                w = W[j * M + i]
                if w == 0.0:
                    continue
                sw = math.sqrt(w)
                bi = bx + i * n
                for k in range(nc):
                    dv[k] = (x[bi + core[k]] - x0[bj + core[k]]) * sw
                dv[_CTHETA] = _k_wrap(_k_wrap(x[bi + THETA] - thj) - off[j]) * sw
                bc = bs + i * cc
                for a in range(cc):  # one flat run of 121: vectorised (runs of 11 are unrolled to scalar code)
                    P0[a] += w * C[bc + a]
                for a in range(nc):
                    da = dv[a]
                    ra = a * nc
                    for b in range(nc):
                        P0[ra + b] += da * dv[b]
            # ---- Pp = F P0 F^T over F's non-zeros (core rows): G = F P0 (row axpys), then F G^T
            for a in range(nc):
                ra = a * nc
                for b in range(nc):
                    FP[ra + b] = 0.0
                for e in range(rp[r0 + core[a]], rp[r0 + core[a] + 1]):
                    f = vals[e]
                    r = ccol[e] * nc
                    for b in range(nc):
                        FP[ra + b] += f * P0[r + b]
            for a in range(nc):
                for b in range(nc):
                    GT[b * nc + a] = FP[a * nc + b]
            for a in range(nc):
                ra = a * nc
                for b in range(nc):
                    Pc[ra + b] = 0.0
                for e in range(rp[r0 + core[a]], rp[r0 + core[a] + 1]):
                    f = vals[e]
                    r = ccol[e] * nc
                    for b in range(nc):
                        Pc[ra + b] += f * GT[r + b]
            for a in range(nc):  # symmetrised, as predict's _sym
                for b in range(nc):
                    Co[bq + a * nc + b] = 0.5 * (Pc[a * nc + b] + Pc[b * nc + a])
            # ---- process noise at the mixed prior: template entries (core ones here), then q_omega C^T Hm C
            for e in range(q_off[j], q_off[j + 1]):
                cf = q_cflat[e]
                if cf >= 0:
                    Co[bq + cf] += q[(bm + j) * nq + q_par[e]] * q_coeff[e] * dtp[q_pow[e]]
            if turning:
                # impulse response g(u) = sum_k C_k u^k on [p_xy, v_xy, a_xy, theta, omega], Cw (4, 8)
                ax = x0[bj + AX] * acc
                ay = x0[bj + AY] * acc
                jvx = -(x0[bj + VY] + ay * d)  # J v1, v1 = v + a dt
                jvy = x0[bj + VX] + ax * d
                for k in range(32):
                    Cw[k] = 0.0
                Cw[7] = 1.0
                Cw[14] = 1.0
                Cw[10] = jvx
                Cw[11] = jvy
                Cw[12] = -ay
                Cw[13] = ax
                Cw[16] = 0.5 * jvx
                Cw[17] = 0.5 * jvy
                Cw[24] = -ay * (-1.0 / 6.0)
                Cw[25] = ax * (-1.0 / 6.0)
                qo = q[(bm + j) * nq + _Q_OMEGA]
                for k in range(7):  # Hm_kl = q_omega dt^(k+l+1) / (k+l+1) depends on k + l only
                    hm[k] = dtp[k + 1] * (qo / (k + 1))
                for k in range(4):  # HC = Hm Cw
                    for c in range(8):
                        s = 0.0
                        for l in range(4):
                            s += hm[k + l] * Cw[l * 8 + c]
                        HC[k * 8 + c] = s
                for a in range(8):
                    for b in range(a, 8):
                        s = 0.0
                        for k in range(4):
                            s += Cw[k * 8 + a] * HC[k * 8 + b]
                        Co[bq + qw_core[a] * nc + qw_core[b]] += s
                        if a != b:
                            Co[bq + qw_core[b] * nc + qw_core[a]] += s
        # ---- shared size variances: S + the size entries of the noise template (the same in every model, and
        # so is q_size: the row of the most probable one is taken)
        for k in range(ns):
            So[t * ns + k] = S[src[t] * ns + k]
        for e in range(q_off[top], q_off[top + 1]):
            cf = q_cflat[e]
            if cf < 0:
                So[t * ns - 1 - cf] += q[(bm + top) * nq + q_par[e]] * q_coeff[e] * dtp[q_pow[e]]
        for j in range(M):  # dead slots: a finite copy (nothing reads it: mu = 0, see cycle.predict_compact)
            if not c_bar[bm + j] > 0:
                for a in range(cc):
                    Co[(bm + j) * cc + a] = Co[(bm + top) * cc + a]


def _k_update(x, C, S, rows, wc, z, Rd, tc, ll, w_post):  # pragma: no cover - compiled
    """Update of rows ``rows`` of ``x (T M n)`` and the compact covariances ``C (T M 11 11)``, ``S (T 3)``
    in place, every live model; fills ``ll, w_post (K M)``. All arrays flattened (row-major):
    ``wc (K M)``, ``z (K 9)``, ``Rd (K M 9)`` the diagonal of each model's R (the size variances the same in
    every model).

    R diagonal and the sizes decoupled: the update is a 6-D update of the core (x, y, z, vx, vy,
    theta: ``mc`` in core numbering, ``mz`` in the measurement) per live model and three scalar
    updates of the shared sizes, once per track (with the size variances of the first live model's R: they
    are the same in every model); ``log L = log L_core + log L_size``, exactly the 9-D likelihood of
    :func:`immmot.filter.imm.update` (S is block diagonal). A component with ``Rd = +inf`` is not
    measured: it drops out (the exact limit; an unmeasured velocity). K is kept transposed
    (``Kt = S^-1 H P``). Returns -1, or the index k of the first row whose S is not positive definite."""
    (q_cflat, qw_core, mc, mz) = tc
    M = M_MODELS
    n = STATE_DIM
    nc = _NCORE
    cc = _NCORE * _NCORE
    nm = _NMC
    mt = _MC_THETA
    ns = _NSIZE
    nz = MEAS_DIM
    core = _CORE
    K = rows.shape[0]
    zz = np.empty(nz)
    act = np.empty(nm, np.int64)
    y = np.empty(nm)
    HP = np.empty(nm * nc)
    Sm = np.empty(nm * nm)
    Lo = np.empty(nm * nm)
    Li = np.zeros(nm * nm)
    dinv = np.empty(nm)
    Kt = np.empty(nm * nc)
    A = np.empty(cc)
    B = np.empty(nc * nm)
    xs = np.empty(ns)
    log2pi = math.log(2.0 * math.pi)
    for k in range(K):
        r = rows[k]
        bw = k * M
        best = 0  # heading flip against the predicted heading of the most probable model
        first = -1
        for m in range(M):
            if wc[bw + m] > wc[bw + best]:
                best = m
            if first < 0 and wc[bw + m] > 0:
                first = m
        for a in range(nz):
            zz[a] = z[k * nz + a]
        th = zz[mz[mt]]
        if abs(_k_wrap(th - x[(r * M + best) * n + THETA])) > 0.5 * math.pi:
            zz[mz[mt]] = _k_wrap(th + math.pi)
        # ---- the shared sizes: scalar Kalman updates (Joseph form), their share of the log-likelihood
        lls = 0.0
        if first >= 0:
            for s in range(ns):
                xs[s] = x[(r * M + first) * n + _SZ0 + s]
                rv = Rd[(bw + first) * nz + _SZ0 + s]
                if not rv < math.inf:
                    continue  # not measured
                p = S[r * ns + s]
                sv = p + rv
                ys = zz[_SZ0 + s] - xs[s]
                g = p / sv
                xs[s] += g * ys
                S[r * ns + s] = (1.0 - g) * (1.0 - g) * p + g * g * rv
                lls -= 0.5 * (ys * ys / sv + math.log(sv) + log2pi)
        for m in range(M):
            if not wc[bw + m] > 0:
                continue  # a dead slot (masked model) keeps its prediction
            bx = (r * M + m) * n
            bc = (r * M + m) * cc
            br = (bw + m) * nz  # model m's R
            na = 0  # the measured core components of this model (Rd finite), theta's place among them
            mta = -1
            for a in range(nm):
                if Rd[br + mz[a]] < math.inf:
                    if a == mt:
                        mta = na
                    act[na] = a
                    na += 1
            for u in range(na):
                a = act[u]
                y[u] = zz[mz[a]] - x[bx + core[mc[a]]]
                ra = bc + mc[a] * nc
                for b in range(nc):
                    HP[u * nc + b] = C[ra + b]
            if mta >= 0:
                y[mta] = _k_wrap(y[mta])
            for u in range(na):
                for v in range(na):
                    Sm[u * nm + v] = HP[u * nc + mc[act[v]]]
                Sm[u * nm + u] += Rd[br + mz[act[u]]]
            # Cholesky S = L L^T, L^-1 by forward substitution
            for a in range(na):
                for b in range(a + 1):
                    s = Sm[a * nm + b]
                    for c in range(b):
                        s -= Lo[a * nm + c] * Lo[b * nm + c]
                    if a == b:
                        if not s > 0.0:
                            return k
                        Lo[a * nm + a] = math.sqrt(s)
                    else:
                        Lo[a * nm + b] = s / Lo[b * nm + b]
            for a in range(na):
                dinv[a] = 1.0 / Lo[a * nm + a]
                Li[a * nm + a] = dinv[a]
                for b in range(a):
                    s = 0.0
                    for c in range(b, a):
                        s += Lo[a * nm + c] * Li[c * nm + b]
                    Li[a * nm + b] = -s * dinv[a]
            # S^-1 = L^-T L^-1 (into Sm), K^T = S^-1 (H P)
            for a in range(na):
                for b in range(a, na):
                    s = 0.0
                    for c in range(b, na):
                        s += Li[c * nm + a] * Li[c * nm + b]
                    Sm[a * nm + b] = s
                    Sm[b * nm + a] = s
            for a in range(na):
                for b in range(nc):
                    Kt[a * nc + b] = 0.0
                for c in range(na):
                    f = Sm[a * nm + c]
                    for b in range(nc):
                        Kt[a * nc + b] += f * HP[c * nc + b]
            # log-likelihood from the whitened innovation L^-1 y
            q2 = 0.0
            logdet = 0.0
            for a in range(na):
                s = 0.0
                for c in range(a + 1):
                    s += Li[a * nm + c] * y[c]
                q2 += s * s
                logdet -= 2.0 * math.log(dinv[a])
            ll[bw + m] = -0.5 * (q2 + logdet + na * log2pi) + lls
            for c in range(na):
                f = y[c]
                for b in range(nc):
                    x[bx + core[b]] += f * Kt[c * nc + b]
            x[bx + THETA] = _k_wrap(x[bx + THETA])
            for s in range(ns):
                x[bx + _SZ0 + s] = xs[s]
            # Joseph form, H a selection: A = P - K (H P), B = A H^T - K R, P = A - B K^T (upper, mirrored)
            for a in range(cc):
                A[a] = C[bc + a]
            for c in range(na):
                for a in range(nc):
                    f = Kt[c * nc + a]
                    for b in range(nc):
                        A[a * nc + b] -= f * HP[c * nc + b]
            for a in range(nc):
                for b in range(na):
                    B[a * nm + b] = A[a * nc + mc[act[b]]] - Kt[b * nc + a] * Rd[br + mz[act[b]]]
            for a in range(nc):
                for b in range(a, nc):
                    s = A[a * nc + b]
                    for c in range(na):
                        s -= B[a * nm + c] * Kt[c * nc + b]
                    C[bc + a * nc + b] = s
                    C[bc + b * nc + a] = s
        # model probabilities: mu_j ∝ c_bar_j L_j (log-sum-exp), -inf where inactive
        top = -np.inf
        for m in range(M):
            if not wc[bw + m] > 0:
                ll[bw + m] = -np.inf
                w_post[bw + m] = -np.inf
            else:
                w_post[bw + m] = math.log(wc[bw + m]) + ll[bw + m]
            top = max(top, w_post[bw + m])
        tot = 0.0
        for m in range(M):
            w_post[bw + m] = math.exp(w_post[bw + m] - top)
            tot += w_post[bw + m]
        for m in range(M):
            w_post[bw + m] /= tot
    return -1


def _k_floor(mu, floor, active):  # pragma: no cover - compiled
    """:func:`immmot.filter.imm.floor_probabilities` in place on ``mu (T, M)``, row by row (``floor (T,)``):
    rows without an active entry below the floor are left as they are (the numpy version rescales them
    by 1 / sum, a rounding-level difference)."""
    T, M = mu.shape
    for t in range(T):
        f = floor[t]
        nlow = 0
        for m in range(M):
            if not active[t, m]:
                mu[t, m] = 0.0
            elif mu[t, m] < f:
                nlow += 1
        if nlow == 0:
            continue
        low = np.zeros(M, np.bool_)
        for m in range(M):
            low[m] = active[t, m] and mu[t, m] < f
        for _ in range(M - 1):
            budget = 1.0
            s = 0.0
            for m in range(M):
                if low[m]:
                    budget -= f
                elif active[t, m]:
                    s += mu[t, m]
            scale = budget / s if s > 0 else 1.0
            more = False
            for m in range(M):
                if low[m]:
                    mu[t, m] = f
                elif active[t, m]:
                    mu[t, m] *= scale
                    if mu[t, m] < f:
                        more = True
            if not more:
                break
            for m in range(M):
                if active[t, m] and not low[m] and mu[t, m] < f:
                    low[m] = True


def _k_fused_mean(x, w, out):  # pragma: no cover - compiled
    """:func:`immmot.filter.cycle.fused_mean` for ``x (T, M, n)``, ``w (T, M)`` into ``out (T, n)``."""
    T, M, n = x.shape
    two_pi = 2.0 * math.pi
    for t in range(T):
        s = 0.0
        top = 0
        for m in range(M):
            s += w[t, m]
            if w[t, m] > w[t, top]:
                top = m
        inv = 1.0 / max(s, 1e-300)
        for k in range(n):
            out[t, k] = 0.0
        for m in range(M):
            wm = w[t, m] * inv
            for k in range(n):
                out[t, k] += wm * x[t, m, k]
        ref = x[t, top, THETA]
        a = 0.0
        for m in range(M):  # (d + pi) mod 2 pi - pi, by floor (float % is a slow fmod)
            d = x[t, m, THETA] - ref
            a += w[t, m] * (d - two_pi * math.floor((d + math.pi) / two_pi))
        m_ = ref + a * inv
        out[t, THETA] = m_ - two_pi * math.floor((m_ + math.pi) / two_pi)

# --------------------------------------------------------------------------- entry points


def predict_kernel(x, C, S, src, mu, PI, mask, dt, q, xp, Co, So, c_bar) -> None:
    """:func:`_k_predict` with the model tables; the arguments as there (flat C-contiguous arrays)."""
    _compiled()["predict"](x, C, S, src, mu, PI, mask, dt, q, *_TABLES, _CTABLES, xp, Co, So, c_bar)


def update_kernel(x, C, S, rows, wc, z, Rd, ll, w_post) -> int:
    """:func:`_k_update` with the layout tables: -1, or the index of the first row whose S is not positive
    definite."""
    return _compiled()["update"](x, C, S, rows, wc, z, Rd, _CTABLES, ll, w_post)


def floor_kernel(mu: np.ndarray, floor: np.ndarray, active: np.ndarray) -> None:
    """:func:`_k_floor`: the probability floor in place on ``mu (T, M)``, ``floor (T,)``, ``active (T, M)``."""
    _compiled()["floor"](mu, floor, active)


def fused_mean_kernel(x: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
    """:func:`_k_fused_mean`: the fused means of ``x (T, M, n)`` with weights ``w (T, M)`` into ``out (T, n)``."""
    _compiled()["fuse"](x, w, out)


__all__ = ["predict_kernel", "update_kernel", "floor_kernel", "fused_mean_kernel"]

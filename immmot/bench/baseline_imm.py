"""The per-track IMM baseline of ``immmot bench speed``: the tracker's IMM written the way most trackers are.

One filterpy ``IMMEstimator`` per track over filterpy ``KalmanFilter`` objects, one per enabled
model (a bare filter for single-model classes: filterpy's IMM wants two models or more), stepped
in a Python loop over the tracks. CV and CA are linear: ``F`` and ``Q`` come from the project's
own :func:`immmot.filter.motion.propagate` / :func:`immmot.filter.motion.process_noise` (cached per model,
class and ``dt``: they do not depend on the state). CTRV and CTRA are EKF-style: before every
prediction ``F`` is set to the model's Jacobian and ``Q`` to its noise at the mixed prior, and
``x`` to ``f(x)`` (:class:`_EKFModel`). Same models, same noise (each filter its own model's Q and R,
from the tracker's per-model tables), same initialisation as the vectorised path; the differences, all
negligible away from +-pi:

* filterpy mixes headings linearly (the project: wrapped differences): before each prediction the
  models' headings are brought within pi of the most probable model's, and theta is wrapped after
  each prediction and update, as any tracker does;
* the measured yaw is aligned per track (heading flips against the most probable model, then
  brought within pi of it) because filterpy's ``KalmanFilter`` has no residual function;
* filterpy computes likelihoods by ``exp`` (floored at the smallest float), the project in logs;
* the model-probability floor (1e-3) and "unmatched: mu = c_bar" are applied to filterpy's ``mu``
  (then its mixing probabilities are recomputed), as the project does.

Plugged into :class:`immmot.tracker.Tracker` with ``Tracker(cfg, imm_backend=PerTrackIMM())``: the
tracker keeps its array layout (association, lifecycle and the report are unchanged), so this
object copies each filter's ``x`` and ``P`` into the arrays after each step. Masked models
(the unused slots of single-model classes) get the mean prediction of the vectorised path (one
vectorised call per frame) and the covariance of the live slot, which nothing reads.

filterpy is a test extra (``pip install -e .[test]``); :func:`available` says whether it is there.
"""

from __future__ import annotations

import importlib.util

import numpy as np

from immmot.filter.compact import CompactCov, pack_cov, unpack_cov
from immmot.filter.cycle import fused_mean
from immmot.filter.imm import M_MODELS, floor_probabilities
from immmot.filter.motion import process_noise, propagate, wrap
from immmot.state import MEAS_DIM, MEAS_IDX, MEAS_THETA, MODEL_INDEX, STATE_DIM, THETA

_TURNING = (MODEL_INDEX["CTRV"], MODEL_INDEX["CTRA"])
_H = np.zeros((MEAS_DIM, STATE_DIM))
_H[np.arange(MEAS_DIM), MEAS_IDX] = 1.0


def available() -> bool:
    """Whether filterpy is installed (the baseline needs it)."""
    return importlib.util.find_spec("filterpy") is not None


def _filter_classes():
    from filterpy.kalman import IMMEstimator, KalmanFilter

    class _EKFModel(KalmanFilter):
        """A turning model (CTRV / CTRA): EKF prediction ``x = f(x)``, ``F`` = Jacobian at ``x``,
        ``Q`` at ``x`` (the mixed prior), from :mod:`immmot.filter.motion`. The update is filterpy's."""

        def __init__(self, model: int, q: np.ndarray) -> None:
            super().__init__(dim_x=STATE_DIM, dim_z=MEAS_DIM)
            self.model = (model,)
            self.q1 = q[None]
            self.dt1 = np.zeros(1)

        def predict(self, u=None, B=None, F=None, Q=None):  # noqa: ARG002 (filterpy's signature)
            x = self.x[None, None]
            xp, J = propagate(x, self.dt1, self.model)
            self.F = J[0, 0]
            self.Q = process_noise(x, self.dt1, self.q1, self.model)[0, 0]
            self.x = xp[0, 0]
            self.P = self.F @ self.P @ self.F.T + self.Q
            self.x_prior = self.x.copy()
            self.P_prior = self.P.copy()

    return IMMEstimator, KalmanFilter, _EKFModel


class _Bank:
    """The filters of one track: ``slots`` (enabled model indices), ``filters`` and, for two or more
    models, the ``imm`` (filterpy ``IMMEstimator``)."""

    __slots__ = ("label", "slots", "filters", "imm")

    def __init__(self, label, slots, filters, imm) -> None:
        self.label, self.slots, self.filters, self.imm = label, slots, filters, imm

    @property
    def cbar(self) -> np.ndarray:
        return self.imm.cbar if self.imm is not None else np.ones(1)

    def set_mu(self, mu: np.ndarray) -> None:
        if self.imm is not None:
            self.imm.mu = np.array(mu, dtype=float)
            self.imm._compute_mixing_probabilities()  # filterpy recomputes them only in update()
            self.imm._compute_state_estimate()


class PerTrackIMM:
    """An :class:`immmot.tracker.IMMBackend`: one filterpy IMM per track (see the module)."""

    def __init__(self) -> None:
        if not available():
            raise ImportError("the per-track baseline needs filterpy (pip install -e .[test])")
        self._IMM, self._KF, self._EKF = _filter_classes()
        self.banks: list[_Bank] = []
        self._p = None
        self._linear: dict[tuple[int, int, float], tuple[np.ndarray, np.ndarray]] = {}

    # ---------------------------------------------------------------- Tracker hooks

    def bind(self, params) -> None:
        if not np.all(np.isfinite(params.R_diag)):
            raise ValueError("the per-track filterpy baseline needs every measured component finite in R "
                             "(a class with measurement.velocity: false has R_vv = +inf)")
        self._p = params

    def reset(self) -> None:
        self.banks = []

    def _linear_fq(self, model: int, label: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        key = (model, label, dt)
        fq = self._linear.get(key)
        if fq is None:
            x0 = np.zeros((1, 1, STATE_DIM))
            d = np.array([dt])
            F = propagate(x0, d, (model,))[1][0, 0]
            Q = process_noise(x0, d, self._p.q[label, model][None], (model,))[0, 0]
            fq = self._linear[key] = (F, Q)
        return fq

    def predict_compact(self, x, C, mu, PI, mask, dt, q, *, src=None, out=None):  # noqa: ARG002
        """Every track's IMM predicts (mixing, per-model prediction); results copied into the arrays
        (covariances packed into the tracker's compact layout, :class:`immmot.filter.compact.CompactCov`)."""
        T = len(self.banks)
        if T != len(x):
            raise RuntimeError(f"PerTrackIMM holds {T} tracks, the tracker {len(x)}")
        xp = np.empty((T, M_MODELS, STATE_DIM))
        Pp = np.empty((T, M_MODELS, STATE_DIM, STATE_DIM))
        c_bar = np.zeros((T, M_MODELS))
        for t, bank in enumerate(self.banks):
            d = float(dt[t])
            for j, f in zip(bank.slots, bank.filters):
                if j in _TURNING:
                    f.dt1[0] = d
                else:
                    f.F, f.Q = self._linear_fq(j, bank.label, d)
            c_bar[t, bank.slots] = bank.cbar  # filterpy's c_bar = mu M, from the last update
            if bank.imm is not None:
                # filterpy mixes headings linearly: bring them within pi of the most probable model's first
                ref = bank.filters[int(np.argmax(bank.imm.mu))].x[THETA]
                for f in bank.filters:
                    f.x[THETA] = ref + wrap(f.x[THETA] - ref)
                bank.imm.predict()
            else:
                bank.filters[0].predict()
            for j, f in zip(bank.slots, bank.filters):
                f.x[THETA] = wrap(f.x[THETA])
                xp[t, j] = f.x
                Pp[t, j] = f.P
        dead = ~(c_bar > 0)
        if dead.any():  # masked slots: the vectorised path's mean prediction, the live slot's covariance
            r = np.flatnonzero(dead.any(axis=1))
            w = np.asarray(mu)[r]
            x0 = fused_mean(np.asarray(x)[r], w)
            xd, _ = propagate(np.repeat(x0[:, None], M_MODELS, axis=1), np.asarray(dt)[r])
            top = np.argmax(c_bar[r], axis=1)
            dr, dj = np.nonzero(dead[r])
            xp[r[dr], dj] = xd[dr, dj]
            Pp[r[dr], dj] = Pp[r[dr], top[dr]]
        packed = pack_cov(Pp, c_bar)
        if out is None:
            return xp, packed, c_bar
        out.core[:T], out.size[:T] = packed.core, packed.size
        return xp, CompactCov(out.core[:T], out.size[:T]), c_bar

    def update_compact(self, xp, Cp, c_bar, z, R, rows, log_mu_floor, mask=None, *, inplace=False):
        """Matched tracks: ``imm.update(z)``; unmatched: ``mu = c_bar``; the floor; results into ``xp, Cp``.
        ``R (K, M, 9)``: the diagonals of each model's measurement covariance (or ``(K, 9)`` one for every
        model), as :func:`immmot.filter.cycle.update_compact` takes them."""
        T = len(self.banks)
        x = xp if inplace else xp.copy()
        P = unpack_cov(Cp)
        active = (c_bar > 0) if mask is None else (c_bar > 0) & mask
        mu = np.where(active, c_bar, 0.0)
        rows = np.asarray(rows, dtype=np.intp)
        R = np.asarray(R, dtype=float)
        if R.ndim == 2:
            R = np.broadcast_to(R[:, None], (len(rows), M_MODELS, MEAS_DIM))
        ll = np.full((len(rows), M_MODELS), -np.inf)
        for k, r in enumerate(rows):
            bank = self.banks[r]
            zk = np.array(z[k], dtype=float)
            ref = x[r, bank.slots[int(np.argmax(bank.cbar))], THETA]
            if abs(wrap(zk[MEAS_THETA] - ref)) > 0.5 * np.pi:  # heading flip
                zk[MEAS_THETA] += np.pi
            zk[MEAS_THETA] = ref + wrap(zk[MEAS_THETA] - ref)
            for j, f in zip(bank.slots, bank.filters):  # headings within pi of ref: filterpy's innovation is wrapped
                f.x[THETA] = ref + wrap(f.x[THETA] - ref)
                f.R = np.diag(R[k, j])  # model j's R, from its diagonal
            if bank.imm is not None:
                bank.imm.update(zk)
                mu[r, bank.slots] = bank.imm.mu
            else:
                bank.filters[0].update(zk)
            for j, f in zip(bank.slots, bank.filters):
                f.x[THETA] = wrap(f.x[THETA])
                x[r, j] = f.x
                P[r, j] = f.P
                ll[k, j] = f.log_likelihood
        floored = floor_probabilities(mu, np.exp(np.asarray(log_mu_floor, dtype=float)), active)
        for t in np.flatnonzero(np.any(floored != mu, axis=1) | ~np.isin(np.arange(T), rows)):
            bank = self.banks[t]
            bank.set_mu(floored[t, bank.slots])  # unmatched (mu = c_bar) or floored
        packed = pack_cov(P, c_bar)
        if inplace:
            Cp.core[...], Cp.size[...] = packed.core, packed.size
            packed = Cp
        return x, packed, floored, ll

    def commit(self, keep, bx, bC, bmu, label_all) -> None:
        """Births (rows T.. of ``label_all``) become new filter banks, then only rows ``keep`` stay."""
        T = len(self.banks)
        p = self._p
        bP = unpack_cov(bC)
        for b in range(len(bx)):
            label = int(label_all[T + b])
            slots = [int(j) for j in np.flatnonzero(p.mask[label])]
            filters = []
            for j in slots:
                f = self._EKF(j, p.q[label, j]) if j in _TURNING else self._KF(dim_x=STATE_DIM, dim_z=MEAS_DIM)
                f.H = _H.copy()
                f.R = np.diag(p.R_diag[label, j])
                f.x = bx[b, j].copy()
                f.P = bP[b, j].copy()
                filters.append(f)
            imm = self._IMM(filters, bmu[b, slots], p.PI[label][np.ix_(slots, slots)]) if len(slots) > 1 else None
            self.banks.append(_Bank(label, slots, filters, imm))
        self.banks = [self.banks[i] for i in np.flatnonzero(keep)]


def agreement(frames: list, cfg=None, n_frames: int = 8) -> dict:
    """Track the first ``n_frames`` frames with the vectorised IMM and with :class:`PerTrackIMM`; the largest
    differences of the report's arrays and whether ids and matches are the same."""
    from immmot.tracker import Tracker

    a, b = Tracker(cfg), Tracker(cfg, imm_backend=PerTrackIMM())
    diff = {k: 0.0 for k in ("pred_box", "pred_model_box_live", "mu_prior", "track_box", "track_mu", "loglik")}
    same_ids = same_matches = True
    tracks = predicted = differing = 0
    tol = 1e-6
    for f in frames[:n_frames]:
        ra, rb = a.step(f), b.step(f)
        same_ids &= np.array_equal(ra.track_id, rb.track_id) and np.array_equal(ra.pred_id, rb.pred_id)
        same_matches &= np.array_equal(ra.matched_det, rb.matched_det)
        if not (np.array_equal(ra.pred_id, rb.pred_id) and np.array_equal(ra.track_id, rb.track_id)):
            continue
        tracks += len(ra.track_id)
        live = ra.mu_prior > 0
        dth = np.abs(wrap(ra.pred_model_box[..., 6] - rb.pred_model_box[..., 6]))
        dth[~live] = 0.0
        off = (np.abs(ra.pred_model_box[..., :6] - rb.pred_model_box[..., :6]).max(axis=2) * live).max(axis=1) \
            if len(live) else np.zeros(0)
        differing += int(np.count_nonzero((np.maximum(off, dth.max(axis=1) if len(live) else off) > tol)))
        predicted += len(ra.pred_id)
        pairs = {"pred_box": (ra.pred_box, rb.pred_box), "mu_prior": (ra.mu_prior, rb.mu_prior),
                 "pred_model_box_live": (ra.pred_model_box[live], rb.pred_model_box[live]),
                 "track_box": (ra.track_box, rb.track_box), "track_mu": (ra.track_mu, rb.track_mu)}
        fin = np.isfinite(ra.loglik) & np.isfinite(rb.loglik)
        pairs["loglik"] = (ra.loglik[fin], rb.loglik[fin])
        for k, (u, v) in pairs.items():
            if np.size(u):
                d = np.abs(np.asarray(u) - np.asarray(v))
                if k.endswith("box") or k == "pred_model_box_live":
                    d[..., 6] = np.abs(wrap(np.asarray(u)[..., 6] - np.asarray(v)[..., 6]))
                diff[k] = max(diff[k], float(d.max()))
    return {"frames": min(n_frames, len(frames)), "track_rows_compared": tracks, "same_track_ids": bool(same_ids),
            "same_matches": bool(same_matches), "max_abs_diff": diff, "predicted_rows": predicted,
            "predicted_rows_differing": differing, "tolerance": tol,
            "note": "rows differing beyond the tolerance: tracks whose models' headings span more than a half-turn, "
                    "where the circular mean is ambiguous (the vectorised mixing linearises at each model's own "
                    "heading, the baseline at the most probable model's)"}


__all__ = ["PerTrackIMM", "available", "agreement"]

"""The IMM-MOT tracker: one ``step(frame) -> FrameReport`` per key frame.

Data flow of a step::

    preprocess  DBSE -> score filter -> NMS                         (immmot.stages.preprocess)
    predict     IMM mixing -> per-model prediction -> fused boxes   (immmot.filter.cycle)
    associate   per class, stage 1 (3D / BEV GIoU) + stage 2        (immmot.stages.association)
    update      matched rows: per-model KF/EKF update, model probabilities
    lifecycle   DW / count / confidence scores and statuses; births; deaths
    report      an immutable FrameReport for the sinks

Track state is struct-of-arrays: ``x (T, M, 14)``, covariances in the compact layout of
:class:`immmot.filter.compact.CompactCov` (``core (T, M, 11, 11)``, ``size (T, 3)``; :attr:`Tracker.P`
gives the full ``(T, M, 14, 14)``), ``mu (T, M)``, ``label (T,)``, ``ids (T,)``; per-class
parameters are gathered by label, so one call handles every class at once. The covariance
stack, the one large array, is never copied between frames: the prediction writes it into a
new buffer with room for the frame's births behind it, the update writes the matched rows in
place, and dropping dead tracks only updates the list of live rows. A new scene resets the
tracker; track ids keep counting across scenes, so an id is unique within a whole run. A frame that
comes more than ``stream.max_gap_s`` after the previous one of its scene ends every track (their
deaths carry the gap as their reason, the report its :class:`~immmot.report.TimeGap`) and is tracked
as if the scene started there: nothing is predicted across the gap.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from immmot.stages.association import associate
from immmot.classes import TRACKING_CLASSES
from immmot.config.tree import TrackerConfig
from immmot.errors import InputError
from immmot.frames import Detections, Frame
from immmot.filter.compact import CompactCov, empty_compact, init_compact, unpack_cov
from immmot.filter.cycle import fused_mean, predict_compact, update_compact
from immmot.filter.imm import stack_arrays
from immmot.stages.lifecycle import DEAD, EVENT_NAMES, STATUS_NAMES, LifecycleEvents, LifecycleManager
from immmot.filter.motion import initial_covariance_diag, noise_table
from immmot.stages.preprocess import nms_per_class, preprocess
from immmot.report import DET_INVALID, Events, FrameReport, StageMatches, TimeGap
from immmot.state import H, L, MEAS_DIM, MODEL_NAMES, STATE_DIM, THETA, VX, VY, W, X, Y, Z

BOX_IDX = np.array([X, Y, Z, W, L, H, THETA])
"""State components that form a box (cx, cy, cz, w, l, h, yaw)."""


def measurements(det: Detections) -> np.ndarray:
    """Measurement vectors ``z = [x, y, z, w, l, h, vx, vy, theta]`` (K, 9) of detections."""
    z = np.empty((len(det), MEAS_DIM))
    z[:, :6] = det.boxes[:, :6]
    z[:, 6:8] = det.velocity
    z[:, 8] = det.boxes[:, 6]
    return z


def valid_detections(det: Detections) -> np.ndarray:
    """Rows the tracker can use: finite numbers, positive sizes, a known class, score in [0, 1].

    Loaders drop such records with a counted warning already; this guard keeps a bad
    record from another source from ever reaching numpy as NaN.
    """
    ok = np.all(np.isfinite(det.boxes), axis=1) & np.all(np.isfinite(det.velocity), axis=1)
    ok &= np.isfinite(det.score) & (det.score >= 0) & (det.score <= 1)
    ok &= np.all(det.boxes[:, 3:6] > 0, axis=1)
    ok &= (det.label >= 0) & (det.label < len(TRACKING_CLASSES))
    return ok


def _ro(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (``a`` itself when it is read-only already)."""
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


@dataclass
class ClassParams:
    """Per-class parameter tables of a tracker, indexed by label; the noise tables have one row per model slot
    (:data:`MODEL_NAMES` order): each model's own Q, R and P0 (``motion.classes.<class>.models``), the class's
    where a model does not deviate. The size entries (``q_size``, R and P0 of w, l, h) are the same in every
    row: the sizes are one filter per track, shared by the models."""

    PI: np.ndarray  # (C, M, M)
    mu0: np.ndarray  # (C, M)
    mask: np.ndarray  # (C, M)
    log_floor: np.ndarray  # (C,)
    q: np.ndarray  # (C, M, NQ) each model's process-noise parameters
    R_diag: np.ndarray  # (C, M, 9) the diagonal of each model's R (R is diagonal; +inf: not measured)
    P0: np.ndarray  # (C, M, 14) each model's newborn variances


def _params(cfg: TrackerConfig) -> ClassParams:
    imm_cfgs = [cfg.motion.imm_for(c) for c in TRACKING_CLASSES]
    imm = stack_arrays(imm_cfgs)
    # each model slot's (MotionNoise, MeasurementNoise); slots a class's IMM does not use get the class's
    noise = [[cm.model_noise(m) if m in ic.models else (cm.noise, cm.measurement) for m in MODEL_NAMES]
             for cm, ic in zip((cfg.motion.classes[c] for c in TRACKING_CLASSES), imm_cfgs)]
    return ClassParams(
        PI=imm.markov, mu0=imm.initial, mask=imm.mask, log_floor=imm.log_mu_floor,
        q=np.stack([noise_table([mn for mn, _ in row]) for row in noise]),
        R_diag=np.array([[np.diagonal(me.R()) for _, me in row] for row in noise]),
        P0=np.array([[initial_covariance_diag(mn, me) for mn, me in row] for row in noise]),
    )


class IMMBackend(Protocol):
    """A filter that owns its per-track state, plugged into :class:`Tracker` in place of the vectorised IMM
    (e.g. :class:`immmot.bench.baseline_imm.PerTrackIMM`, one filterpy IMM per track, for the speed
    benchmark). The tracker keeps its own arrays as well; per frame it calls :meth:`predict_compact` (when it
    has tracks), :meth:`update_compact` and :meth:`commit`."""

    def bind(self, params: ClassParams) -> None:
        """The tracker's per-class tables, once, before any frame."""

    def reset(self) -> None:
        """A new scene: no tracks."""

    def predict_compact(self, x: np.ndarray, cov: CompactCov, mu: np.ndarray, PI: np.ndarray, mask: np.ndarray,
                        dt: np.ndarray, q: np.ndarray, *, src: np.ndarray | None = None,
                        out: CompactCov | None = None) -> tuple[np.ndarray, CompactCov, np.ndarray]:
        """Mixing and prediction of every track: the signature and buffer contract of
        :func:`immmot.filter.cycle.predict_compact`."""

    def update_compact(self, xp: np.ndarray, cov: CompactCov, c_bar: np.ndarray, z: np.ndarray, R: np.ndarray,
                       rows: np.ndarray, log_mu_floor: np.ndarray, mask: np.ndarray | None = None, *,
                       inplace: bool = False) -> tuple[np.ndarray, CompactCov, np.ndarray, np.ndarray]:
        """The update of the matched rows ``rows``: the signature and in-place contract of
        :func:`immmot.filter.cycle.update_compact`, ``R (K, M, 9)`` the diagonals of each model's measurement
        covariance."""

    def commit(self, keep: np.ndarray, bx: np.ndarray, bC: CompactCov, bmu: np.ndarray, label_all: np.ndarray) -> None:
        """The frame's births appended (rows ``T..`` of ``label_all``: means ``bx``, covariances ``bC``,
        probabilities ``bmu``), then only the rows ``keep`` of all of them stay."""


class Tracker:
    """IMM-MOT over a stream of frames; scenes are tracked independently."""

    def __init__(self, cfg: TrackerConfig | None = None, *, imm_backend: IMMBackend | None = None,
                 first_id: int = 0) -> None:
        """``imm_backend``: None (the default) runs the vectorised IMM of :mod:`immmot.filter.cycle`; otherwise
        the filter that owns the per-track state (:class:`IMMBackend`). ``first_id``: the id of the first track
        born (scene-parallel runs start a scene's tracker where the scenes before it left off)."""
        self.cfg = cfg or TrackerConfig()
        self._p = _params(self.cfg)
        self._imm = imm_backend
        if imm_backend is not None:
            imm_backend.bind(self._p)
        self._lc_cfg = self.cfg.lifecycle.effective()
        self._thresholds = {c: (l.dw.active, l.dw.tentative) for c, l in self._lc_cfg.items() if l.kind == "dw"}
        self._max_gap = self.cfg.stream.max_gap_s
        if isinstance(first_id, bool) or int(first_id) != first_id or first_id < 0:
            raise ValueError(f"first_id must be an integer >= 0, got {first_id!r}")
        self._next_id = int(first_id)
        self.scene: str | None = None
        self._reset()

    @property
    def next_id(self) -> int:
        """The id the next track born will get (``first_id`` + the tracks born so far)."""
        return self._next_id

    # ------------------------------------------------------------------ state

    def _reset(self) -> None:
        M = len(MODEL_NAMES)
        self.ids = np.zeros(0, np.int64)
        self.label = np.zeros(0, np.int64)
        self.x = np.zeros((0, M, STATE_DIM))
        # covariances of the live tracks are rows ``_prow`` of the buffer ``_C`` (compact layout, see ``P``):
        # dropping dead rows and appending births then costs no copy of the covariance stack
        self._C = empty_compact(0)
        self._prow = np.zeros(0, np.int64)
        self.mu = np.zeros((0, M))
        self.lifecycle = LifecycleManager(self._lc_cfg)
        self.last_time: float | None = None
        self.last_index = -1
        if self._imm is not None:
            self._imm.reset()

    def _end_at_gap(self, frame: Frame) -> _GapDeaths:
        """End every track before ``frame``, which comes after more than ``stream.max_gap_s``: their last
        states and the gap, then the state of a scene that has just started (track ids keep counting)."""
        box = fused_mean(self.x, self.mu)[:, BOX_IDX]
        gap = TimeGap(scene=frame.scene, index=frame.index, token=frame.token, previous_index=self.last_index,
                      gap_s=frame.timestamp - self.last_time, limit_s=self._max_gap, ended=len(self.ids))
        ended = _GapDeaths(gap, self.ids, self.label, box)
        self._reset()
        return ended

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def P(self) -> np.ndarray:
        """Covariances of the live tracks, (T, M, 14, 14) (a copy, from the compact layout)."""
        return unpack_cov(self._C.take(self._prow))

    # ------------------------------------------------------------------ one frame

    def step(self, frame: Frame) -> FrameReport:
        """Track one frame; raises InputError for frames out of time order within a scene. A frame more than
        ``stream.max_gap_s`` after the previous one of its scene first ends every track (``report.time_gap``)."""
        clock = time.perf_counter
        t_start = clock()
        gap = None
        if frame.scene != self.scene:
            self.scene = frame.scene
            self._reset()
        elif self.last_time is not None and not frame.timestamp > self.last_time:
            raise InputError(
                f"scene {frame.scene}: frame {frame.index} (token {frame.token}) has timestamp "
                f"{frame.timestamp:.6f} s, not after the previous frame's {self.last_time:.6f} s"
            )
        elif (self._max_gap is not None and self.last_time is not None
              and frame.timestamp - self.last_time > self._max_gap):
            gap = self._end_at_gap(frame)  # every track ends; the frame is tracked as the scene's first
        dt = 0.0 if self.last_time is None else frame.timestamp - self.last_time
        p = self._p

        # -- preprocess: invalid rows never enter; DBSE -> score filter -> NMS on the rest
        det = frame.detections
        valid = valid_detections(det)
        vrows = np.flatnonzero(valid)
        pre = preprocess(det.take(vrows) if not valid.all() else det, frame.sensor_xyz, self.cfg.preprocess)
        N = len(det)
        score_raw = det.score.astype(np.float64, copy=True)
        score = score_raw.copy()
        score[vrows] = pre.score
        reason = np.full(N, DET_INVALID, np.int8)
        reason[vrows] = pre.reason
        kept = vrows[pre.kept]  # raw rows of the kept detections
        kdet = pre.detections
        t_pre = clock()

        # -- predict
        T = len(self.ids)
        lab = self.label
        # the predicted covariances go into a buffer with room for this frame's births behind them
        Cbuf = empty_compact(T + len(kdet))
        if T:
            predict = predict_compact if self._imm is None else self._imm.predict_compact
            xp, Cp, c_bar = predict(self.x, self._C, self.mu, p.PI[lab], p.mask[lab], np.full(T, dt), p.q[lab],
                                    src=self._prow, out=Cbuf)
            xf = fused_mean(xp, c_bar)  # fused prediction (means)
        else:
            xp, Cp, c_bar = self.x, CompactCov(Cbuf.core[:0], Cbuf.size[:0]), self.mu
            xf = np.zeros((0, STATE_DIM))
        pred_box = xf[:, BOX_IDX]
        pred_model_box = xp[..., BOX_IDX]  # before the update, which writes into xp and Cp
        t_pred = clock()

        # -- associate (fused predictions against kept detections)
        asc = associate(pred_box, lab, kdet.boxes, kdet.label, self.cfg.association)
        rows, cols = asc.matches[:, 0], asc.matches[:, 1]
        t_assoc = clock()

        # -- update matched rows; unmatched keep the prediction and mu = c_bar
        if T:
            z = measurements(kdet.take(cols))
            update = update_compact if self._imm is None else self._imm.update_compact
            x, _, mu, ll = update(xp, Cp, c_bar, z, p.R_diag[lab[rows]], rows, p.log_floor[lab], p.mask[lab],
                                  inplace=True)
        else:
            x, mu, ll = xp, c_bar, np.zeros((0, len(MODEL_NAMES)))
        loglik = np.full((T, len(MODEL_NAMES)), np.nan)
        loglik[rows] = ll
        matched_det = np.full(T, -1, np.int64)
        matched_det[rows] = kept[cols]
        match_stage = np.zeros(T, np.int8)
        match_stage[rows] = asc.stage
        t_upd = clock()

        # -- lifecycle: step existing tracks, then births from unmatched detections
        associated = matched_det >= 0
        det_score_of_track = np.full(T, np.nan)
        det_score_of_track[rows] = kdet.score[cols]
        ev_step = self.lifecycle.step(associated, det_score_of_track)
        births = asc.unmatched_dets
        bdet = kdet.take(births)
        bx, bC, bmu = init_compact(measurements(bdet), p.P0[bdet.label], p.mu0[bdet.label])
        new_ids = np.arange(self._next_id, self._next_id + len(births), dtype=np.int64)
        self._next_id += len(births)
        ev_birth = self.lifecycle.birth(bdet.label, bdet.score)
        ids_all = np.concatenate([self.ids, new_ids])
        label_all = np.concatenate([lab, bdet.label.astype(np.int64)])
        x_all = np.concatenate([x, bx])
        Cbuf.core[T:T + len(births)] = bC.core
        Cbuf.size[T:T + len(births)] = bC.size
        mu_all = np.concatenate([mu, bmu])
        det_all = np.concatenate([matched_det, kept[births]])
        lc = self.lifecycle
        status_all = lc.status
        score_all, out_score = lc.score, lc.output_score
        out_mask, out_coasted, out_early = lc.output_rule()
        age_all, tsu_all = lc.age, lc.time_since_update
        events = _events(ids_all, ev_step, ev_birth)
        if gap is not None:
            events = gap.events(events)
        keep = lc.compress()
        dead = ~keep
        if self._imm is not None:
            self._imm.commit(keep, bx, bC, bmu, label_all)
        self.ids, self.label = ids_all[keep], label_all[keep]
        self.x, self.mu = x_all[keep], mu_all[keep]
        self._C, self._prow = Cbuf, np.flatnonzero(keep)
        t_life = clock()

        # -- posterior fused boxes of the live tracks (means only)
        xpost = fused_mean(self.x, self.mu)
        out = out_mask[keep]
        if self.cfg.output.post_nms and out.any():
            r = np.flatnonzero(out)
            ok = nms_per_class(xpost[r][:, BOX_IDX], out_score[keep][r], self.label[r], self.cfg.output.post_nms_iou)
            out = out.copy()
            out[r[~ok]] = False
        coasted, early = out_coasted[keep] & out, out_early[keep] & out
        dead_x = fused_mean(x_all[dead], mu_all[dead])
        self.last_time = frame.timestamp
        self.last_index = frame.index
        # the report's per-stage records (compared pairs over raw detection rows) count as "report"
        s1, s2 = asc.stage == 1, asc.stage == 2
        st1 = _stage(rows[s1], kept[cols[s1]], asc.cost[s1], asc.pairs_stage1, asc.costs_stage1, kept, T, N)
        st2 = _stage(rows[s2], kept[cols[s2]], asc.cost[s2], asc.pairs_stage2, asc.costs_stage2, kept, T, N)
        t_end = clock()

        report = FrameReport(
            frame=frame,
            model_names=MODEL_NAMES,
            det_score_raw=_ro(score_raw), det_score=_ro(score), det_reason=_ro(reason),
            pred_id=_ro(ids_all[:T]), pred_label=_ro(lab), pred_box=_ro(pred_box),
            pred_model_box=_ro(pred_model_box), pred_velocity=_ro(xf[:, [VX, VY]]),
            mu_prior=_ro(c_bar), model_mask=_ro(p.mask[lab]),
            stage1=st1, stage2=st2,
            matched_det=_ro(matched_det), match_stage=_ro(match_stage), loglik=_ro(loglik), mu_post=_ro(mu),
            track_id=_ro(self.ids), track_label=_ro(self.label), track_box=_ro(xpost[:, BOX_IDX]),
            track_velocity=_ro(xpost[:, [VX, VY]]), track_mu=_ro(self.mu),
            track_status=_ro(status_all[keep]), track_score=_ro(score_all[keep]), track_output=_ro(out),
            track_output_score=_ro(out_score[keep]), track_output_coasted=_ro(coasted),
            track_output_early=_ro(early), track_age=_ro(age_all[keep]),
            track_time_since_update=_ro(tsu_all[keep]), track_det=_ro(det_all[keep]),
            status_names=STATUS_NAMES,
            died_id=_ro(ids_all[dead] if gap is None else np.concatenate([gap.ids, ids_all[dead]])),
            died_label=_ro(label_all[dead] if gap is None else np.concatenate([gap.label, label_all[dead]])),
            died_box=_ro(dead_x[:, BOX_IDX] if gap is None else np.concatenate([gap.box, dead_x[:, BOX_IDX]])),
            events=events,
            timings_ms={
                "preprocess": 1e3 * (t_pre - t_start), "predict": 1e3 * (t_pred - t_pre),
                "associate": 1e3 * (t_assoc - t_pred), "update": 1e3 * (t_upd - t_assoc),
                "lifecycle": 1e3 * (t_life - t_upd), "report": 1e3 * (t_end - t_life),
                "total": 1e3 * (t_end - t_start),
            },
            thresholds=self._thresholds,
            time_gap=None if gap is None else gap.gap,
        )
        return report


@dataclass(frozen=True)
class _GapDeaths:
    """The tracks a time gap ended: ids, labels and fused boxes at the frame before the gap."""

    gap: TimeGap
    ids: np.ndarray
    label: np.ndarray
    box: np.ndarray

    def events(self, after: Events) -> Events:
        """One "died" event per ended track (the gap's reason), before the frame's own ``after``."""
        n, why = len(self.ids), self.gap.death_reason()
        if n == 0:
            return after
        return Events(_ro(np.concatenate([self.ids, after.track_id])), lambda: ("died",) * n + after.kind,
                      lambda: (why,) * n + after.reason)


def _stage(track_rows: np.ndarray, det_rows: np.ndarray, cost: np.ndarray, compared: np.ndarray,
           compared_cost: np.ndarray, kept: np.ndarray, n_tracks: int, n_raw: int) -> StageMatches:
    """Stage matches; compared pairs (track row, kept-detection column) re-indexed to raw detection rows."""
    pairs = np.empty((len(track_rows), 2), np.int64)
    pairs[:, 0], pairs[:, 1] = track_rows, det_rows
    comp = np.empty((len(compared), 2), np.int64)
    comp[:, 0] = compared[:, 0]
    comp[:, 1] = kept[compared[:, 1]]
    return StageMatches(_ro(pairs), _ro(cost), _ro(comp), _ro(compared_cost), (n_tracks, n_raw))


def _events(ids: np.ndarray, *parts: LifecycleEvents) -> Events:
    rows = np.concatenate([e.rows for e in parts]) if parts else np.zeros(0, np.intp)
    codes = np.concatenate([e.kinds for e in parts]) if parts else np.zeros(0, np.int8)
    return Events(_ro(ids[rows]), lambda: tuple(map(EVENT_NAMES.__getitem__, codes.tolist())),
                  lambda: tuple(r for e in parts for r in e.reasons))


__all__ = ["Tracker", "IMMBackend", "ClassParams", "measurements", "valid_detections", "BOX_IDX", "DEAD"]

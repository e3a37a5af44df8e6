"""The KITTI 3D-MOT protocol: sAMOTA, AMOTA, AMOTP over 40 recall points, CLEAR-MOT at the best threshold.

The protocol of Weng et al., "3D Multi-Object Tracking: A Baseline and New Evaluation Metrics"
(IROS 2020), published as the community KITTI 3D-MOT evaluator (AB3DMOT, ``scripts/KITTI/evaluate.py``),
computed here from its definitions; where that script's results differ, see the last section.

Per class (Car, Pedestrian, Cyclist), summed over the sequences:

* **What counts**: KITTI's rules (:mod:`immmot.eval.kitti_frames`): ignored ground truth (the
  neighbouring class Van / Person_sitting, ``occluded > 2``, ``truncated > 0``), DontCare regions and
  results <= 25 px high that match nothing drop out; no height filter on the ground truth.
* **Matching**, frame by frame, independently (the KITTI devkit's): a result and a labelled object
  may match when their 3D IoU >= the IoU threshold (0.25, the headline one; also 0.5 and 0.7); the
  Hungarian assignment on ``1 - IoU`` among every labelled object of the class and its neighbour
  (ignored ones included) first maximises the number of matches, then their total IoU. 3D IoU =
  the exact intersection of the rotated footprints times the overlap of the height intervals, over
  the union volume (:func:`immmot.eval.kitti_frames.iou_3d_pairs`).
* **Counts**: TP = matches to counted objects; FN = counted objects unmatched; FP = results unmatched
  and not ignorable; a match to an ignored object is neither. ``num_gt = TP + FN`` (the counted
  objects). MOTA = 1 - (FN + FP + IDS) / num_gt; MOTP = mean 3D IoU of the TPs; recall = TP /
  num_gt; precision = TP / (TP + FP).
* **Trajectory counts** (the KITTI devkit's rules, over each labelled object's appearances in frame
  order, ignored ones included, with ``t_k`` the result track matched at appearance ``k`` or none):
  a running "last id" starts as ``t_0``, becomes none at an ignored appearance and ``t_k`` at a
  counted matched one. **IDS** at a counted appearance ``k >= 1`` where ``t_k`` and ``t_(k-1)`` exist
  and ``t_k`` differs from the last id (so a switch across a missed frame is no IDS); **FRAG** at a
  counted appearance ``1 <= k <= m-2`` where ``t_k != t_(k-1)``, the last id and ``t_k`` and
  ``t_(k+1)`` exist, and at the last appearance (``m > 1``, counted) where ``t_(m-1)`` exists and
  differs from ``t_(m-2)``. **MT / ML**: objects with every appearance ignored are left out; never
  matched: ML; else ratio = ([t_0 exists] + counted matched appearances ``k >= 1``) / counted
  appearances, MT above 0.8, ML below 0.2.
* **Confidence**: each result track's mean score over its boxes of the class (the same number on all
  its boxes); a threshold ``s`` keeps the tracks whose mean is >= ``s``. The mean is computed once.
* **Recall points**: ``n = num_gt``; the TP scores of the all-boxes pass, sorted descending, reach
  recall ``(i + 1) / n`` at the ``i``-th. The points are ``r = 1/40, 2/40, ...`` up to the largest
  recall reached rounded up to the next point (at most 40; that last point, when past the largest
  recall, is scored with every track); the threshold of point ``r`` is the score of the TP whose
  recall is nearest ``r`` (the earlier on a tie).
* **sMOTA_r** = min(1, max(0, 1 - (FN_r + FP_r + IDS_r - (1 - r) n) / (r n))); **sAMOTA** = sum of
  sMOTA_r / 40, **AMOTA** = sum of MOTA_r / 40, **AMOTP** = sum of MOTP_r / 40 (MOTP_r = 0 without
  TP): recall points not reached count 0. With no ground truth of the class all three are undefined.
* **Best threshold**: the recall point's threshold with the highest MOTA (the first, i.e. highest
  threshold, on a tie); every track when there is no recall point. Its MOTA, MOTP, IDS, FRAG, FP,
  FN, recall, precision, MT, ML are reported, and those of every box (no threshold).

Where the community script's figures differ (it computes the same definitions, except):

1. **Re-averaged scores.** It writes each track's mean score onto every box of the track, and on each
   later threshold pass averages those means again and drops a track when that new average is below
   the threshold, the thresholds being the same means: the second average is often one ulp below
   the first, so many tracks are cut at their own threshold. Here the mean is computed once.
2. **Matched flags kept across passes.** A result box matched in any earlier pass stays flagged
   matched, and is then never dropped as ignorable (DontCare, height) in later passes. Here every
   pass starts afresh.
3. **Ignored matches as TPs.** Its TP count includes matches to ignored objects (a Car track on a
   Van, a truncated car), so its recall = TP / (TP + FN), precision and MOTP include them, and its
   recall points are built from their scores and from ``TP + FN`` objects, while its MOTA uses the
   counted objects only. Here they count nowhere.
4. **Few TPs.** Its recall-point search moves on to the next TP after each point, so it records at
   most one point per TP: with fewer TPs than points (a class with few objects) consecutive points
   take consecutive TPs instead of the nearest one and the points stop early (6 TPs: at most 6
   points, sAMOTA <= 6/40). From 40 TPs on the points are the same, but for rounding at the last.
5. **Best threshold.** Its search starts from MOTA 0: when no threshold reaches a positive MOTA it
   reports every box. Here the best of the recall points, whatever its sign.
6. **Classes.** It reads ``Person_sitting`` as Pedestrian's neighbour but not the ``Person`` spelling,
   and for Car also loads result rows of type Van (matchable); here both spellings, results of the
   evaluated type only. A class without ground truth gets MOTA -inf there, undefined here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from immmot.eval.kitti_frames import ClassFrames

RECALL_POINTS = 40
IOU_THRESHOLDS: tuple[float, ...] = (0.25, 0.5, 0.7)
HEADLINE_IOU = 0.25
_INFEASIBLE = 1e9


@dataclass(frozen=True)
class Clear:
    """CLEAR-MOT of one class at one score threshold (module doc)."""

    threshold: float  # -inf: every box
    num_gt: int
    tp: int
    fp: int
    fn: int
    ids: int
    frag: int
    ignored_matches: int  # results matched to ignored objects (neither TP nor FP)
    mota: float
    motp: float
    recall: float
    precision: float
    gt_tracks: int  # labelled objects with a counted appearance
    mt: int
    pt: int
    ml: int

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RecallPoint:
    recall: float  # the nominal recall r = k / 40
    threshold: float
    mota: float
    smota: float
    motp: float
    achieved_recall: float  # TP / num_gt at that threshold


@dataclass(frozen=True)
class Protocol:
    """The 3D-MOT protocol of one class at one IoU threshold."""

    cls: str
    iou_threshold: float
    similarity: str  # "3d" (3D IoU) or "2d" (image-box IoU, KITTI's 2D MOT criterion)
    samota: float
    amota: float
    amotp: float
    points: tuple[RecallPoint, ...]
    best: Clear
    all_boxes: Clear

    def as_dict(self) -> dict:
        return {"class": self.cls, "iou_threshold": self.iou_threshold, "similarity": self.similarity,
                "sAMOTA": self.samota, "AMOTA": self.amota, "AMOTP": self.amotp, "recall_points": len(self.points),
                "best": self.best.as_dict(), "all_boxes": self.all_boxes.as_dict(),
                "points": [asdict(p) for p in self.points]}


def match(sim: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the devkit's assignment on ``sim`` (G, T): pairs with ``sim >= threshold``,
    the most pairs, then the least total ``1 - sim``."""
    feas = sim >= threshold
    if not feas.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows, cols = np.flatnonzero(feas.any(axis=1)), np.flatnonzero(feas.any(axis=0))
    sub, f = sim[rows][:, cols], feas[rows][:, cols]
    a, b = linear_sum_assignment(np.where(f, 1.0 - sub, _INFEASIBLE))
    ok = f[a, b]
    return rows[a[ok]], cols[b[ok]]


@dataclass(frozen=True)
class _FrameOutcome:
    tp: int
    fp: int
    fn: int
    ignored_matches: int
    iou_sum: float
    tp_scores: np.ndarray
    matched_track: np.ndarray  # (G_f,) the result track id matched to each labelled object, -1 none
    matched_cols: np.ndarray  # the frame's result rows (positions in its row list) in a match


class Scorer:
    """Passes over the frames of one class (several sequences) at any score threshold. The pass with every
    result kept is computed once; a later pass recomputes only the frames where its threshold drops a
    result (a frame's outcome cached by the results it keeps)."""

    def __init__(self, frames: list[ClassFrames], iou_threshold: float, similarity: str = "3d") -> None:
        self.frames, self.iou_threshold, self.kind = frames, float(iou_threshold), similarity
        self._sims = [cf.similarity(similarity) for cf in frames]
        self._cache: dict = {}
        self._order = [np.lexsort((cf.gt_frame, cf.gt_id)) for cf in frames]
        # per sequence: every frame's outcome with all results kept, their sums, the lowest score per frame
        self._full: list[list[_FrameOutcome | None]] = []
        self._full_sums: list[np.ndarray] = []
        self._full_matched: list[np.ndarray] = []
        self._lowest: list[np.ndarray] = []
        for si, cf in enumerate(frames):
            outs: list[_FrameOutcome | None] = []
            matched = np.full(len(cf.gt_id), -1, np.int64)
            lowest = np.full(cf.n_frames, np.inf)
            for f in range(cf.n_frames):
                g, r = cf.gt_rows[f], cf.res_rows[f]
                if not len(g) and not len(r):
                    outs.append(None)
                    continue
                o = self._frame(cf, self._sims[si][f], g, r, np.ones(len(r), bool), None)
                outs.append(o)
                matched[g] = o.matched_track
                if len(r):
                    lowest[f] = cf.res_score[r].min()
            self._full.append(outs)
            self._full_sums.append(_sums([o for o in outs if o is not None]))
            self._full_matched.append(matched)
            self._lowest.append(lowest)

    def run(self, threshold: float = -np.inf) -> tuple[Clear, np.ndarray]:
        """CLEAR-MOT keeping the tracks with mean score >= ``threshold``, and the TPs' scores."""
        sums = np.zeros(5)  # tp, fp, fn, ignored matches, IoU sum
        scores: list[np.ndarray] = []
        traj = np.zeros(6, np.int64)  # ids, frag, mt, pt, ml, objects
        for si, cf in enumerate(self.frames):
            matched = self._full_matched[si].copy()
            changed = np.flatnonzero(self._lowest[si] < threshold)
            new, old = [], []
            for f in changed.tolist():
                g, r = cf.gt_rows[f], cf.res_rows[f]
                k = cf.res_score[r] >= threshold
                key = (si, f, k.tobytes())
                out = self._cache.get(key)
                if out is None:
                    out = self._cache[key] = self._frame(cf, self._sims[si][f], g, r, k, self._full[si][f])
                new.append(out)
                old.append(self._full[si][f])
                matched[g] = out.matched_track
            sums += self._full_sums[si] - _sums(old) + _sums(new)
            unchanged = [o for f, o in enumerate(self._full[si]) if o is not None and not self._lowest[si][f] < threshold]
            scores += [o.tp_scores for o in unchanged + new if len(o.tp_scores)]
            order = self._order[si]
            traj += trajectory_counts(cf.gt_id[order], matched[order], cf.gt_ignored[order])
        tp, fp, fn, ign_m = (int(round(v)) for v in sums[:4])
        iou_sum = float(sums[4])
        ids, frag, mt, pt, ml, tracks = (int(v) for v in traj)
        n = tp + fn
        clear = Clear(
            threshold=float(threshold), num_gt=n, tp=tp, fp=fp, fn=fn, ids=ids, frag=frag, ignored_matches=ign_m,
            mota=1.0 - (fn + fp + ids) / n if n else float("nan"), motp=iou_sum / tp if tp else float("nan"),
            recall=tp / n if n else float("nan"), precision=tp / (tp + fp) if tp + fp else float("nan"),
            gt_tracks=tracks, mt=mt, pt=pt, ml=ml)
        return clear, (np.concatenate(scores) if scores else np.zeros(0))

    def _frame(self, cf: ClassFrames, sim: np.ndarray, g: np.ndarray, r: np.ndarray, k: np.ndarray,
               full: _FrameOutcome | None) -> _FrameOutcome:
        if full is not None and k[full.matched_cols].all():
            # only unmatched results were dropped: the optimal assignment stays optimal without them
            unmatched = k.copy()
            unmatched[full.matched_cols] = False
            return _FrameOutcome(tp=full.tp, fp=int((unmatched & ~cf.res_ignorable[r]).sum()), fn=full.fn,
                                 ignored_matches=full.ignored_matches, iou_sum=full.iou_sum, tp_scores=full.tp_scores,
                                 matched_track=full.matched_track, matched_cols=full.matched_cols)
        cols = np.flatnonzero(k)
        kept = r[cols]
        s = sim[:, cols]
        pg, pc = match(s, self.iou_threshold)
        ign = cf.gt_ignored[g]
        counted = ~ign[pg]
        matched_track = np.full(len(g), -1, np.int64)
        matched_track[pg] = cf.res_id[kept[pc]]
        unmatched = np.ones(len(kept), bool)
        unmatched[pc] = False
        tp = int(counted.sum())
        return _FrameOutcome(
            tp=tp, fp=int((unmatched & ~cf.res_ignorable[kept]).sum()), fn=int((~ign).sum()) - tp,
            ignored_matches=int((~counted).sum()), iou_sum=float(s[pg[counted], pc[counted]].sum()),
            tp_scores=cf.res_score[kept[pc[counted]]], matched_track=matched_track, matched_cols=cols[pc])


def _sums(outs: list[_FrameOutcome]) -> np.ndarray:
    """tp, fp, fn, ignored matches and IoU sum over frame outcomes."""
    if not outs:
        return np.zeros(5)
    return np.array([[o.tp, o.fp, o.fn, o.ignored_matches, o.iou_sum] for o in outs], dtype=np.float64).sum(axis=0)


def trajectory_counts(gt_id: np.ndarray, track: np.ndarray, ignored: np.ndarray) -> tuple[int, int, int, int, int, int]:
    """IDS, FRAG, MT, PT, ML and the number of objects scored, by the devkit's trajectory rules (module doc),
    from the appearances sorted by object then frame: the object's id, the matched track (-1 none), ignored."""
    n = len(gt_id)
    if n == 0:
        return 0, 0, 0, 0, 0, 0
    start = np.ones(n, bool)
    start[1:] = gt_id[1:] != gt_id[:-1]
    end = np.ones(n, bool)
    end[:-1] = start[1:]
    has = track >= 0
    event = start | ignored | has  # where the running last id changes (or starts)
    value = np.where(ignored & ~start, -1, track)
    last_event = np.maximum.accumulate(np.where(event, np.arange(n), 0))
    last_id = np.full(n, -1, np.int64)  # the running last id *before* each appearance
    last_id[1:] = value[last_event[:-1]]
    prev = np.full(n, -1, np.int64)
    prev[1:] = track[:-1]
    nxt = np.full(n, -1, np.int64)
    nxt[:-1] = track[1:]
    inner = ~start & ~ignored
    ids = inner & has & (prev >= 0) & (last_id >= 0) & (track != last_id)
    frag = inner & ~end & (prev != track) & (last_id >= 0) & has & (nxt >= 0)
    frag |= inner & end & (prev != track) & has
    obj = np.cumsum(start) - 1
    n_obj = int(obj[-1]) + 1
    appearances = np.bincount(obj, minlength=n_obj)
    n_ignored = np.bincount(obj, weights=ignored, minlength=n_obj)
    any_match = np.bincount(obj, weights=has, minlength=n_obj) > 0
    tracked = np.bincount(obj, weights=(start & has) | (inner & has), minlength=n_obj)
    scored = n_ignored < appearances
    ratio = tracked / np.maximum(appearances - n_ignored, 1)
    mt = scored & any_match & (ratio > 0.8)
    ml = scored & (~any_match | (ratio < 0.2))
    pt = scored & ~mt & ~ml
    return int(ids.sum()), int(frag.sum()), int(mt.sum()), int(pt.sum()), int(ml.sum()), int(scored.sum())


def recall_thresholds(tp_scores: np.ndarray, num_gt: int, points: int = RECALL_POINTS) -> list[tuple[float, float]]:
    """``(r, threshold)`` of the recall points (module doc) from the all-boxes pass's TP scores."""
    if num_gt <= 0 or len(tp_scores) == 0:
        return []
    s = np.sort(np.asarray(tp_scores, dtype=np.float64))[::-1]
    reach = np.arange(1, len(s) + 1) / num_gt
    last = min(points, int(np.ceil(points * len(s) / num_gt - 1e-9)))
    out = []
    for k in range(1, last + 1):
        r = k / points
        out.append((r, float(s[int(np.argmin(np.abs(reach - r)))])))
    return out


def smota(c: Clear, r: float) -> float:
    """Scaled MOTA at nominal recall ``r``: min(1, max(0, 1 - (FN + FP + IDS - (1 - r) n) / (r n)))."""
    n = c.num_gt
    return float(min(1.0, max(0.0, 1.0 - (c.fn + c.fp + c.ids - (1.0 - r) * n) / (r * n))))


def evaluate_class(frames: list[ClassFrames], iou_threshold: float = HEADLINE_IOU, similarity: str = "3d",
                   points: int = RECALL_POINTS) -> Protocol:
    """The protocol for one class over the sequences of ``frames`` (module doc)."""
    cls = frames[0].cls if frames else ""
    scorer = Scorer(frames, iou_threshold, similarity)
    every, tp_scores = scorer.run()
    done: dict[float, Clear] = {}
    pts = []
    for r, thr in recall_thresholds(tp_scores, every.num_gt, points):
        c = done.get(thr) or done.setdefault(thr, scorer.run(thr)[0])
        pts.append(RecallPoint(recall=r, threshold=thr, mota=c.mota, smota=smota(c, r),
                               motp=c.motp if c.tp else 0.0, achieved_recall=c.recall))
    if every.num_gt == 0:
        samota = amota = amotp = float("nan")
    else:
        samota = sum(p.smota for p in pts) / points
        amota = sum(p.mota for p in pts) / points
        amotp = sum(p.motp for p in pts) / points
    best = every
    if pts:
        i = int(np.argmax([p.mota for p in pts]))
        best = done[pts[i].threshold]
    return Protocol(cls=cls, iou_threshold=float(iou_threshold), similarity=similarity, samota=samota, amota=amota,
                    amotp=amotp, points=tuple(pts), best=best, all_boxes=every)


__all__ = ["Clear", "Protocol", "RecallPoint", "Scorer", "evaluate_class", "match", "recall_thresholds", "smota",
           "trajectory_counts", "IOU_THRESHOLDS", "HEADLINE_IOU", "RECALL_POINTS"]

"""KITTI tracking evaluation, the part both metric families share: what counts, frame by frame.

KITTI's rules, as the KITTI tracking devkit (``evaluate_tracking.py``) applies them and as both
the community 3D-MOT evaluator (AB3DMOT's ``scripts/KITTI/evaluate.py``) and trackeval's
``Kitti2DBox`` dataset copy them, for one evaluated class ``c`` of Car, Pedestrian, Cyclist:

* **Results**: the result rows of type ``c`` (a results file may hold every class).
* **Ground truth**: the label rows of type ``c`` and of its *neighbouring* class (:data:`NEIGHBOURS`:
  ``Van`` for Car; ``Person_sitting`` for Pedestrian, also spelled ``Person`` in the tracking labels;
  none for Cyclist). A labelled object is **ignored** when it is of the neighbouring class, or
  ``occluded > 2`` (:data:`MAX_OCCLUSION`; levels 0 visible, 1 partly, 2 largely occluded, 3
  unknown), or ``truncated > 0`` (:data:`MAX_TRUNCATION`; the tracking labels' levels 0, 1, 2).
  An ignored object takes part in the matching, but a result matched to it is neither a TP nor
  an FP, and missing it is no FN. There is no height filter on the ground truth.
* **DontCare regions**: the image boxes of the ``DontCare`` rows.
* **Ignorable results**: a result box that is matched to nothing in its frame is dropped (neither
  FP nor anything else) when its image box is at most 25 px high (:data:`MIN_HEIGHT`, ``y2 - y1 <=
  25``) or more than half of its own image area lies inside one DontCare region
  (:data:`DONTCARE_OVERLAP`: intersection / own area > 0.5).

The matching itself (which similarity, which threshold, which assignment) belongs to each
family: :mod:`immmot.eval.kitti_3dmot` (3D IoU, the devkit's Hungarian) and
:mod:`immmot.eval.kitti_hota` (2D IoU, trackeval). :func:`prepare` groups one sequence's rows of
one class by frame and computes what does not depend on the matching: the ignore flags, each
track's mean score (the confidence the 3D-MOT protocol thresholds) and the similarity matrices.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from immmot.data.kitti.txt import KittiObjects
from immmot.geometry.overlap import bev_intersection_area

EVAL_CLASSES: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
"""The classes KITTI's tracking evaluation scores."""
NEIGHBOURS: dict[str, tuple[str, ...]] = {"Car": ("Van",), "Pedestrian": ("Person_sitting", "Person"), "Cyclist": ()}
"""The neighbouring (ignored) label type of each evaluated class."""
MAX_OCCLUSION = 2
MAX_TRUNCATION = 0
MIN_HEIGHT = 25.0
DONTCARE_OVERLAP = 0.5


def iou_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, B) IoU of image boxes ``x1, y1, x2, y2`` (areas ``(x2 - x1) (y2 - y1)``, KITTI's; 0 when empty)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    inter = _intersection_2d(a, b)
    union = _area(a)[:, None] + _area(b)[None, :] - inter
    ok = (union > 0) & (inter > 0)
    return np.where(ok, inter / np.where(ok, union, 1.0), 0.0)


def overlap_of_a(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, B) share of each box ``a`` inside each box ``b``: intersection / area of ``a`` (0 for empty ``a``)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    inter = _intersection_2d(a, b)
    area = _area(a)[:, None]
    return np.where(area > 0, inter / np.where(area > 0, area, 1.0), 0.0)


def _area(a: np.ndarray) -> np.ndarray:
    return (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])


def _intersection_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    h = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    return np.where((w > 0) & (h > 0), w * h, 0.0)


def iou_3d_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3D IoU of aligned pairs of Z-up boxes ``(x, y, z, w, l, h, yaw)`` (P,): the exact intersection of
    the rotated footprints times the overlap of the height intervals, over the union volume."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    if len(a) == 0:
        return np.zeros(0)
    inter = bev_intersection_area(a, b)
    top = np.minimum(a[:, 2] + 0.5 * a[:, 5], b[:, 2] + 0.5 * b[:, 5])
    bottom = np.maximum(a[:, 2] - 0.5 * a[:, 5], b[:, 2] - 0.5 * b[:, 5])
    inter3 = inter * np.maximum(top - bottom, 0.0)
    union = a[:, 3] * a[:, 4] * a[:, 5] + b[:, 3] * b[:, 4] * b[:, 5] - inter3
    return np.clip(np.where(union > 0, inter3 / np.where(union > 0, union, 1.0), 0.0), 0.0, 1.0)


def iou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, B) 3D IoU of Z-up boxes (:func:`iou_3d_pairs` on every pair)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    ia, ib = np.repeat(np.arange(len(a)), len(b)), np.tile(np.arange(len(b)), len(a))
    return iou_3d_pairs(a[ia], b[ib]).reshape(len(a), len(b))


def rows_by_frame(frame: np.ndarray, n: int) -> list[np.ndarray]:
    """For each frame ``0 .. n-1`` the row indices with that frame, in row order."""
    order = np.argsort(frame, kind="stable")
    bounds = np.searchsorted(frame[order], np.arange(n + 1))
    return [order[bounds[i]:bounds[i + 1]] for i in range(n)]


@dataclass(frozen=True)
class ClassFrames:
    """One sequence, one evaluated class: the ground truth and the results that take part, by frame.

    ``gt_*`` are over the labelled objects of the class and its neighbour (ignored ones included),
    ``res_*`` over the result boxes of the class; ``gt_rows[f]`` / ``res_rows[f]`` index them by frame."""

    seq: str
    cls: str
    n_frames: int
    gt_frame: np.ndarray  # (G,)
    gt_id: np.ndarray  # (G,) label track ids
    gt_ignored: np.ndarray  # (G,) bool: neighbouring class, occluded or truncated (module doc)
    gt_box2d: np.ndarray  # (G, 4)
    gt_box3d: np.ndarray  # (G, 7) Z-up
    res_frame: np.ndarray  # (R,)
    res_id: np.ndarray  # (R,) result track ids
    res_score: np.ndarray  # (R,) the mean score of each box's track (over its boxes of this class)
    res_ignorable: np.ndarray  # (R,) bool: dropped when unmatched (<= 25 px high, or inside a DontCare region)
    res_box2d: np.ndarray  # (R, 4)
    res_box3d: np.ndarray  # (R, 7)
    gt_rows: list[np.ndarray]
    res_rows: list[np.ndarray]
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def similarity(self, kind: str) -> list[np.ndarray]:
        """Per frame the (G_f, R_f) IoU between its ground truth and its results: ``kind`` "3d" (3D IoU
        of the boxes) or "2d" (IoU of the image boxes). Computed once per kind."""
        if kind not in self._cache:
            if kind not in ("2d", "3d"):
                raise ValueError(f"similarity kind must be '2d' or '3d', got {kind!r}")
            self._cache[kind] = self._similarity(kind)
        return self._cache[kind]

    def _similarity(self, kind: str) -> list[np.ndarray]:
        if kind == "2d":
            return [iou_2d(self.gt_box2d[g], self.res_box2d[r]) for g, r in zip(self.gt_rows, self.res_rows)]
        shapes = [(len(g), len(r)) for g, r in zip(self.gt_rows, self.res_rows)]
        ia = np.concatenate([np.repeat(g, len(r)) for g, r in zip(self.gt_rows, self.res_rows)] + [np.zeros(0, int)])
        ib = np.concatenate([np.tile(r, len(g)) for g, r in zip(self.gt_rows, self.res_rows)] + [np.zeros(0, int)])
        flat = iou_3d_pairs(self.gt_box3d[ia.astype(np.int64)], self.res_box3d[ib.astype(np.int64)])
        out, at = [], 0
        for g, r in shapes:
            out.append(flat[at:at + g * r].reshape(g, r))
            at += g * r
        return out


def track_mean_scores(track_id: np.ndarray, score: np.ndarray) -> np.ndarray:
    """Each row's track's mean score (over the rows given), computed once per track."""
    if len(track_id) == 0:
        return np.zeros(0)
    ids, inv = np.unique(track_id, return_inverse=True)
    return (np.bincount(inv, weights=score) / np.bincount(inv))[inv]


def prepare(results: KittiObjects, labels: KittiObjects, cls: str, seq: str = "", n_frames: int | None = None
            ) -> ClassFrames:
    """The rows of ``cls`` (and its neighbour and the DontCare regions) of one sequence, by frame (module doc)."""
    if cls not in NEIGHBOURS:
        raise ValueError(f"unknown KITTI evaluation class {cls!r}; expected one of {', '.join(EVAL_CLASSES)}")
    res = results.take(results.type == cls)
    neighbour = np.isin(labels.type, NEIGHBOURS[cls])
    lab = labels.take(((labels.type == cls) | neighbour) & (labels.track_id >= 0))
    nb = neighbour[((labels.type == cls) | neighbour) & (labels.track_id >= 0)]
    dc = labels.take(labels.type == "DontCare")
    last = max(int(res.frame.max(initial=-1)), int(labels.frame.max(initial=-1))) + 1
    n = max(last, n_frames or 0)
    gt_rows, res_rows, dc_rows = rows_by_frame(lab.frame, n), rows_by_frame(res.frame, n), rows_by_frame(dc.frame, n)
    ignorable = (res.bbox2d[:, 3] - res.bbox2d[:, 1]) <= MIN_HEIGHT
    for f in range(n):
        r, d = res_rows[f], dc_rows[f]
        if len(r) and len(d):
            inside = (overlap_of_a(res.bbox2d[r], dc.bbox2d[d]) > DONTCARE_OVERLAP).any(axis=1)
            ignorable[r] |= inside
    return ClassFrames(
        seq=seq, cls=cls, n_frames=n, gt_frame=lab.frame.copy(), gt_id=lab.track_id.copy(),
        gt_ignored=nb | (lab.occluded > MAX_OCCLUSION) | (lab.truncated > MAX_TRUNCATION),
        gt_box2d=lab.bbox2d, gt_box3d=lab.boxes_zup() if len(lab) else np.zeros((0, 7)),
        res_frame=res.frame.copy(), res_id=res.track_id.copy(), res_score=track_mean_scores(res.track_id, res.score), res_ignorable=ignorable,
        res_box2d=res.bbox2d, res_box3d=res.boxes_zup() if len(res) else np.zeros((0, 7)),
        gt_rows=gt_rows, res_rows=res_rows,
    )

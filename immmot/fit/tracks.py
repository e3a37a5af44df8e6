"""What a fit learns from: ground-truth trajectories and detection residuals, read from labelled frames.

Any source whose frames carry ground truth (``Frame.gt``: a nuScenes dataroot, synthetic or real, a
labelled KITTI sequence, an Argoverse 2 log) gives both, in one pass over its frames:

* :class:`Tracks`: every annotated object's states on its scene's frame axis, ``z`` in measurement
  order ``[x, y, z, w, l, h, vx, vy, yaw]`` (the annotations' velocity), ``alive`` where it is
  annotated; a gap (a frame without the object) starts a new track, as it would in the tracker;
* :class:`Residuals`: per class, detection minus ground truth of the detections matched to the
  annotations of their frame and class by centre distance (Hungarian assignment, at most
  ``max_distance`` m in the ground plane: the devkit's 2 m matching), the detections the tracker
  would use (score above the class's score filter), and their distance from the ego.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np
from scipy.optimize import linear_sum_assignment

from immmot.classes import TRACKING_CLASSES
from immmot.errors import InputError
from immmot.filter.motion import wrap
from immmot.frames import Frame

MATCH_DISTANCE_M = 2.0
"""Centre distance (m, ground plane) within which a detection is matched to an annotation."""


@dataclass(frozen=True)
class Tracks:
    """Ground-truth trajectories (N rows, S steps): ``t (N, S)`` s, ``z (N, S, 9)``, ``alive (N, S)``,
    ``label (N,)``; per scene its objects' rows, padded to the longest scene."""

    t: np.ndarray
    z: np.ndarray
    alive: np.ndarray
    label: np.ndarray
    scenes: int

    def of_class(self, label: int, max_rows: int | None = None) -> Tracks:
        """The rows of one class (the first ``max_rows`` of them, when given)."""
        rows = np.flatnonzero(self.label == label)[:max_rows]
        return Tracks(self.t[rows], self.z[rows], self.alive[rows], self.label[rows], self.scenes)

    @property
    def steps(self) -> int:
        """Predicted steps: annotated frames that follow an annotated frame of the same object."""
        return int(np.count_nonzero(self.alive[:, 1:] & self.alive[:, :-1]))


@dataclass(frozen=True)
class Residuals:
    """Detection minus matched annotation, per class: ``r (K, 9)`` in measurement order (yaw wrapped,
    heading flips by pi folded), ``range_m (K,)`` the annotation's distance from the ego, and how many
    annotations and kept detections the class had in all."""

    r: dict[int, np.ndarray]
    range_m: dict[int, np.ndarray]
    annotations: dict[int, int]
    detections: dict[int, int]


def _measurement_order(boxes: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    return np.concatenate([boxes[:, :6], velocity, boxes[:, 6:7]], axis=1)


def read_frames(frames: Iterable[Frame], score_thresholds: np.ndarray, *,
                max_distance: float = MATCH_DISTANCE_M) -> tuple[Tracks, Residuals]:
    """One pass over labelled frames: the ground-truth trajectories and the matched detection residuals.

    ``score_thresholds (C,)``: a detection is used when its score is above its class's (the tracker's
    score filter). A frame without ground truth (``Frame.gt`` None) has nothing annotated; a source without any is
    an :class:`InputError`."""
    C = len(TRACKING_CLASSES)
    res: dict[int, list[np.ndarray]] = {c: [] for c in range(C)}
    rng: dict[int, list[np.ndarray]] = {c: [] for c in range(C)}
    n_ann = dict.fromkeys(range(C), 0)
    n_det = dict.fromkeys(range(C), 0)
    scenes: list[dict] = []  # per scene: instance -> (label, {step: (t, z)})
    cur, scene, step = None, None, -1
    labelled = 0
    for f in frames:
        if f.scene != scene:
            scene, step, cur = f.scene, -1, {}
            scenes.append(cur)
        step += 1
        if f.gt is None:  # nothing annotated in this frame (a KITTI frame without label lines): tracks break here
            continue
        labelled += 1
        g = f.gt
        zg = _measurement_order(np.asarray(g.boxes, float), np.asarray(g.velocity, float))
        for i, inst in enumerate(g.instance):
            lab, states = cur.setdefault(inst, (int(g.label[i]), {}))
            states[step] = (f.timestamp, zg[i])
        d = f.detections
        ego = np.asarray(f.ego_pose, float)[:2, 3]
        keep = d.score > np.asarray(score_thresholds)[d.label]
        zd = _measurement_order(np.asarray(d.boxes, float)[keep], np.asarray(d.velocity, float)[keep])
        ld = np.asarray(d.label)[keep]
        for c in range(C):
            gi, di = np.flatnonzero(g.label == c), np.flatnonzero(ld == c)
            n_ann[c] += len(gi)
            n_det[c] += len(di)
            if not len(gi) or not len(di):
                continue
            dist = np.hypot(zd[di, None, 0] - zg[None, gi, 0], zd[di, None, 1] - zg[None, gi, 1])
            rows, cols = linear_sum_assignment(np.where(dist <= max_distance, dist, 1e6))
            ok = dist[rows, cols] <= max_distance
            a, b = di[rows[ok]], gi[cols[ok]]
            r = zd[a] - zg[b]
            yaw = wrap(r[:, 8])
            r[:, 8] = np.where(np.abs(yaw) > 0.5 * np.pi, wrap(yaw + np.pi), yaw)  # a flipped heading is aligned
            res[c].append(r)
            rng[c].append(np.hypot(zg[b, 0] - ego[0], zg[b, 1] - ego[1]))
    if not labelled:
        raise InputError("no frame of the source has ground truth to fit on (labels, annotations)")
    tracks = _stack(scenes)
    cat = {c: np.concatenate(v) if v else np.zeros((0, 9)) for c, v in res.items()}
    cat_r = {c: np.concatenate(v) if v else np.zeros(0) for c, v in rng.items()}
    return tracks, Residuals(cat, cat_r, n_ann, n_det)


def _stack(scenes: list[dict]) -> Tracks:
    rows = [(lab, states) for sc in scenes for lab, states in sc.values()]
    S = max((max(st) + 1 for _, st in rows), default=0)
    N = len(rows)
    t = np.full((N, S), np.nan)
    z = np.full((N, S, 9), np.nan)
    alive = np.zeros((N, S), dtype=bool)
    label = np.zeros(N, np.int64)
    for n, (lab, states) in enumerate(rows):
        label[n] = lab
        steps = np.fromiter(states, np.int64, len(states))
        t[n, steps] = [states[s][0] for s in steps]
        z[n, steps] = np.stack([states[s][1] for s in steps])
        alive[n, steps] = True
    return Tracks(t, z, alive, label, len(scenes))

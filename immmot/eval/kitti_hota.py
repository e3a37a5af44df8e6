"""HOTA, CLEAR and Identity on KITTI's 2D image boxes, computed by trackeval's metric classes.

KITTI's official tracking metrics since 2021 are trackeval's (Luiten et al., "HOTA: A Higher Order
Metric for Evaluating Multi-Object Tracking", IJCV 2020): HOTA with DetA / AssA / LocA (and DetRe,
DetPr, AssRe, AssPr), averaged over the localisation thresholds alpha = 0.05 .. 0.95; CLEAR
(MOTA, MOTP, IDSW, Frag, MT, ML) and Identity (IDF1, IDR, IDP) at IoU 0.5. All on the image
boxes ``x1 y1 x2 y2`` of the results and labels, every result box as written (no score threshold).

The data each metric class reads (ids, per-frame similarity) is prepared here the way trackeval's
``Kitti2DBox`` dataset prepares it, per sequence and class (its ``get_preprocessed_seq_data``):

1. the labelled objects of the class and of its neighbouring class, and the result boxes of the class;
2. a Hungarian matching of results to *all* those objects, maximising the total IoU among pairs with
   IoU >= 0.5; results matched to an ignored object (the neighbouring class, ``occluded > 2``,
   ``truncated > 0``) are removed;
3. unmatched results <= 25 px high or more than half inside a DontCare region are removed;
4. the ignored objects are removed; ids are renumbered 0.. per sequence.

(The rules of :mod:`immmot.eval.kitti_frames`.) The similarity is the IoU of the image boxes.
Sequences are combined by the metrics' own ``combine_sequences``. Differences from running
trackeval's ``Kitti2DBox`` itself: it evaluates Car and Pedestrian only (Cyclist is scored here by
the same rules, with no neighbouring class), and it knows the sitting-person label only as
``Person`` (a ``Person_sitting`` row is dropped, so a result on it counts as a false positive);
here both spellings are the Pedestrian's neighbour. ``tests/test_kitti_eval.py`` checks the
figures equal those of trackeval's ``Kitti2DBox`` and ``Evaluator`` on a folder layout.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from immmot.eval.kitti_frames import ClassFrames

MATCH_IOU = 0.5
"""IoU threshold of KITTI's 2D matching (the preprocessing, CLEAR and Identity)."""
_EPS = np.finfo("float").eps

HOTA_FIELDS: tuple[str, ...] = ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr")
CLEAR_FIELDS: tuple[str, ...] = ("MOTA", "MOTP", "MODA", "IDSW", "Frag", "MT", "PT", "ML", "CLR_TP", "CLR_FN",
                                 "CLR_FP", "CLR_Re", "CLR_Pr", "sMOTA")
IDENTITY_FIELDS: tuple[str, ...] = ("IDF1", "IDR", "IDP", "IDTP", "IDFN", "IDFP")


def preprocess(cf: ClassFrames) -> dict:
    """trackeval's per-sequence data dict (module doc, steps 1-4) for one sequence and class."""
    sims = cf.similarity("2d")
    gt_ids, trk_ids, sim_out = [], [], []
    for f in range(cf.n_frames):
        g, r = cf.gt_rows[f], cf.res_rows[f]
        sim = sims[f]
        ignored = cf.gt_ignored[g]
        remove = np.zeros(len(r), bool)
        unmatched = np.ones(len(r), bool)
        if len(g) and len(r):
            score = np.where(sim < MATCH_IOU - _EPS, 0.0, sim)
            rows, cols = linear_sum_assignment(-score)
            ok = score[rows, cols] > _EPS
            rows, cols = rows[ok], cols[ok]
            remove[cols[ignored[rows]]] = True
            unmatched[cols] = False
        remove |= unmatched & cf.res_ignorable[r]
        keep_g, keep_r = ~ignored, ~remove
        gt_ids.append(cf.gt_id[g][keep_g])
        trk_ids.append(cf.res_id[r][keep_r])
        sim_out.append(sim[np.ix_(keep_g, keep_r)])
    data = {"gt_ids": _renumber(gt_ids), "tracker_ids": _renumber(trk_ids), "similarity_scores": sim_out,
            "num_timesteps": cf.n_frames, "seq": cf.seq}
    data["num_gt_dets"] = int(sum(len(x) for x in gt_ids))
    data["num_tracker_dets"] = int(sum(len(x) for x in trk_ids))
    data["num_gt_ids"] = len(np.unique(np.concatenate(gt_ids))) if gt_ids else 0
    data["num_tracker_ids"] = len(np.unique(np.concatenate(trk_ids))) if trk_ids else 0
    return data


def _renumber(ids: list[np.ndarray]) -> list[np.ndarray]:
    """Ids renumbered 0 .. K-1 over the whole sequence (trackeval needs contiguous ids)."""
    if not ids:
        return ids
    allv = np.concatenate(ids)
    uniq = np.unique(allv)
    return [np.searchsorted(uniq, x).astype(int) for x in ids]


def _metrics():
    from trackeval.metrics import CLEAR, HOTA, Identity

    quiet = {"THRESHOLD": MATCH_IOU, "PRINT_CONFIG": False}
    return HOTA(), CLEAR(dict(quiet)), Identity(dict(quiet))


def evaluate_class(frames: list[ClassFrames]) -> dict:
    """HOTA / CLEAR / Identity of one class over the sequences of ``frames`` (one entry per sequence)."""
    hota, clear, ident = _metrics()
    per_seq = {m: {} for m in ("HOTA", "CLEAR", "Identity")}
    n_gt = n_trk = 0
    for cf in frames:
        data = preprocess(cf)
        n_gt += data["num_gt_dets"]
        n_trk += data["num_tracker_dets"]
        key = cf.seq or str(len(per_seq["HOTA"]))
        per_seq["HOTA"][key] = hota.eval_sequence(data)
        per_seq["CLEAR"][key] = clear.eval_sequence(data)
        per_seq["Identity"][key] = ident.eval_sequence(data)
    h = hota.combine_sequences(per_seq["HOTA"])
    c = clear.combine_sequences(per_seq["CLEAR"])
    i = ident.combine_sequences(per_seq["Identity"])
    out: dict = {f: float(np.mean(h[f])) for f in HOTA_FIELDS}
    out["HOTA(0)"], out["LocA(0)"] = float(h["HOTA(0)"]), float(h["LocA(0)"])
    out.update({f: _plain(f, c[f]) for f in CLEAR_FIELDS})
    out.update({f: _plain(f, i[f]) for f in IDENTITY_FIELDS})
    out["gt_dets"], out["tracker_dets"] = n_gt, n_trk
    return out


_INTEGER_FIELDS = frozenset({"IDSW", "Frag", "MT", "PT", "ML", "CLR_TP", "CLR_FN", "CLR_FP", "IDTP", "IDFN", "IDFP"})


def _plain(field: str, v) -> float | int:
    v = np.asarray(v).item()
    return int(round(v)) if field in _INTEGER_FIELDS else float(v)


__all__ = ["preprocess", "evaluate_class", "MATCH_IOU", "HOTA_FIELDS", "CLEAR_FIELDS", "IDENTITY_FIELDS"]

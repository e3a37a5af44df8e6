"""KITTI tracking evaluation: a results folder against a labels folder, both metric families, one file.

``immmot eval --kitti RESULTS --labels LABELS`` and ``immmot track --kitti-... --eval`` both come
here. Per class (Car, Pedestrian, Cyclist), summed over the sequences:

* the **3D-MOT protocol** (:mod:`immmot.eval.kitti_3dmot`): 3D IoU at 0.25 (the headline), 0.5
  and 0.7; sAMOTA, AMOTA, AMOTP over 40 recall points of the per-track mean score; MOTA, MOTP,
  IDS, FRAG, FP, FN, recall, precision at the best of those thresholds;
* **HOTA** with DetA / AssA / LocA (DetRe, DetPr, AssRe, AssPr), **CLEAR** (MOTA, MOTP, IDSW, Frag,
  MT, ML) and **Identity** (IDF1, IDR, IDP) on the 2D image boxes, every box, by trackeval's metric
  classes (:mod:`immmot.eval.kitti_hota`).

Both apply KITTI's class and ignore rules (:mod:`immmot.eval.kitti_frames`). Inputs are KITTI
tracking files (:func:`immmot.data.kitti.txt.read_kitti_tracking`): results with 18 fields, labels
with 17; a track id twice in one frame is an error naming the file and both lines. The sequences are
those given, or every ``<seq>.txt`` of the results folder; each must have a labels file. Frames run
from 0 to the last frame of either file.

Output: :data:`METRICS_FILE`, JSON, written atomically; undefined values (no ground truth of a
class) are ``null``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from immmot.data.kitti.txt import KittiObjects, read_kitti_tracking
from immmot.errors import InputError
from immmot.eval import kitti_3dmot, kitti_hota
from immmot.eval.kitti_3dmot import HEADLINE_IOU, IOU_THRESHOLDS, Protocol
from immmot.eval.kitti_frames import EVAL_CLASSES, prepare

METRICS_FILE = "kitti_metrics.json"
"""The metrics file of a KITTI evaluation (in the results folder by default)."""
FORMAT = "immmot-kitti-metrics-1"


# ----------------------------------------------------------------------------- inputs


def parse_classes(classes: Iterable[str] | None) -> tuple[str, ...]:
    """The evaluated classes (default all three); InputError for an unknown one."""
    if classes is None:
        return EVAL_CLASSES
    out = tuple(classes)
    for c in out:
        if c not in EVAL_CLASSES:
            raise InputError(f"unknown KITTI class {c!r}; expected some of {', '.join(EVAL_CLASSES)}")
    if not out:
        raise InputError(f"no KITTI class given; expected some of {', '.join(EVAL_CLASSES)}")
    return out


def check_unique_ids(objs: KittiObjects, path: Path) -> None:
    """InputError when a track id (>= 0) appears twice in one frame, naming the file and both lines."""
    m = objs.track_id >= 0
    if not m.any():
        return
    key = objs.frame[m] * (int(objs.track_id[m].max()) + 1) + objs.track_id[m]
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(key[order][1:] == key[order][:-1])
    if len(dup):
        lines = objs.line[m][order]
        first, again = lines[dup[0]], lines[dup[0] + 1]
        f, i = objs.frame[m][order][dup[0]], objs.track_id[m][order][dup[0]]
        raise InputError(f"{path}: line {again}: field 'track_id' (column 2): track {i} already in frame {f} "
                         f"(line {first}); a track id appears once per frame")


def check_result_ids(objs: KittiObjects, path: Path) -> None:
    """InputError for a result row with a negative track id (only labels' DontCare rows have -1)."""
    bad = np.flatnonzero(objs.track_id < 0)
    if len(bad):
        raise InputError(f"{path}: line {objs.line[bad[0]]}: field 'track_id' (column 2): must be >= 0 in results, "
                         f"got {objs.track_id[bad[0]]}")


def read_folders(results_dir: str | Path, labels_dir: str | Path, seqs: Iterable[str] | None = None
                 ) -> tuple[dict[str, KittiObjects], dict[str, KittiObjects]]:
    """The results and labels of the sequences (given, or every ``<seq>.txt`` of ``results_dir``), checked."""
    results_dir, labels_dir = Path(results_dir), Path(labels_dir)
    if not results_dir.is_dir():
        raise InputError(f"{results_dir}: results folder not found (expected <seq>.txt KITTI tracking results)")
    if not labels_dir.is_dir():
        raise InputError(f"{labels_dir}: labels folder not found (expected <seq>.txt KITTI tracking labels)")
    if seqs is None:
        names = sorted(p.stem for p in results_dir.glob("*.txt") if p.is_file())
        if not names:
            raise InputError(f"{results_dir}: no <seq>.txt results files")
    else:
        names = list(dict.fromkeys(seqs))
        if not names:
            raise InputError("--seqs: no sequence given")
        for s in names:
            if not (results_dir / f"{s}.txt").is_file():
                raise InputError(f"{results_dir / f'{s}.txt'}: results file not found (sequence {s})")
    for s in names:
        if not (labels_dir / f"{s}.txt").is_file():
            raise InputError(f"{results_dir / f'{s}.txt'}: sequence {s} has no labels "
                             f"({labels_dir / f'{s}.txt'} not found)")
    results, labels = {}, {}
    for s in names:
        rp, lp = results_dir / f"{s}.txt", labels_dir / f"{s}.txt"
        results[s] = read_kitti_tracking(rp, results=True, what="results")
        check_result_ids(results[s], rp)
        check_unique_ids(results[s], rp)
        labels[s] = read_kitti_tracking(lp, what="label")
        check_unique_ids(labels[s], lp)
    return results, labels


# ----------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class KittiEvaluation:
    """Both metric families per class."""

    sequences: tuple[str, ...]
    classes: tuple[str, ...]
    protocol: dict[str, dict[float, Protocol]]  # class -> IoU threshold -> 3D-MOT protocol
    hota: dict[str, dict]  # class -> HOTA / CLEAR / Identity (kitti_hota.evaluate_class)

    def headline(self, cls: str) -> Protocol:
        return self.protocol[cls][HEADLINE_IOU]

    def as_json(self) -> dict:
        return _finite({
            "format": FORMAT,
            "sequences": list(self.sequences),
            "classes": list(self.classes),
            "kitti_3dmot": {c: {f"{t:g}": p.as_dict() for t, p in d.items()} for c, d in self.protocol.items()},
            "kitti_hota": {c: dict(d) for c, d in self.hota.items()},
            "definitions": {
                "rules": "KITTI's: ground truth of the class and its neighbour (Van for Car, Person_sitting/Person for "
                         "Pedestrian); neighbour, occluded > 2 and truncated > 0 objects are ignored (matches to them "
                         "neither TP nor FP); unmatched results <= 25 px high or > 50 % inside a DontCare region "
                         "dropped; no height filter on the ground truth",
                "kitti_3dmot": "3D IoU, the KITTI devkit's per-frame Hungarian; confidence = each track's mean score; "
                               "sAMOTA/AMOTA/AMOTP over 40 recall points; 'best': the recall point's threshold with "
                               "the highest MOTA; 'all_boxes': no threshold (immmot/eval/kitti_3dmot.py)",
                "kitti_hota": "trackeval 1.3 metric classes on KITTI 2D image boxes, every box; HOTA fields averaged "
                              "over alpha 0.05..0.95; CLEAR and Identity at IoU 0.5 (immmot/eval/kitti_hota.py)",
            },
        })

    def tables(self) -> list[str]:
        return [format_3dmot(self), format_hota(self)]


def evaluate(results: dict[str, KittiObjects], labels: dict[str, KittiObjects],
             classes: Iterable[str] | None = None, n_frames: dict[str, int] | None = None,
             iou_thresholds: Iterable[float] = IOU_THRESHOLDS) -> KittiEvaluation:
    """Both families for the sequences of ``results`` (each must be in ``labels``) and ``classes``."""
    classes = parse_classes(classes)
    missing = [s for s in results if s not in labels]
    if missing:
        raise InputError(f"sequence {missing[0]}: results without labels")
    protocol, hota = {}, {}
    for cls in classes:
        frames = [prepare(results[s], labels[s], cls, seq=s, n_frames=(n_frames or {}).get(s)) for s in results]
        protocol[cls] = {float(t): kitti_3dmot.evaluate_class(frames, t) for t in iou_thresholds}
        hota[cls] = kitti_hota.evaluate_class(frames)
    return KittiEvaluation(tuple(results), classes, protocol, hota)


def evaluate_folders(results_dir: str | Path, labels_dir: str | Path, seqs: Iterable[str] | None = None,
                     classes: Iterable[str] | None = None) -> KittiEvaluation:
    """:func:`evaluate` on the files of two folders (:func:`read_folders`)."""
    classes = parse_classes(classes)
    results, labels = read_folders(results_dir, labels_dir, seqs)
    return evaluate(results, labels, classes)


def metrics_text(ev: KittiEvaluation) -> str:
    """The JSON text of :data:`METRICS_FILE`."""
    return json.dumps(ev.as_json(), indent=2, allow_nan=False) + "\n"


def write_metrics(ev: KittiEvaluation, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write :data:`METRICS_FILE` atomically; never over an existing file without ``overwrite``."""
    from immmot.io.atomic import refuse_existing, write_text, writing

    path = Path(path)
    refuse_existing(path, overwrite)
    with writing(path, "metrics"):
        return write_text(path, metrics_text(ev), overwrite=overwrite)


def _finite(x):
    """NaN / inf -> None (JSON null), recursively; numpy scalars -> Python numbers."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ----------------------------------------------------------------------------- tables


def _f(v: float, w: int, d: int = 3) -> str:
    return f"{v:>{w}.{d}f}" if v is not None and np.isfinite(v) else f"{'-':>{w}}"


def format_3dmot(ev: KittiEvaluation) -> str:
    """The 3D-MOT protocol, one row per class and IoU threshold."""
    lines = ["KITTI 3D MOT (3D IoU; sAMOTA, AMOTA, AMOTP over 40 recall points of the per-track mean score; "
             "CLEAR-MOT at the best of those thresholds):",
             f"{'class':<11}{'IoU':>5}{'sAMOTA':>8}{'AMOTA':>8}{'AMOTP':>7}{'MOTA':>8}{'MOTP':>7}{'IDS':>5}{'FRAG':>6}"
             f"{'FP':>6}{'FN':>6}{'TP':>6}{'recall':>8}{'prec':>7}{'MT':>5}{'ML':>5}{'thr':>7}"]
    for cls, d in ev.protocol.items():
        for t, p in d.items():
            b = p.best
            lines.append(
                f"{cls if t == min(d) else '':<11}{t:>5.2f}{_f(p.samota, 8)}{_f(p.amota, 8)}{_f(p.amotp, 7)}"
                f"{_f(b.mota, 8)}{_f(b.motp, 7)}{b.ids:>5}{b.frag:>6}{b.fp:>6}{b.fn:>6}{b.tp:>6}{_f(b.recall, 8)}"
                f"{_f(b.precision, 7)}{b.mt:>5}{b.ml:>5}{_f(b.threshold, 7)}")
    return "\n".join(lines)


def format_hota(ev: KittiEvaluation) -> str:
    """HOTA / CLEAR / Identity, one row per class."""
    lines = ["KITTI HOTA (trackeval; 2D image boxes, every box; CLEAR and Identity at IoU 0.5):",
             f"{'class':<11}" + "".join(f"{n:>7}" for n in kitti_hota.HOTA_FIELDS)
             + f"{'MOTA':>9}{'MOTP':>7}{'IDSW':>6}{'Frag':>6}{'MT':>5}{'ML':>5}{'IDF1':>7}{'IDR':>7}{'IDP':>7}"]
    for cls, h in ev.hota.items():
        lines.append(f"{cls:<11}" + "".join(_f(h[n], 7) for n in kitti_hota.HOTA_FIELDS)
                     + f"{_f(h['MOTA'], 9)}{_f(h['MOTP'], 7)}{h['IDSW']:>6}{h['Frag']:>6}{h['MT']:>5}{h['ML']:>5}"
                     + "".join(_f(h[n], 7) for n in ("IDF1", "IDR", "IDP")))
    return "\n".join(lines)


__all__ = ["KittiEvaluation", "evaluate", "evaluate_folders", "read_folders", "write_metrics", "metrics_text",
           "parse_classes", "format_3dmot", "format_hota", "METRICS_FILE", "EVAL_CLASSES"]

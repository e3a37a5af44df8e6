"""nuScenes results files: write detection / tracking submissions, load detection results.

Formats (the nuScenes detection and tracking submission formats; all boxes in the global frame)::

    {"meta": {...}, "results": {sample_token: [record, ...]}}

    detection record: sample_token, translation (x, y, z), size (w, l, h),
                      rotation (w, x, y, z), velocity (vx, vy), detection_name,
                      detection_score, attribute_name
    tracking record:  the same geometry plus tracking_id (str), tracking_name,
                      tracking_score (no detection_* / attribute_name)

Writing is atomic (temp file in the target folder, fsync, rename) and keeps at most
:data:`MAX_BOXES_PER_SAMPLE` boxes per sample (the highest scores).

Loading policy for bad *values* (the record is dropped and counted in
:class:`LoadStats`, a warning summarises the drops):

* ``non_finite``: a NaN or infinite number in any field;
* ``non_positive_size``: a size component <= 0;
* ``bad_rotation``: a quaternion whose norm is off 1 by more than
  :data:`QUAT_NORM_TOL` (smaller deviations are normalised silently);
* ``score_out_of_range``: a detection score outside [0, 1].

Finite but implausible values are kept, counted per kind and named in the same warning
(:data:`IMPLAUSIBLE`; limits :data:`SIZE_RANGE`, :data:`MAX_SPEED`, :data:`MAX_DISTANCE`).
For every kind of drop and of implausible value the summary names the first sample and
record (its index in the sample's list).

Written sizes never round to 0: they are floored at the format's resolution
(:data:`DECIMALS`, 0.1 mm), so every written box has a size the evaluation accepts.

Records of nuScenes detection classes that are not tracking classes (barrier,
traffic_cone, construction_vehicle) are skipped and counted per class. Anything
structurally wrong (truncated JSON, missing field, wrong length, non-numeric value,
unknown class name, unexpected sample token) raises :class:`InputError` naming the
file, the sample token / record index and the field.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import IO, Any, Iterable, Mapping

import numpy as np

from immmot.classes import CLASS_INDEX, TRACKING_CLASSES
from immmot.errors import InputError
from immmot.frames import BOX_DIM, Detections
from immmot.geometry.pose import quat_to_yaw, yaw_to_quat
from immmot.io.atomic import atomic_file
from immmot.io.json_stream import open_text, stream_results
from immmot.report import FrameReport

log = logging.getLogger(__name__)

MAX_BOXES_PER_SAMPLE = 500
"""The nuScenes submission limit (``max_boxes_per_sample`` of the devkit configs)."""

QUAT_NORM_TOL = 1e-3
"""Quaternions with ``| |q| - 1 | <= QUAT_NORM_TOL`` are normalised, others dropped."""

NON_TRACKING_DETECTION_CLASSES: tuple[str, ...] = ("construction_vehicle", "traffic_cone", "barrier")
"""nuScenes detection classes that the tracking benchmark ignores."""

MOVING_SPEED = 0.2
"""Speed (m/s) above which the default attribute is the "moving" one."""

DECIMALS = {"translation": 4, "size": 4, "velocity": 4, "rotation": 6, "score": 5}
"""Decimals kept per written field (0.1 mm, 1e-4 m/s, ~1e-6 rad)."""

DROP_REASONS: tuple[str, ...] = ("non_finite", "non_positive_size", "bad_rotation", "score_out_of_range")

SIZE_RANGE = (0.05, 30.0)
"""m: every size component of a plausible box. The smallest tracked objects (a child, a bicycle seen
end on) are ~0.2 m across, the largest (articulated buses and trucks, long trailers) ~20-25 m long;
a component outside is a unit error (mm, cm) or a broken detector output."""
MAX_SPEED = 100.0
"""m/s: the fastest plausible road object (360 km/h; highway traffic is under 50 m/s). A faster
detection velocity is a unit or frame error and would carry its track far off in one step."""
MAX_DISTANCE = 1e5
"""m: the largest plausible distance of a box centre from the origin of the global frame. nuScenes'
maps are each under 4 km across and Argoverse 2's city frames a few km around their origin; a box
100 km or more away is a unit error or a wrong frame, not a place on the map."""
IMPLAUSIBLE: tuple[str, ...] = ("size", "speed", "distance")
"""Kinds of finite but implausible values, counted and warned about, not dropped."""
_IMPLAUSIBLE_TEXT = {
    "size": f"outside [{SIZE_RANGE[0]:g}, {SIZE_RANGE[1]:g}] m",
    "speed": f"above {MAX_SPEED:g} m/s",
    "distance": f"centre beyond {MAX_DISTANCE:g} m of the origin",
}

_DEFAULT_META: dict[str, Any] = {
    "use_camera": False,
    "use_lidar": True,
    "use_radar": False,
    "use_map": False,
    "use_external": False,
}

_NUMERIC = (int, float)
_VECTOR_FIELDS: tuple[tuple[str, int], ...] = (("translation", 3), ("size", 3), ("rotation", 4), ("velocity", 2))


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True, slots=True)
class TrackBoxes:
    """Output tracks of one sample (N rows), struct-of-arrays like :class:`Detections`."""

    boxes: np.ndarray  # (N, 7) cx, cy, cz, w, l, h, yaw; global frame
    velocity: np.ndarray  # (N, 2) m/s, global frame
    score: np.ndarray  # (N,) tracking score
    label: np.ndarray  # (N,) int64 index into TRACKING_CLASSES
    track_id: np.ndarray  # (N,) int64, stable within a scene

    def __post_init__(self) -> None:
        n = len(self.score)
        if (self.boxes.shape != (n, BOX_DIM) or self.velocity.shape != (n, 2) or self.label.shape != (n,)
                or self.track_id.shape != (n,)):
            raise ValueError(
                f"TrackBoxes arrays disagree: boxes {self.boxes.shape}, velocity {self.velocity.shape}, "
                f"score {self.score.shape}, label {self.label.shape}, track_id {self.track_id.shape}"
            )

    def __len__(self) -> int:
        return len(self.score)

    @staticmethod
    def empty() -> TrackBoxes:
        return TrackBoxes(np.zeros((0, BOX_DIM)), np.zeros((0, 2)), np.zeros(0),
                          np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))

    def take(self, idx: np.ndarray) -> TrackBoxes:
        """Rows ``idx`` (indices or boolean mask)."""
        return TrackBoxes(self.boxes[idx], self.velocity[idx], self.score[idx], self.label[idx], self.track_id[idx])


@dataclass(frozen=True, slots=True)
class WriteStats:
    """What a writer wrote and what the per-sample cap removed."""

    path: Path
    samples: int
    boxes: int
    boxes_cut: int
    samples_cut: int


@dataclass(slots=True)
class LoadStats:
    """Counts of one :func:`load_detections` call."""

    path: Path
    samples: int = 0
    records: int = 0
    kept: int = 0
    skipped_classes: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    implausible: dict[str, int] = field(default_factory=dict)  # kind (IMPLAUSIBLE) -> records kept with it
    first: dict[str, tuple[str, int]] = field(default_factory=dict)  # drop reason / implausible kind ->
    # (sample token, record index in that sample) of its first record
    renormalised: int = 0
    missing_samples: int = 0  # valid_tokens absent from the file (they get no detections)
    parse_seconds: float = 0.0  # json parsing alone
    seconds: float = 0.0  # parse + conversion

    @property
    def skipped(self) -> int:
        return sum(self.skipped_classes.values())

    @property
    def n_dropped(self) -> int:
        return sum(self.dropped.values())

    @property
    def n_implausible(self) -> int:
        return sum(self.implausible.values())

    def _first(self, kind: str) -> str:
        token, i = self.first[kind]
        return f"sample {token} record {i}"

    def summary(self) -> str:
        """One line: kept / skipped / dropped with reasons / implausible, with the first record of each kind."""
        parts = [f"{self.path}: {self.kept} of {self.records} boxes kept over {self.samples} samples"]
        if self.skipped_classes:
            skipped = ", ".join(f"{k} {v}" for k, v in sorted(self.skipped_classes.items()))
            parts.append(f"skipped non-tracking {skipped}")
        if self.dropped:
            parts.append("dropped " + ", ".join(f"{k} {v}" for k, v in sorted(self.dropped.items())))
            parts.append("first dropped: " + ", ".join(f"{k} {self._first(k)}" for k in sorted(self.dropped)))
        if self.implausible:
            parts.append("kept with implausible values: " + ", ".join(
                f"{k} {self.implausible[k]} ({_IMPLAUSIBLE_TEXT[k]}; first: {self._first(k)})"
                for k in IMPLAUSIBLE if k in self.implausible))
        if self.renormalised:
            parts.append(f"renormalised {self.renormalised} quaternions")
        if self.missing_samples:
            parts.append(f"{self.missing_samples} valid samples absent from the file")
        return "; ".join(parts)


# ----------------------------------------------------------------------------- geometry


def default_attribute(class_name: str, speed: float) -> str:
    """A plausible nuScenes attribute for a class moving at ``speed`` m/s."""
    moving = speed > MOVING_SPEED
    if class_name == "pedestrian":
        return "pedestrian.moving" if moving else "pedestrian.standing"
    if class_name in ("bicycle", "motorcycle"):
        return "cycle.with_rider" if moving else "cycle.without_rider"
    if class_name == "bus":
        return "vehicle.moving" if moving else "vehicle.stopped"
    return "vehicle.moving" if moving else "vehicle.parked"


# ----------------------------------------------------------------------------- writing


def _atomic_write(path: Path, overwrite: bool, fill: Any) -> None:
    """Create ``path`` atomically (:func:`immmot.io.atomic.atomic_file`): ``fill(file)`` writes it."""
    with atomic_file(path, overwrite=overwrite) as f:
        fill(f)


def _check_rows(path: str | os.PathLike, token: str, boxes: np.ndarray, velocity: np.ndarray,
                score: np.ndarray, label: np.ndarray, score_unit: bool) -> None:
    """Raise InputError naming the sample and field of the first bad value."""
    checks = (("translation", boxes[:, 0:3]), ("size", boxes[:, 3:6]), ("yaw", boxes[:, 6:7]),
              ("velocity", velocity), ("score", score[:, None]))
    for name, arr in checks:
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"{path}: sample {token} box {i}: {name} is not finite ({arr[i].tolist()})")
    bad = (boxes[:, 3:6] <= 0).any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{path}: sample {token} box {i}: size must be > 0 ({boxes[i, 3:6].tolist()})")
    if score_unit:
        bad = (score < 0) | (score > 1)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"{path}: sample {token} box {i}: score must be in [0, 1] ({float(score[i])})")
    bad = (label < 0) | (label >= len(TRACKING_CLASSES))
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{path}: sample {token} box {i}: label {int(label[i])} is not a tracking class index")


def _cap(score: np.ndarray) -> np.ndarray:
    """Indices of the rows to keep: all, or the MAX_BOXES_PER_SAMPLE highest scores (stable)."""
    if len(score) <= MAX_BOXES_PER_SAMPLE:
        return np.arange(len(score))
    order = np.argsort(-score, kind="stable")[:MAX_BOXES_PER_SAMPLE]
    return np.sort(order)


def _rounded(arr: np.ndarray, key: str) -> list:
    """Values rounded to the field's decimals; sizes (> 0, checked) floored at that resolution, never 0."""
    out = np.round(np.asarray(arr, dtype=np.float64), DECIMALS[key])
    if key == "size":
        out = np.maximum(out, 10.0 ** -DECIMALS[key])
    return out.tolist()


def _write_results(path: str | os.PathLike, meta: Mapping[str, Any], overwrite: bool,
                   samples: Iterable[tuple[str, list[dict]]]) -> None:
    """Stream ``{"meta":..., "results": {...}}`` sample by sample into an atomic file."""
    full_meta = {**_DEFAULT_META, **dict(meta)}
    try:
        meta_text = json.dumps(full_meta, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{path}: meta is not JSON-serialisable ({exc})") from None

    def fill(f: IO[str]) -> None:
        f.write('{"meta": ' + meta_text + ', "results": {')
        for i, (token, records) in enumerate(samples):
            f.write(("" if i == 0 else ", ") + json.dumps(token) + ": " + json.dumps(records, allow_nan=False))
        f.write("}}\n")

    _atomic_write(Path(path), overwrite, fill)


def _report_cut(kind: str, path: str | os.PathLike, cut: int, samples_cut: int) -> None:
    if cut:
        log.warning("%s: cut %d %s boxes over %d samples to keep at most %d per sample",
                    path, cut, kind, samples_cut, MAX_BOXES_PER_SAMPLE)


def write_detection_results(path: str | os.PathLike, results: Mapping[str, Detections], meta: Mapping[str, Any],
                            *, overwrite: bool = False) -> WriteStats:
    """Write a nuScenes detection submission; returns counts (boxes cut by the 500 cap included)."""
    stats = {"boxes": 0, "cut": 0, "samples_cut": 0}

    def samples() -> Iterable[tuple[str, list[dict]]]:
        for token, det in results.items():
            _check_rows(path, token, det.boxes, det.velocity, det.score, det.label, score_unit=True)
            keep = _cap(det.score)
            if len(keep) < len(det):
                stats["cut"] += len(det) - len(keep)
                stats["samples_cut"] += 1
            det = det.take(keep)
            stats["boxes"] += len(det)
            speed = np.hypot(det.velocity[:, 0], det.velocity[:, 1])
            yield token, [
                {
                    "sample_token": token,
                    "translation": t,
                    "size": s,
                    "rotation": q,
                    "velocity": v,
                    "detection_name": TRACKING_CLASSES[lab],
                    "detection_score": sc,
                    "attribute_name": default_attribute(TRACKING_CLASSES[lab], sp),
                }
                for t, s, q, v, lab, sc, sp in zip(
                    _rounded(det.boxes[:, 0:3], "translation"), _rounded(det.boxes[:, 3:6], "size"),
                    _rounded(yaw_to_quat(det.boxes[:, 6]), "rotation"), _rounded(det.velocity, "velocity"),
                    det.label.tolist(), _rounded(det.score, "score"), speed.tolist(),
                )
            ]

    _write_results(path, meta, overwrite, samples())
    _report_cut("detection", path, stats["cut"], stats["samples_cut"])
    return WriteStats(Path(path), len(results), stats["boxes"], stats["cut"], stats["samples_cut"])


def write_tracking_results(path: str | os.PathLike, results: Mapping[str, TrackBoxes], meta: Mapping[str, Any],
                           *, overwrite: bool = False) -> WriteStats:
    """Write a nuScenes tracking submission (track ids as decimal strings); returns counts."""
    stats = {"boxes": 0, "cut": 0, "samples_cut": 0}

    def samples() -> Iterable[tuple[str, list[dict]]]:
        for token, trk in results.items():
            _check_rows(path, token, trk.boxes, trk.velocity, trk.score, trk.label, score_unit=False)
            keep = _cap(trk.score)
            if len(keep) < len(trk):
                stats["cut"] += len(trk) - len(keep)
                stats["samples_cut"] += 1
            trk = trk.take(keep)
            stats["boxes"] += len(trk)
            yield token, [
                {
                    "sample_token": token,
                    "translation": t,
                    "size": s,
                    "rotation": q,
                    "velocity": v,
                    "tracking_id": str(tid),
                    "tracking_name": TRACKING_CLASSES[lab],
                    "tracking_score": sc,
                }
                for t, s, q, v, tid, lab, sc in zip(
                    _rounded(trk.boxes[:, 0:3], "translation"), _rounded(trk.boxes[:, 3:6], "size"),
                    _rounded(yaw_to_quat(trk.boxes[:, 6]), "rotation"), _rounded(trk.velocity, "velocity"),
                    np.asarray(trk.track_id, dtype=np.int64).tolist(), trk.label.tolist(), _rounded(trk.score, "score"),
                )
            ]

    _write_results(path, meta, overwrite, samples())
    _report_cut("tracking", path, stats["cut"], stats["samples_cut"])
    return WriteStats(Path(path), len(results), stats["boxes"], stats["cut"], stats["samples_cut"])


# ----------------------------------------------------------------------------- loading


def read_json(path: Path) -> Any:
    """Parse a JSON file; InputError naming the file on absence, truncation or non-JSON text."""
    try:
        with open_text(path) as f:  # text mode: no extra bytes copy of a large file
            return json.load(f)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: truncated or not JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: truncated or not JSON (not UTF-8 text: {exc.reason})") from None


def _record_error(path: Path, token: str, records: list) -> InputError:
    """Find the first structurally bad record of a sample and describe it."""
    for i, rec in enumerate(records):
        where = f"{path}: sample {token} record {i}"
        if not isinstance(rec, dict):
            return InputError(f"{where}: expected an object, got {type(rec).__name__}")
        for name, n in _VECTOR_FIELDS:
            if name not in rec:
                return InputError(f"{where}: missing field {name!r}")
            v = rec[name]
            if not isinstance(v, list):
                return InputError(f"{where}: field {name!r} must be a list of {n} numbers, got {type(v).__name__}")
            if len(v) != n:
                return InputError(f"{where}: field {name!r} must have {n} numbers, got {len(v)}")
            for x in v:
                if isinstance(x, bool) or not isinstance(x, _NUMERIC):
                    return InputError(f"{where}: field {name!r} is not numeric ({x!r})")
        for name in ("detection_name", "detection_score"):
            if name not in rec:
                return InputError(f"{where}: missing field {name!r}")
        if not isinstance(rec["detection_name"], str):
            return InputError(f"{where}: field 'detection_name' must be a string, got {rec['detection_name']!r}")
        s = rec["detection_score"]
        if isinstance(s, bool) or not isinstance(s, _NUMERIC):
            return InputError(f"{where}: field 'detection_score' is not numeric ({s!r})")
        if "sample_token" in rec and rec["sample_token"] != token:
            return InputError(f"{where}: field 'sample_token' is {rec['sample_token']!r}, differs from its key")
        name = rec["detection_name"]
        if name not in CLASS_INDEX and name not in NON_TRACKING_DETECTION_CLASSES:
            return InputError(f"{where}: unknown detection_name {name!r} (not a nuScenes detection class)")
    return InputError(f"{path}: sample {token}: malformed records")  # not reached when called on a bad sample


def _convert_sample(path: Path, token: str, records: Any, stats: LoadStats) -> Detections:
    """Records of one sample -> Detections of the tracking classes, bad values dropped and counted."""
    if not isinstance(records, list):
        raise InputError(f"{path}: sample {token}: expected a list of records, got {type(records).__name__}")
    n = len(records)
    stats.records += n
    if n == 0:
        return Detections.empty()
    try:
        names = [r["detection_name"] for r in records]
        vecs = {name: [r[name] for r in records] for name, _ in _VECTOR_FIELDS}
        score = [r["detection_score"] for r in records]
        tokens = {r.get("sample_token", token) for r in records}
    except (KeyError, TypeError, AttributeError):
        raise _record_error(path, token, records) from None
    ok = tokens == {token} and set(map(type, score)) <= {int, float} and set(map(type, names)) <= {str}
    for name, width in _VECTOR_FIELDS:
        v = vecs[name]
        ok = ok and set(map(type, v)) <= {list} and set(map(len, v)) == {width}
        ok = ok and set(map(type, chain.from_iterable(v))) <= {int, float}
    label = np.array([CLASS_INDEX.get(nm, -1) for nm in names], dtype=np.int64) if ok else None
    if label is not None:
        unknown = [nm for nm in set(names) if nm not in CLASS_INDEX and nm not in NON_TRACKING_DETECTION_CLASSES]
        ok = not unknown
    if not ok:
        raise _record_error(path, token, records)

    track = label >= 0
    if not track.all():
        for nm in (names[i] for i in np.flatnonzero(~track)):
            stats.skipped_classes[nm] = stats.skipped_classes.get(nm, 0) + 1
    trans = np.array(vecs["translation"], dtype=np.float64)
    size = np.array(vecs["size"], dtype=np.float64)
    quat = np.array(vecs["rotation"], dtype=np.float64)
    vel = np.array(vecs["velocity"], dtype=np.float64)
    sc = np.array(score, dtype=np.float64)

    finite = (np.isfinite(trans).all(1) & np.isfinite(size).all(1) & np.isfinite(quat).all(1)
              & np.isfinite(vel).all(1) & np.isfinite(sc))
    with np.errstate(invalid="ignore"):
        norm = np.linalg.norm(quat, axis=1)
        reasons = (
            ("non_finite", ~finite),
            ("non_positive_size", finite & (size <= 0).any(1)),
            ("bad_rotation", finite & (np.abs(norm - 1.0) > QUAT_NORM_TOL)),
            ("score_out_of_range", finite & ((sc < 0) | (sc > 1))),
        )
    keep = track.copy()
    for reason, bad in reasons:  # each record is counted once, under its first reason
        hit = keep & bad
        if hit.any():
            stats.dropped[reason] = stats.dropped.get(reason, 0) + int(hit.sum())
            stats.first.setdefault(reason, (token, int(np.argmax(hit))))
            keep &= ~hit
    with np.errstate(invalid="ignore"):  # NaN rows are dropped already (keep is False there)
        odd = (("size", ((size < SIZE_RANGE[0]) | (size > SIZE_RANGE[1])).any(1)),
               ("speed", np.hypot(vel[:, 0], vel[:, 1]) > MAX_SPEED),
               ("distance", np.linalg.norm(trans, axis=1) > MAX_DISTANCE))
    for kind, bad in odd:  # kept: a warning names them
        hit = keep & bad
        if hit.any():
            stats.implausible[kind] = stats.implausible.get(kind, 0) + int(hit.sum())
            stats.first.setdefault(kind, (token, int(np.argmax(hit))))
    stats.renormalised += int((keep & (np.abs(norm - 1.0) > 1e-6)).sum())
    quat = quat[keep] / norm[keep, None]
    boxes = np.concatenate([trans[keep], size[keep], quat_to_yaw(quat)[:, None]], axis=1)
    stats.kept += int(keep.sum())
    return Detections(boxes, vel[keep], sc[keep], label[keep])


def load_detections(path: str | os.PathLike, *, valid_tokens: set[str] | None = None
                    ) -> tuple[dict[str, Detections], LoadStats]:
    """Read a nuScenes detection-results JSON into per-sample :class:`Detections` (tracking classes only)."""
    t0 = time.perf_counter()
    p = Path(path)
    # streamed one sample at a time (immmot.io.json_stream): memory is one block of text plus
    # one sample's records plus the numpy arrays kept, not ~10x the file in Python objects
    samples, _top = stream_results(p)
    stats = LoadStats(path=p)
    out: dict[str, Detections] = {}
    unknown: list[str] = []
    for token, records in samples:
        if valid_tokens is not None and token not in valid_tokens:
            unknown.append(token)
            continue
        out[token] = _convert_sample(p, token, records, stats)
    if unknown:
        raise InputError(f"{p}: {len(unknown)} sample tokens are not in the dataset/split "
                         f"(first: {', '.join(unknown[:3])})")
    stats.parse_seconds = time.perf_counter() - t0  # parsing and conversion are interleaved
    stats.samples = len(out)
    if valid_tokens is not None:
        stats.missing_samples = sum(1 for t in valid_tokens if t not in out)
    stats.seconds = time.perf_counter() - t0
    if stats.dropped or stats.implausible:
        log.warning("%s", stats.summary())
    else:
        log.info("%s", stats.summary())
    return out, stats


class TrackingResults:
    """The reported boxes of every frame, keyed by the frame's token, written as a nuScenes tracking-results JSON."""

    kind = "file"  # the pipeline's ResultsWriter protocol
    marker = None

    def __init__(self, meta: dict) -> None:
        self.meta = meta
        self.results: dict[str, TrackBoxes] = {}

    def on_frame(self, report: FrameReport) -> None:
        r = report.outputs()
        self.results[report.frame.token] = TrackBoxes(
            boxes=np.array(report.track_box[r]), velocity=np.array(report.track_velocity[r]),
            score=np.clip(np.nan_to_num(np.array(report.track_output_score[r]), nan=0.0), 0.0, 1.0),
            label=np.array(report.track_label[r]), track_id=np.array(report.track_id[r]),
        )

    def close(self) -> None:
        pass

    def merge(self, other: TrackingResults, id_offset: int = 0) -> None:
        """Append the frames of ``other`` (a run over later scenes) with its track ids shifted by ``id_offset``."""
        for token, tb in other.results.items():
            if token in self.results:
                raise ValueError(f"sample {token} is in both results being merged")
            self.results[token] = dataclasses.replace(tb, track_id=tb.track_id + id_offset) if id_offset else tb

    def write(self, path: str | os.PathLike, *, overwrite: bool = False) -> WriteStats:
        return write_tracking_results(path, self.results, self.meta, overwrite=overwrite)

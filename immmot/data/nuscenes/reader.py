"""Read a nuScenes dataroot into :class:`~immmot.frames.Frame` objects, straight from its JSON tables.

Only the tables a call needs are parsed (no ``NuScenes`` object, no reverse indexing
of all 13 tables). :func:`iter_frames` builds one index over the scenes of the split
(records grouped by sample token) and then yields each key frame in O(its records).

Frames follow nuScenes exactly where it matters:

* ``timestamp`` and ``ego_pose`` come from the LIDAR_TOP key-frame sample_data of the
  sample (its own ego_pose record, never another sensor's);
* ``lidar_pose = global_T_ego @ ego_T_lidar`` with that sample_data's calibrated_sensor;
* ``points`` (``load_points=True``) are float32 in the GLOBAL frame: 5 columns
  ``x y z intensity ring`` when ``sweeps == 0``; with ``sweeps = k > 0`` the key frame is
  stacked with the k previous LIDAR_TOP sample_data of the chain (each moved to global
  with its own ego pose), and a 6th column holds the time lag in seconds (key frame 0),
  as the devkit's ``from_file_multisweep`` and CenterPoint-style converters do. The chain
  ends at the scene's first sweep; near-ego points are not removed;
* ``gt`` (``with_gt=True``): the sample's annotations of the seven tracking classes
  (``category_to_tracking_name`` of the devkit), velocity estimated as the devkit's
  ``box_velocity`` (centred difference of neighbouring annotations, one-sided at the ends,
  none beyond 1.5 s / 3 s) with NaN replaced by 0, ``num_pts`` = lidar + radar points (the
  count the tracking eval filters on).

Every record the reader uses is checked when :func:`iter_frames` is called, before the first
frame (:data:`FIELDS`): a missing field, a wrong type (a timestamp must be an integer), a NaN or
infinite number, a size <= 0 or a quaternion whose norm is not 1 (within QUAT_NORM_TOL; a zero
one included) in the scenes of the split is an :class:`InputError` naming the table file, the
record's token and the field. Every record of every table must have a token.
"""

from __future__ import annotations

from collections import defaultdict
from itertools import chain
from collections.abc import Callable, Collection, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from immmot.classes import CLASS_INDEX
from immmot.data.nuscenes.results import QUAT_NORM_TOL, read_json
from immmot.errors import InputError
from immmot.frames import Detections, Frame, GroundTruth
from immmot.geometry.pose import pose_matrix, quat_to_yaw, transform_points
from immmot.io.json_stream import stream_array

CHANNEL = "LIDAR_TOP"
MAX_TIME_DIFF = 1.5  # s, the devkit's box_velocity default (doubled for a centred difference)


def _versions_present(root: Path) -> list[str]:
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.is_dir() and (p / "scene.json").is_file())


def _version_dir(dataroot: str | Path, version: str) -> Path:
    root = Path(dataroot)
    if not root.is_dir():
        raise InputError(f"nuScenes dataroot {root} does not exist or is not a directory")
    table_dir = root / version
    if not table_dir.is_dir():
        present = _versions_present(root)
        raise InputError(f"nuScenes version folder {table_dir} not found; versions present in {root}: "
                         f"{', '.join(present) if present else 'none'}")
    return table_dir


def load_tables(dataroot: str | Path, version: str, tables: tuple[str, ...],
                keep: Mapping[str, Callable[[dict], bool]] | None = None) -> dict[str, list[dict]]:
    """Parse only the named tables of ``<dataroot>/<version>/``; table name -> list of records.

    Tables are streamed one record at a time (:func:`immmot.io.json_stream.stream_array`);
    ``keep[name]``, when given, selects the records of that table to keep, so that a run on
    one split of v1.0-trainval never holds the other splits' (or the other sensors') records
    of the big tables (sample_data, ego_pose, sample_annotation: ~2 GB of JSON together)."""
    table_dir = _version_dir(dataroot, version)
    out: dict[str, list[dict]] = {}
    for name in tables:
        path = table_dir / f"{name}.json"
        if not path.is_file():
            raise InputError(f"nuScenes table {path} is missing")
        pred = (keep or {}).get(name)
        rows: list[dict] = []
        for k, rec in enumerate(stream_array(path, what="record")):
            if not isinstance(rec, dict):
                raise InputError(f"{path}: record {k}: expected an object, got {type(rec).__name__}")
            if type(rec.get("token")) is not str or not rec["token"]:
                raise InputError(f"{path}: record {k}: field 'token' "
                                 + ("is missing" if "token" not in rec else f"must be a non-empty string, got "
                                                                             f"{rec['token']!r}"))
            try:
                if pred is None or pred(rec):
                    rows.append(rec)
            except KeyError as exc:
                raise InputError(f"{path}: record {k}: missing field {exc.args[0]!r}") from None
        out[name] = rows
    return out


# ----------------------------------------------------------------------------- record validation

# What the reader reads of each table, and what each field must be: "token" a non-empty string, "link" a
# string that may be empty (the end of a chain), "str", "int" (timestamps in microseconds, point counts),
# "bool", "xyz" three finite numbers, "size" three finite numbers > 0, "quat" a (w, x, y, z) quaternion of
# finite numbers whose norm is 1 within QUAT_NORM_TOL (as the detection loader's; nuScenes writes unit
# quaternions, a zero or NaN one is a broken record).
FIELDS: dict[str, tuple[tuple[str, str], ...]] = {
    "scene": (("name", "str"), ("first_sample_token", "link")),
    "sensor": (("channel", "str"),),
    "calibrated_sensor": (("sensor_token", "token"),),
    "lidar_calibrated_sensor": (("translation", "xyz"), ("rotation", "quat")),
    "sample": (("scene_token", "token"),),
    "split_sample": (("timestamp", "int"), ("next", "link")),
    "lidar_sample_data": (("ego_pose_token", "token"), ("timestamp", "int"), ("is_key_frame", "bool"),
                          ("filename", "str"), ("prev", "link")),
    "ego_pose": (("translation", "xyz"), ("rotation", "quat")),
    "instance": (("category_token", "token"),),
    "category": (("name", "str"),),
    "sample_annotation": (("sample_token", "token"), ("instance_token", "token"), ("translation", "xyz"),
                          ("size", "size"), ("rotation", "quat"), ("prev", "link"), ("next", "link"),
                          ("num_lidar_pts", "int"), ("num_radar_pts", "int")),
}
"""Fields the reader uses, per table (``lidar_*`` / ``split_*``: of the records the reader keeps)."""

_MISSING = object()
_VEC_LEN = {"xyz": 3, "size": 3, "quat": 4}


def _problem(kind: str, v: object) -> str | None:
    """What is wrong with one field value of ``kind`` (None: nothing)."""
    if v is _MISSING:
        return "is missing"
    if kind in ("token", "link", "str"):
        if type(v) is not str:
            return f"must be a string, got {v!r}"
        return "is empty" if kind == "token" and not v else None
    if kind == "int":
        return None if type(v) is int else f"must be an integer, got {v!r}"
    if kind == "bool":
        return None if type(v) is bool else f"must be true or false, got {v!r}"
    n = _VEC_LEN[kind]
    if type(v) is not list or len(v) != n or any(type(x) not in (int, float) for x in v):
        return f"must be a list of {n} numbers, got {v!r}"
    a = np.array(v, dtype=np.float64)
    if not np.isfinite(a).all():
        return f"is not finite ({v})"
    if kind == "size" and (a <= 0).any():
        return f"must be > 0 ({v})"
    if kind == "quat" and abs(float(np.linalg.norm(a)) - 1.0) > QUAT_NORM_TOL:
        return f"quaternion (w, x, y, z) {v} has norm {float(np.linalg.norm(a)):.6g}, expected 1"
    return None


def _column_ok(kind: str, vals: list) -> bool:
    """Every value of one field is good (the fast path: C-level set operations, one numpy check)."""
    types = set(map(type, vals))
    if kind in ("token", "link", "str"):
        return types <= {str} and (kind != "token" or all(vals))
    if kind == "int":
        return types <= {int}
    if kind == "bool":
        return types <= {bool}
    n = _VEC_LEN[kind]
    if not (types <= {list} and set(map(len, vals)) == {n}
            and set(map(type, chain.from_iterable(vals))) <= {int, float}):
        return False
    a = np.array(vals, dtype=np.float64)
    if not np.isfinite(a).all():
        return False
    if kind == "size":
        return bool((a > 0).all())
    if kind == "quat":
        return bool((np.abs(np.linalg.norm(a, axis=1) - 1.0) <= QUAT_NORM_TOL).all())
    return True


def check_records(path: Path, records: list[dict], spec: str) -> None:
    """InputError naming the table file, the record's token and the field of the first record that lacks
    a field the reader uses (``FIELDS[spec]``) or holds a bad value in it."""
    if not records:
        return
    for name, kind in FIELDS[spec]:
        vals = [r.get(name, _MISSING) for r in records]
        if _column_ok(kind, vals):
            continue
        for r, v in zip(records, vals):
            why = _problem(kind, v)
            if why is not None:
                raise InputError(f"{path}: record {r['token']}: field {name!r} {why}")


def _custom_splits(dataroot: str | Path, version: str) -> tuple[Path, dict[str, list[str]]]:
    path = _version_dir(dataroot, version) / "splits.json"
    if not path.is_file():
        return path, {}
    data = read_json(path)
    if not isinstance(data, dict) or not all(
            isinstance(v, list) and all(isinstance(s, str) for s in v) for v in data.values()):
        raise InputError(f"{path}: expected an object mapping split names to lists of scene names")
    return path, data


def split_scenes(dataroot: str | Path, version: str, split: str) -> list[str]:
    """Scene names of ``split``: the devkit's predefined splits first (as the devkit resolves
    them), then custom ones from ``<dataroot>/<version>/splits.json``."""
    from nuscenes.utils.splits import create_splits_scenes  # heavy import, only when needed

    official = create_splits_scenes()
    if split in official:
        return list(official[split])
    path, custom = _custom_splits(dataroot, version)
    if split in custom:
        return list(custom[split])
    raise InputError(f"unknown split {split!r}; predefined: {', '.join(official)}; "
                     f"custom ({path}): {', '.join(custom) if custom else 'none'}")


@dataclass(frozen=True, slots=True)
class _Index:
    """Records of the split's scenes, keyed for O(1) access per frame."""

    root: Path
    sample: dict[str, dict]
    lidar_sd: dict[str, dict]  # LIDAR_TOP sample_data by token (key frames and sweeps)
    key_sd: dict[str, str]  # sample token -> its LIDAR_TOP key-frame sample_data token
    ego_pose: dict[str, dict]
    cs_matrix: dict[str, np.ndarray]  # calibrated_sensor token -> ego_T_sensor
    anns: dict[str, list[dict]]  # sample token -> tracking-class annotations, table order
    ann: dict[str, dict]  # annotation token -> record (for neighbours)
    label: dict[str, int]  # instance token -> class index


def _build_index(dataroot: str | Path, version: str, scenes: list[dict], with_gt: bool) -> _Index:
    # small tables first; then the big ones streamed, keeping only this split's LIDAR_TOP
    # records (sample_data, ego_pose) and annotations (sample_annotation)
    # every record the reader uses is checked here, before the first frame (check_records, FIELDS)
    table_dir = _version_dir(dataroot, version)

    def check(name: str, records: list[dict], spec: str | None = None) -> None:
        check_records(table_dir / f"{name}.json", records, spec or name)

    t = load_tables(dataroot, version, ("sensor", "calibrated_sensor", "sample"))
    for name in t:
        check(name, t[name])
    scene_tokens = {s["token"] for s in scenes}
    sample = {s["token"]: s for s in t["sample"] if s["scene_token"] in scene_tokens}
    check("sample", list(sample.values()), "split_sample")
    lidar_sensors = {s["token"] for s in t["sensor"] if s["channel"] == CHANNEL}
    lidar_cs = [c for c in t["calibrated_sensor"] if c["sensor_token"] in lidar_sensors]
    check("calibrated_sensor", lidar_cs, "lidar_calibrated_sensor")
    cs_matrix = {c["token"]: pose_matrix(c["translation"], c["rotation"]) for c in lidar_cs}
    sd_rows = load_tables(dataroot, version, ("sample_data",), keep={
        "sample_data": lambda sd: sd["calibrated_sensor_token"] in cs_matrix and sd["sample_token"] in sample})
    check("sample_data", sd_rows["sample_data"], "lidar_sample_data")
    lidar_sd = {sd["token"]: sd for sd in sd_rows["sample_data"]}
    del sd_rows
    key_sd = {sd["sample_token"]: tok for tok, sd in lidar_sd.items() if sd["is_key_frame"]}
    pose_tokens = {sd["ego_pose_token"] for sd in lidar_sd.values()}
    ego_pose = {p["token"]: p for p in load_tables(dataroot, version, ("ego_pose",), keep={
        "ego_pose": lambda p: p["token"] in pose_tokens})["ego_pose"]}
    check("ego_pose", list(ego_pose.values()))
    if with_gt:
        t.update(load_tables(dataroot, version, ("instance", "category")))
        t.update(load_tables(dataroot, version, ("sample_annotation",), keep={
            "sample_annotation": lambda a: a["sample_token"] in sample}))
        for name in ("instance", "category", "sample_annotation"):
            check(name, t[name])
    anns: dict[str, list[dict]] = defaultdict(list)
    ann: dict[str, dict] = {}
    label: dict[str, int] = {}
    if with_gt:
        from nuscenes.eval.tracking.utils import category_to_tracking_name  # heavy import

        class_of_category = {c["token"]: category_to_tracking_name(c["name"]) for c in t["category"]}
        label = {i["token"]: CLASS_INDEX[class_of_category[i["category_token"]]]
                 for i in t["instance"] if class_of_category.get(i["category_token"]) is not None}
        for a in t["sample_annotation"]:
            if a["sample_token"] in sample and a["instance_token"] in label:
                ann[a["token"]] = a
                anns[a["sample_token"]].append(a)
    return _Index(Path(dataroot), sample, lidar_sd, key_sd, ego_pose, cs_matrix, dict(anns), ann, label)


def _poses(idx: _Index, sd: dict) -> tuple[np.ndarray, np.ndarray]:
    """(global_T_ego, global_T_lidar) of one LIDAR_TOP sample_data."""
    pose = idx.ego_pose.get(sd["ego_pose_token"])
    if pose is None:
        raise InputError(f"sample_data {sd['token']}: ego_pose {sd['ego_pose_token']} not found")
    global_T_ego = pose_matrix(pose["translation"], pose["rotation"])
    return global_T_ego, global_T_ego @ idx.cs_matrix[sd["calibrated_sensor_token"]]


def _read_points(idx: _Index, sd: dict) -> np.ndarray:
    path = idx.root / sd["filename"]
    if not path.is_file():
        raise InputError(f"sample_data {sd['token']}: point file {path} is missing")
    raw = np.fromfile(path, dtype="<f4")
    if raw.size % 5:
        raise InputError(f"{path}: {raw.size} float32 values is not a multiple of 5 (x y z intensity ring)")
    return raw.reshape(-1, 5)


def _points(idx: _Index, sd: dict, lidar_pose: np.ndarray, sweeps: int) -> np.ndarray:
    key = transform_points(lidar_pose, _read_points(idx, sd))
    if sweeps == 0:
        return key
    parts = [np.hstack([key, np.zeros((len(key), 1), np.float32)])]
    cur = sd
    for _ in range(sweeps):
        if not cur["prev"]:
            break
        cur = idx.lidar_sd.get(cur["prev"])
        if cur is None:
            break
        pts = transform_points(_poses(idx, cur)[1], _read_points(idx, cur))
        lag = np.float32((sd["timestamp"] - cur["timestamp"]) * 1e-6)
        parts.append(np.hstack([pts, np.full((len(pts), 1), lag, np.float32)]))
    return np.concatenate(parts, axis=0)


def _ground_truth(idx: _Index, sample_token: str) -> GroundTruth:
    recs = idx.anns.get(sample_token, [])
    g = len(recs)
    boxes = np.zeros((g, 7))
    if g == 0:
        return GroundTruth(boxes, np.zeros((0, 2)), np.zeros(0, np.int64), (), np.zeros(0, np.int64))
    boxes[:, 0:3] = [r["translation"] for r in recs]
    boxes[:, 3:6] = [r["size"] for r in recs]
    boxes[:, 6] = quat_to_yaw(np.array([r["rotation"] for r in recs], dtype=np.float64))

    has_prev = np.array([bool(r["prev"]) and r["prev"] in idx.ann for r in recs])
    has_next = np.array([bool(r["next"]) and r["next"] in idx.ann for r in recs])
    first = [idx.ann[r["prev"]] if p else r for r, p in zip(recs, has_prev)]
    last = [idx.ann[r["next"]] if n else r for r, n in zip(recs, has_next)]
    dpos = np.array([b["translation"][:2] for b in last]) - np.array([a["translation"][:2] for a in first])
    dt = 1e-6 * (np.array([idx.sample[b["sample_token"]]["timestamp"] for b in last], dtype=np.float64)
                 - np.array([idx.sample[a["sample_token"]]["timestamp"] for a in first], dtype=np.float64))
    max_dt = np.where(has_prev & has_next, 2.0 * MAX_TIME_DIFF, MAX_TIME_DIFF)
    ok = (has_prev | has_next) & (dt > 0) & (dt <= max_dt)
    velocity = np.zeros((g, 2))
    velocity[ok] = dpos[ok] / dt[ok, None]

    label = np.array([idx.label[r["instance_token"]] for r in recs], dtype=np.int64)
    num_pts = np.array([r["num_lidar_pts"] + r["num_radar_pts"] for r in recs], dtype=np.int64)
    return GroundTruth(boxes, velocity, label, tuple(r["instance_token"] for r in recs), num_pts)


def iter_frames(dataroot: str | Path, version: str, split: str, detections: Mapping[str, Detections] | None, *,
                load_points: bool = False, sweeps: int = 0, with_gt: bool = True) -> Iterator[Frame]:
    """Key frames of ``split``: scenes in split order, samples along each scene's chain.

    ``detections`` maps sample tokens to detections; a sample without an entry gets
    empty detections and ``extras["has_detections"] = False`` (the caller decides what a
    missing token means). Input errors (missing tables, scenes, files) raise
    :class:`InputError`; table and split errors are raised by this call, not on first
    iteration.
    """
    _check_sweeps(sweeps)
    return SplitFrames(dataroot, version, split, with_gt=with_gt).frames(detections, load_points=load_points,
                                                                        sweeps=sweeps)


def _check_sweeps(sweeps: object) -> None:
    if isinstance(sweeps, bool) or not isinstance(sweeps, int) or sweeps < 0:
        raise InputError(f"sweeps must be an integer >= 0, got {sweeps!r}")


class SplitFrames:
    """The records of one split's scenes, read and checked once; its frames, of every scene or of some.

    Built before the first frame (every table and split error is raised here); a scene-parallel
    run builds it once in the parent and each worker reads the frames of its own scenes from it."""

    def __init__(self, dataroot: str | Path, version: str, split: str, *, with_gt: bool = True) -> None:
        names = split_scenes(dataroot, version, split)
        scene_table = load_tables(dataroot, version, ("scene",))["scene"]
        check_records(_version_dir(dataroot, version) / "scene.json", scene_table, "scene")
        by_name = {s["name"]: s for s in scene_table}
        missing = [n for n in names if n not in by_name]
        if missing:
            raise InputError(f"split {split!r}: {len(missing)} of its {len(names)} scenes are not in "
                             f"{Path(dataroot) / version / 'scene.json'} (e.g. {', '.join(missing[:5])})")
        self.scenes = [by_name[n] for n in names]
        self.with_gt = with_gt
        self._idx = _build_index(dataroot, version, self.scenes, with_gt)

    def scene_sizes(self) -> list[tuple[str, int]]:
        """(name, samples) of every scene of the split, in tracking order."""
        counts: dict[str, int] = defaultdict(int)
        for s in self._idx.sample.values():
            counts[s["scene_token"]] += 1
        return [(s["name"], counts[s["token"]]) for s in self.scenes]

    def frames(self, detections: Mapping[str, Detections] | None, *, load_points: bool = False, sweeps: int = 0,
               only: Collection[int] | None = None) -> Iterator[Frame]:
        """The key frames (see :func:`iter_frames`); ``only``: of these scenes (positions in :attr:`scenes`)."""
        _check_sweeps(sweeps)
        scenes = self.scenes if only is None else [self.scenes[i] for i in sorted(only)]
        return _frames(self._idx, scenes, detections, load_points, sweeps, self.with_gt)


def _frames(idx: _Index, scenes: list[dict], detections: Mapping[str, Detections] | None,
            load_points: bool, sweeps: int, with_gt: bool) -> Iterator[Frame]:
    for scene in scenes:
        token, index, seen = scene["first_sample_token"], 0, set()
        while token:
            if token in seen:
                raise InputError(f"scene {scene['name']!r}: sample chain loops at {token}")
            seen.add(token)
            sample = idx.sample.get(token)
            if sample is None or sample["scene_token"] != scene["token"]:
                raise InputError(f"scene {scene['name']!r}: sample {token} in its chain is missing or of another scene")
            sd_token = idx.key_sd.get(token)
            if sd_token is None:
                raise InputError(f"sample {token} (scene {scene['name']!r}) has no {CHANNEL} key-frame sample_data")
            sd = idx.lidar_sd[sd_token]
            global_T_ego, lidar_pose = _poses(idx, sd)
            dets = detections.get(token) if detections is not None else None
            yield Frame(
                scene=scene["name"], index=index, timestamp=sd["timestamp"] * 1e-6, token=token,
                ego_pose=global_T_ego, lidar_pose=lidar_pose,
                detections=dets if dets is not None else Detections.empty(),
                points=_points(idx, sd, lidar_pose, sweeps) if load_points else None,
                gt=_ground_truth(idx, token) if with_gt else None,
                extras={"lidar_token": sd_token, "has_detections": dets is not None},
            )
            token, index = sample["next"], index + 1

"""Reader for the per-line KITTI-style detection text used by AB3DMOT, camera <-> Z-up boxes, and the
KITTI tracking label / results format (space separated; bottom of this module).

One box per line, comma separated, 15 fields::

    frame,type,x1,y1,x2,y2,score,h,w,l,x,y,z,rot_y,alpha

``frame`` and ``type`` are integers; the rest are reals (``x1..y2`` the image box,
``-1`` when absent; ``alpha = -10`` when unknown). Geometry is in a KITTI camera
frame: x right, y down, z forward; ``(x, y, z)`` is the *bottom* centre of the box;
``rot_y`` rotates about +y and ``rot_y = 0`` means the box's length axis points
along camera +x. The numeric ``type`` is source specific: see
:data:`CENTERPOINT_NUSCENES_TYPES` and :data:`AB3DMOT_KITTI_TYPES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from immmot.errors import InputError
from immmot.state import wrap_angle

FIELDS: tuple[str, ...] = (
    "frame", "type", "x1", "y1", "x2", "y2", "score", "h", "w", "l", "x", "y", "z", "rot_y", "alpha",
)
N_FIELDS = len(FIELDS)
_INT_FIELDS = (0, 1)

CENTERPOINT_NUSCENES_TYPES: dict[int, str] = {
    1: "pedestrian", 2: "car", 3: "bicycle", 4: "motorcycle", 5: "bus", 6: "trailer", 7: "truck",
    8: "construction_vehicle", 9: "barrier", 10: "traffic_cone",
}
"""``type`` codes of the nuScenes CenterPoint files (names: nuScenes detection classes)."""

AB3DMOT_KITTI_TYPES: dict[int, str] = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
"""``type`` codes of AB3DMOT's KITTI detection files."""


@dataclass(frozen=True, slots=True)
class KittiBoxes:
    """Struct-of-arrays of N boxes (one source line each)."""

    frame: np.ndarray  # (N,) int64
    type: np.ndarray  # (N,) int64
    bbox2d: np.ndarray  # (N, 4) x1, y1, x2, y2 (pixels; -1 when absent)
    score: np.ndarray  # (N,)
    h: np.ndarray  # (N,)
    w: np.ndarray  # (N,)
    l: np.ndarray  # (N,)  # noqa: E741 (KITTI's own name)
    x: np.ndarray  # (N,) camera frame, bottom centre
    y: np.ndarray  # (N,)
    z: np.ndarray  # (N,)
    rot_y: np.ndarray  # (N,)
    alpha: np.ndarray  # (N,)
    line: np.ndarray  # (N,) int64 1-based source line number (for messages)

    def __len__(self) -> int:
        return len(self.score)

    @staticmethod
    def from_table(table: np.ndarray, line: np.ndarray) -> KittiBoxes:
        """Build from an (N, 15) float table in :data:`FIELDS` order."""
        t = np.asarray(table, dtype=np.float64).reshape(-1, N_FIELDS)
        c = {name: t[:, i] for i, name in enumerate(FIELDS)}
        return KittiBoxes(
            frame=t[:, 0].astype(np.int64), type=t[:, 1].astype(np.int64), bbox2d=t[:, 2:6].copy(),
            score=c["score"].copy(), h=c["h"].copy(), w=c["w"].copy(), l=c["l"].copy(),
            x=c["x"].copy(), y=c["y"].copy(), z=c["z"].copy(), rot_y=c["rot_y"].copy(),
            alpha=c["alpha"].copy(), line=np.asarray(line, dtype=np.int64).copy(),
        )

    def take(self, idx: np.ndarray) -> KittiBoxes:
        """Rows ``idx`` (indices or boolean mask)."""
        return KittiBoxes(**{f: getattr(self, f)[idx] for f in self.__dataclass_fields__})

    def boxes_zup(self) -> np.ndarray:
        """(N, 7) boxes ``x, y, z, w, l, h, yaw`` in the Z-up frame (see :func:`camera_to_zup`)."""
        return camera_to_zup(self.h, self.w, self.l, self.x, self.y, self.z, self.rot_y)


def _field_error(path: Path, lineno: int, col: int, raw: str, why: str) -> InputError:
    return InputError(f"{path}: line {lineno}: field {FIELDS[col]!r} (column {col + 1}): {why}: {raw.strip()!r}")


def _parse_line(path: Path, lineno: int, text: str) -> list[float]:
    """Parse one line, raising :class:`InputError` naming file, line and field."""
    parts = text.split(",")
    if len(parts) != N_FIELDS:
        raise InputError(
            f"{path}: line {lineno}: expected {N_FIELDS} comma-separated fields "
            f"({','.join(FIELDS)}), got {len(parts)}"
        )
    out: list[float] = []
    for col, raw in enumerate(parts):
        try:
            v = float(raw)
        except ValueError:
            raise _field_error(path, lineno, col, raw, "not a number") from None
        if not np.isfinite(v):
            raise _field_error(path, lineno, col, raw, "not finite")
        if col in _INT_FIELDS and v != round(v):
            raise _field_error(path, lineno, col, raw, "not an integer")
        if col == 0 and v < 0:
            raise _field_error(path, lineno, col, raw, "negative frame index")
        out.append(v)
    return out


def read_kitti_txt_table(path: str | Path) -> KittiBoxes:
    """All boxes of a file, in file order. Blank lines are skipped."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"{p}: detection file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read ({exc})") from None
    rows: list[list[str]] = []
    lines: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        parts = raw.split(",")
        if len(parts) != N_FIELDS:
            _parse_line(p, lineno, raw)  # raises with the field count
        rows.append(parts)
        lines.append(lineno)
    try:  # fast path: numpy parses every field at once
        table = np.array(rows, dtype=np.float64).reshape(-1, N_FIELDS)
        ok = np.isfinite(table).all(axis=1)
        ok &= (table[:, list(_INT_FIELDS)] == np.round(table[:, list(_INT_FIELDS)])).all(axis=1) & (table[:, 0] >= 0)
    except ValueError:
        ok = None
    if ok is None or not ok.all():  # slow path, line by line: raises naming the first bad line and field
        table = np.array([_parse_line(p, lineno, ",".join(parts)) for parts, lineno in zip(rows, lines)],
                         dtype=np.float64).reshape(-1, N_FIELDS)
    return KittiBoxes.from_table(table, np.array(lines, dtype=np.int64))


def read_kitti_txt(path: str | Path) -> dict[int, KittiBoxes]:
    """Boxes grouped by frame, keys ascending; frames without boxes are absent."""
    allb = read_kitti_txt_table(path)
    if len(allb) == 0:
        return {}
    order = np.argsort(allb.frame, kind="stable")
    frames, starts = np.unique(allb.frame[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    return {int(f): allb.take(order[s:e]) for f, s, e in zip(frames, starts, ends)}


# Camera (KITTI) -> Z-up (x forward, y left, z up):
#   X = z_cam,  Y = -x_cam,  Z = -y_cam.
# Box centre: the camera location is the bottom centre and "up" is -y_cam, so the
# geometric centre is y_cam - h/2, i.e. Z = -y_cam + h/2.
# Heading: KITTI corners are R_y(rot_y) @ (l/2, 0, 0)..., with
#   R_y = [[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]],
# so the length axis is d_cam = (cos r, 0, -sin r). In Z-up, d = (-sin r, -cos r, 0)
# and yaw = atan2(-cos r, -sin r) = -r - pi/2 (check: r = 0 -> yaw = -pi/2, the
# object points to the camera's right = -Y). Inverse: r = -yaw - pi/2.


def camera_to_zup(h: np.ndarray, w: np.ndarray, l: np.ndarray, x: np.ndarray, y: np.ndarray,  # noqa: E741
                  z: np.ndarray, rot_y: np.ndarray) -> np.ndarray:
    """KITTI camera boxes -> (N, 7) ``x, y, z, w, l, h, yaw`` (Z-up, geometric centre, yaw wrapped)."""
    h, w, l, x, y, z, rot_y = (np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (h, w, l, x, y, z, rot_y))
    return np.stack([z, -x, -y + 0.5 * h, w, l, h, wrap_angle(-rot_y - 0.5 * np.pi)], axis=1)


def zup_to_camera(boxes: np.ndarray) -> tuple[np.ndarray, ...]:
    """Inverse of :func:`camera_to_zup`: (N, 7) boxes -> ``(h, w, l, x, y, z, rot_y)`` (rot_y wrapped)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    X, Y, Z, w, l, h, yaw = b.T  # noqa: E741
    return h.copy(), w.copy(), l.copy(), -Y, -(Z - 0.5 * h), X.copy(), wrap_angle(-yaw - 0.5 * np.pi)


# ----------------------------------------------------------------------------- KITTI tracking labels / results
#
# Space separated, one object per line (KITTI tracking devkit):
#
#     frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rot_y [score]
#
# 17 fields in label files (``label_02/<seq>.txt``), 18 in results (the score last). Frames
# are 0-based; ``DontCare`` regions have ``track_id = -1`` and dummy 3D fields (-1000 / -10).

TRACKING_FIELDS: tuple[str, ...] = (
    "frame", "track_id", "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2",
    "h", "w", "l", "x", "y", "z", "rot_y", "score",
)
KITTI_TYPES: tuple[str, ...] = (
    "Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare", "Person",
)
"""Object types of KITTI labels (the tracking labels spell a sitting person ``Person``, the object
benchmark's ``Person_sitting``: both are read, and the evaluation ignores both for Pedestrian)."""


@dataclass(frozen=True, slots=True)
class KittiObjects:
    """Objects of one tracking label / results file (N rows, file order)."""

    frame: np.ndarray  # (N,) int64
    track_id: np.ndarray  # (N,) int64 (-1 for DontCare)
    type: np.ndarray  # (N,) str
    truncated: np.ndarray  # (N,) float
    occluded: np.ndarray  # (N,) int64
    alpha: np.ndarray  # (N,)
    bbox2d: np.ndarray  # (N, 4) x1, y1, x2, y2
    h: np.ndarray
    w: np.ndarray
    l: np.ndarray  # noqa: E741
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    rot_y: np.ndarray
    score: np.ndarray  # (N,) nan in label files
    line: np.ndarray  # (N,) 1-based source line

    def __len__(self) -> int:
        return len(self.frame)

    def take(self, idx: np.ndarray) -> KittiObjects:
        return KittiObjects(**{f: getattr(self, f)[idx] for f in self.__dataclass_fields__})

    def boxes_zup(self) -> np.ndarray:
        return camera_to_zup(self.h, self.w, self.l, self.x, self.y, self.z, self.rot_y)


def read_kitti_tracking(path: str | Path, *, results: bool = False, what: str = "label") -> KittiObjects:
    """Read a KITTI tracking label file (17 fields; 18 accepted) or a results file (``results``: 18).

    Raises :class:`InputError` naming the file, the line and the field (count, number, type)."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"{p}: {what} file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read ({exc})") from None
    counts = (18,) if results else (17, 18)
    rows: list[list[float]] = []
    types: list[str] = []
    lines: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) not in counts:
            want = " or ".join(map(str, counts))
            raise InputError(f"{p}: line {lineno}: expected {want} space-separated fields "
                             f"({' '.join(TRACKING_FIELDS[:max(counts)])}), got {len(parts)}")
        if parts[2] not in KITTI_TYPES:
            raise InputError(f"{p}: line {lineno}: field 'type' (column 3): unknown type {parts[2]!r} "
                             f"(expected one of {', '.join(KITTI_TYPES)})")
        vals = []
        for col, v in enumerate(parts):
            if col == 2:
                continue
            try:
                f = float(v)
            except ValueError:
                raise InputError(f"{p}: line {lineno}: field {TRACKING_FIELDS[col]!r} (column {col + 1}): "
                                 f"not a number: {v!r}") from None
            if not np.isfinite(f) or (col in (0, 1, 4) and f != round(f)):
                raise InputError(f"{p}: line {lineno}: field {TRACKING_FIELDS[col]!r} (column {col + 1}): "
                                 f"not {'an integer' if col in (0, 1, 4) else 'finite'}: {v!r}")
            if col == 0 and f < 0:
                raise InputError(f"{p}: line {lineno}: field 'frame' (column 1): negative frame index: {v!r}")
            vals.append(f)
        if len(vals) == 16:
            vals.append(np.nan)
        rows.append(vals)
        types.append(parts[2])
        lines.append(lineno)
    t = np.array(rows, dtype=np.float64).reshape(-1, 17)
    return KittiObjects(
        frame=t[:, 0].astype(np.int64), track_id=t[:, 1].astype(np.int64), type=np.array(types, dtype=object),
        truncated=t[:, 2].copy(), occluded=t[:, 3].astype(np.int64), alpha=t[:, 4].copy(), bbox2d=t[:, 5:9].copy(),
        h=t[:, 9].copy(), w=t[:, 10].copy(), l=t[:, 11].copy(), x=t[:, 12].copy(), y=t[:, 13].copy(),
        z=t[:, 14].copy(), rot_y=t[:, 15].copy(), score=t[:, 16].copy(), line=np.array(lines, dtype=np.int64),
    )


def format_tracking_line(frame: int, track_id: int, type_: str, alpha: float, bbox2d, h: float, w: float,
                         l: float, x: float, y: float, z: float, rot_y: float, score: float,  # noqa: E741
                         truncated: int = -1, occluded: int = -1) -> str:
    """One line of a KITTI tracking results file (18 space-separated fields; unknown truncation and
    occlusion written as -1)."""
    x1, y1, x2, y2 = bbox2d
    return (f"{frame} {track_id} {type_} {truncated} {occluded} {alpha:.6f} {x1:.4f} {y1:.4f} {x2:.4f} {y2:.4f} "
            f"{h:.4f} {w:.4f} {l:.4f} {x:.4f} {y:.4f} {z:.4f} {rot_y:.6f} {score:.6f}")

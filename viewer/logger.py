"""RerunSink: streams the tracker's FrameReports into a Rerun recording (file and/or live viewer).

Layout and timelines: see :mod:`viewer.entities` (the documented, stable tree); the layout
the viewer opens with: :mod:`viewer.blueprint`; colours: :mod:`viewer.style`.

Data flow, one way: :meth:`RerunSink.on_frame` queues the (immutable) report; every
``batch_frames`` frames (20 for files, 1 when streaming live) :meth:`RerunSink._flush_frames`
concatenates the batch once (:class:`_Batch`), runs the per-frame bookkeeping that carries
state from frame to frame (display-only ground-truth matching, hit counts, lifecycle events:
:meth:`RerunSink._frame_records`), then each stream is converted and sent by its own
``log_<stream>`` function with one ``send_columns`` call per entity built straight from numpy
buffers (:mod:`viewer._arrow`). At the end of a scene the per-track series, life stories
(:mod:`viewer.story`), focus copies and the error index are sent, one call per track and
series, sliced from one Arrow array per scene.

Scenes: one recording holds the whole run; scenes follow one another on the ``frame``
timeline (key frames numbered across the run) and on ``time``. Why not one recording per
scene by default: .rrd files end with a footer and cannot be concatenated, and merging
per-scene files at the end holds all the data in memory; why not one timeline per scene:
Rerun keeps the footer's chunk index in memory until the file is closed and it grows with
chunks x timelines (10-30 MB per scene with a timeline per scene). ``per_scene=True``
writes one file per scene instead.

Cost: the LiDAR sweep is decimated on a voxel grid for display (:func:`voxel_keep`: points at
object height on a fine grid, ground points and points above the objects on coarse ones) and
drawn in two flat colours without a per-point colour array; ``points="full"`` keeps every
point coloured by height. Per-model and fused predictions, and unreported tracks, are drawn
for established tracks only (confirmed or promoted, or matched to 2 detections: the one-hit
tracks of false detections are most of the boxes and their predictions say nothing); trails
and velocity arrows for reported tracks. The per-track series and stories go to a file of
their own (:func:`viewer._common.series_file`). Measured figures: ``benchmarks/bench_viewer.py``,
``benchmarks/bench_web_viewer.py`` and docs/bench.

Memory: nothing accumulates beyond one batch of frames and one scene's per-track records,
except Rerun's index of the chunks written, kept for the file's footer (``footer=False``
for very long runs). At every scene end the allocator returns freed memory to the system
(glibc ``malloc_trim``: Rerun's writer threads free what the logging thread allocated).

Robustness: a Ctrl-C (and a SIGTERM or SIGHUP the CLI turns into one) arriving while the sink
works is held until it is done (then raised as usual), so a batch is never half sent;
:meth:`RerunSink.close` (which ``run_tracker`` calls also on Ctrl-C and on errors) sends
whatever is queued, flushes and closes the file, which then has its footer, passes ``rerun rrd
verify`` and holds every frame handed to :meth:`RerunSink.on_frame`. Per-scene files are written
under a hidden temporary name and get their own name once closed with their footer. Rerun's
file writer fails quietly (a full disk, a file size limit: a Rust ERROR line, and logging goes
on), so after every batch the sink asks the filesystem whether the files still grow
(:class:`viewer._common.FileWatch`) and stops the run at once with an
:class:`immmot.io.atomic.OutputError` naming the file and the reason.
"""

from __future__ import annotations

import collections
import contextlib
import os
import sys
import threading
import time
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import rerun as rr

from immmot.classes import TRACKING_CLASSES
from immmot.errors import InputError
from immmot.io.atomic import OutputError, place, temp_name
from immmot.report import DET_INVALID, DET_KEPT, DET_NMS, DET_SCORE_FILTER, FrameReport
from immmot.state import MODEL_NAMES
from viewer import _arrow as A
from viewer import entities as E
from viewer import style as S
from viewer._common import reserve_file as _reserve_file
from viewer._common import reserve_folder as _reserve_folder
from viewer._common import KEY_FRAME_HZ, FileWatch, point_mode, scene_file, series_file
from viewer._common import sigint_deferred as _sigint_deferred
from viewer.blueprint import default_blueprint
from viewer.gt_match import GT_FN, GT_TP, GTMatch, GTMatcher
from viewer.story import TrackLife, runs_of, story_markdown

DEFAULT_GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"

_F32 = np.float32
VOXEL_GROUND_M = 3.0  # grid of the ground points kept for display
VOXEL_BAND_M = 0.3  # grid of the points at object height: where detections and tracks are judged
VOXEL_HIGH_M = 1.2  # grid of the points above OBJECT_TOP_M (buildings, trees: context only)
GROUND_BAND_M = 0.3  # points less than this above the ego's ground level are ground
OBJECT_TOP_M = 3.0  # top of the object band above the ground


def grpc_url(connect: str) -> str:
    """Accept a full ``rerun+http://host:port/proxy`` URL, ``host:port`` or a bare port."""
    c = str(connect).strip()
    if not c:
        return DEFAULT_GRPC_URL
    if c.isdigit():
        return f"rerun+http://127.0.0.1:{c}/proxy"
    if "://" not in c:
        return f"rerun+http://{c}/proxy"
    if not c.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise InputError(f"--connect {c}: the URL scheme must be rerun://, rerun+http:// or rerun+https://")
    return c


def _heap_trimmer() -> Callable[[], None]:
    """glibc's ``malloc_trim(0)``, or a no-op elsewhere.

    Rerun encodes and writes on its own threads, which free the buffers the logging thread
    allocated; with glibc's per-thread arenas the freed memory stays mapped and RSS grows
    with every scene although nothing is held. Returning it at every scene end keeps the
    RSS flat.
    """
    if not sys.platform.startswith("linux"):
        return lambda: None
    try:
        import ctypes

        fn = ctypes.CDLL("libc.so.6").malloc_trim
        fn.argtypes = [ctypes.c_size_t]
        return lambda: fn(0) and None
    except (OSError, AttributeError):
        return lambda: None


_trim_heap = _heap_trimmer()
TRIM_EVERY_BATCHES = 20  # also within long scenes

FLUSH_STEP_SECONDS = 2.0  # a file's final flush waits in steps of this, watching the file between them
FAILED_GRACE_SECONDS = 1.0  # after a failed write: time for Rerun's writer thread to end before the streams go
RELEASE_TIMEOUT_SECONDS = 10.0


@contextlib.contextmanager
def _rerun_writing(path: Path):
    """Rerun's refusal to create or start a file (``RuntimeError``: "Failed to create file ...",
    "No space left on device") as an :class:`OutputError` naming ``path``."""
    try:
        yield
    except OSError as exc:
        raise OutputError(path, exc.strerror or str(exc), "recording") from None
    except RuntimeError as exc:
        raise OutputError(path, str(exc), "recording") from None


def _release_failed(streams: list) -> None:
    """Let go of streams whose file writer failed, without ever waiting forever.

    Rerun's ``disconnect`` flushes first, and a flush issued while the writer thread is still
    dying can wait forever; so the writer gets a moment to end, each stream is disconnected on a
    daemon thread, and a stream still stuck after a timeout is left behind, with Rerun's exit-time
    flush of every stream turned off (the process would hang at exit on it)."""
    if not streams:
        return
    time.sleep(FAILED_GRACE_SECONDS)
    stuck = False
    for r in streams:
        t = threading.Thread(target=r.disconnect, name="rerun-release", daemon=True)
        t.start()
        t.join(RELEASE_TIMEOUT_SECONDS)
        stuck = stuck or t.is_alive()
    if stuck:
        rr.unregister_shutdown()


def check_listening(url: str, timeout: float = 1.5) -> None:
    """Raise InputError unless something accepts TCP connections at the gRPC URL's host:port."""
    import socket
    import urllib.parse

    u = urllib.parse.urlsplit(url.replace("rerun+", "", 1).replace("rerun://", "https://", 1))
    host = u.hostname or "127.0.0.1"
    port = u.port or (443 if u.scheme == "https" else 9876)
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError:
        raise InputError(f"--connect {url}: no Rerun viewer is listening at {host}:{port}; start one first "
                         f"(`rerun`, or `rerun --serve-web --bind 127.0.0.1` for a browser)") from None


# ---------------------------------------------------------------------------------------- small converters


def _box_columns(boxes: np.ndarray, lengths: np.ndarray | A.pa.Array) -> list[A.Column]:
    """(n, 7) cx cy cz w l h yaw -> centres, half sizes (box x along l), quaternions about z."""
    b = np.asarray(boxes, np.float64).reshape(-1, 7)
    off = lengths if isinstance(lengths, A.pa.Array) else A.offsets_of(lengths)
    half = 0.5 * b[:, [4, 3, 5]]
    q = np.zeros((len(b), 4), _F32)
    q[:, 2] = np.sin(0.5 * b[:, 6])
    q[:, 3] = np.cos(0.5 * b[:, 6])
    return [A.listed(A.BOXES["centers"], A.fixed(b[:, :3], A.VEC3), off),
            A.listed(A.BOXES["half_sizes"], A.fixed(half, A.VEC3), off),
            A.listed(A.BOXES["quaternions"], A.fixed(q, A.VEC4), off)]


def _counts(frame_of: np.ndarray, K: int) -> np.ndarray:
    return np.bincount(frame_of, minlength=K).astype(np.int32)


def _track_runs(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and ends (exclusive) of the runs of equal ids in an id-sorted array: one run per track."""
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    return starts, np.r_[starts[1:], len(ids)]


def _cat(arrays: list[np.ndarray], shape_tail: tuple[int, ...] = (), dtype=np.float64) -> np.ndarray:
    arrays = [a for a in arrays if len(a)]
    if not arrays:
        return np.zeros((0, *shape_tail), dtype)
    return np.concatenate(arrays)


_SCORE_TXT = [f"{k / 100:.2f}" for k in range(101)] + ["?"]  # scores as text without per-value formatting


def _score_idx(scores: np.ndarray) -> list[int]:
    """Index into _SCORE_TXT (2 decimals; '?' for NaN or out of [0, 1])."""
    s = np.asarray(scores, np.float64)
    k = np.rint(s * 100.0)
    k = np.where(np.isfinite(k) & (k >= 0) & (k <= 100), k, 101)
    return k.astype(np.int64).tolist()


def _score_labels(raw: np.ndarray, dbse: np.ndarray) -> list[str]:
    t = _SCORE_TXT
    return [f"{t[a]} -> {t[b]}" for a, b in zip(_score_idx(raw), _score_idx(dbse))]


def voxel_keep(xyz: np.ndarray, size: float | np.ndarray, band: np.ndarray | None = None) -> np.ndarray:
    """Rows of ``xyz`` (n, 3) keeping the first point of every occupied voxel (edge ``size``, or a
    size per point), voxels of different ``band`` values never merged.

    Voxel indices are packed into one int64 key (20 bits per axis: +-0.5 M voxels, 150 km at
    0.3 m, ample for a city frame; 2 bits of band) and deduplicated with one sort.
    """
    if not len(xyz):
        return np.zeros(0, np.int64)
    inv = (1.0 / np.asarray(size, np.float32)).astype(np.float32)
    k = np.floor(np.multiply(xyz, inv[:, None] if inv.ndim else inv, dtype=np.float32)).astype(np.int64)
    k &= 0xFFFFF
    key = (k[:, 0] << 40) | (k[:, 1] << 20) | k[:, 2]
    if band is not None:
        key |= band.astype(np.int64) << 60
    return np.sort(np.unique(key, return_index=True)[1])


def display_points(xyz: np.ndarray, ground_z: float) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a sweep kept for display, and every point's band (0 ground, 1 object height,
    2 above the objects): one point per occupied voxel of its band's grid, in one sort."""
    h = xyz[:, 2] - np.float32(ground_z)
    band = (h >= GROUND_BAND_M).astype(np.int8) + (h >= OBJECT_TOP_M).astype(np.int8)
    sizes = np.array([VOXEL_GROUND_M, VOXEL_BAND_M, VOXEL_HIGH_M], np.float32)[band]
    return voxel_keep(xyz, sizes, band), band


def _profile_start(acc: dict[str, float] | None) -> Callable[[str], None]:
    """Optional CPU-time breakdown of the batch sends (``RerunSink.profile = {}`` to collect, ms totals)."""
    if acc is None:
        return lambda name: None
    state = {"t": time.thread_time(), "name": None}

    def mark(name: str) -> None:
        now = time.thread_time()
        if state["name"] is not None:
            acc[state["name"]] = acc.get(state["name"], 0.0) + 1e3 * (now - state["t"])
        state["t"], state["name"] = now, name

    return mark


# ---------------------------------------------------------------------------------------- per-frame records


@dataclass(slots=True)
class _Row:
    """One frame: the report until its batch is sent, then only what the scene's series need."""

    frame_no: int
    timestamp: float
    report: FrameReport | None
    # filled when the batch is sent (per live track of the frame)
    ids: np.ndarray | None = None
    labels: np.ndarray | None = None
    mu: np.ndarray | None = None
    score: np.ndarray | None = None
    status: np.ndarray | None = None
    reported: np.ndarray | None = None
    det_raw: np.ndarray | None = None
    det_dbse: np.ndarray | None = None
    matched: np.ndarray | None = None
    loglik: np.ndarray | None = None  # (T', M) per-model log-likelihood of the matched detection
    xy: np.ndarray | None = None  # (T', 2) track centres
    gt_inst: list[str] | None = None  # per track: matched ground-truth instance, "" if none
    gt_yaw: np.ndarray | None = None  # per track: yaw of the matched ground-truth box, nan if none
    # ground truth of the frame (display matching): instances, status, centres
    g_inst: list[str] | None = None
    g_status: np.ndarray | None = None
    g_xy: np.ndarray | None = None
    has_gt: bool = False


@dataclass(slots=True)
class _Scene:
    name: str
    first_frame: int
    rows: list[_Row] = field(default_factory=list)
    flushed: int = 0  # rows[:flushed] are sent (per-frame entities)
    died: dict[int, tuple[int, str, np.ndarray]] = field(default_factory=dict)  # id -> (frame, reason, xy)
    events: dict[int, list[tuple[int, str, str]]] = field(default_factory=lambda: collections.defaultdict(list))
    id_switches: list[tuple[int, str, int, int, float, float]] = field(default_factory=list)
    # (frame, gt instance, new track, old track, x, y)
    status_names: tuple[str, ...] = ()


@dataclass(slots=True)
class _Batch:
    """The frames of one batch, concatenated once for every ``log_<stream>`` function."""

    rows: list[_Row]
    reps: list[FrameReport]
    idx: list[A.Time]  # the batch's timeline columns
    poses: np.ndarray  # (K, 4, 4)
    # detections (all raw detections of the batch)
    nd: np.ndarray
    d_frame: np.ndarray
    d_box: np.ndarray
    d_lab: np.ndarray
    d_reason: np.ndarray
    d_raw: np.ndarray
    d_dbse: np.ndarray
    d_off: np.ndarray
    # predictions (tracks alive before the update)
    npred: np.ndarray
    p_box: np.ndarray
    p_off: np.ndarray
    # tracks after the update
    nt: np.ndarray
    t_ids: np.ndarray
    t_lab: np.ndarray
    t_box: np.ndarray
    t_out: np.ndarray  # reported this frame
    t_coast: np.ndarray  # reported without a detection this frame (the box is the prediction)
    t_active: np.ndarray
    t_start: np.ndarray

    @property
    def K(self) -> int:
        return len(self.rows)


def _make_batch(rows: list[_Row], idx: list[A.Time]) -> _Batch:
    reps = [r.report for r in rows]
    dets = [p.frame.detections for p in reps]
    nd = np.array([len(d) for d in dets])
    npred = np.array([len(p.pred_id) for p in reps])
    nt = np.array([len(p.track_id) for p in reps])
    t_status = _cat([p.track_status for p in reps], (), np.int8)
    names = reps[-1].status_names
    return _Batch(
        rows=rows, reps=reps, idx=idx, poses=np.stack([np.asarray(p.frame.ego_pose, np.float64) for p in reps]),
        nd=nd, d_frame=np.repeat(np.arange(len(rows)), nd), d_box=_cat([d.boxes for d in dets], (7,)),
        d_lab=_cat([d.label for d in dets], (), np.int64), d_reason=_cat([p.det_reason for p in reps], (), np.int8),
        d_raw=_cat([p.det_score_raw for p in reps]), d_dbse=_cat([p.det_score for p in reps]),
        d_off=np.r_[0, np.cumsum(nd)],
        npred=npred, p_box=_cat([p.pred_box for p in reps], (7,)),
        p_off=np.r_[0, np.cumsum(npred)],
        nt=nt, t_ids=_cat([p.track_id for p in reps], (), np.int64), t_lab=_cat([p.track_label for p in reps], (), np.int64),
        t_box=_cat([p.track_box for p in reps], (7,)), t_out=_cat([p.track_output for p in reps], (), bool),
        t_coast=_cat([p.track_output_coasted for p in reps], (), bool),
        t_active=t_status == (names.index("active") if "active" in names else 1), t_start=np.r_[0, np.cumsum(nt)],
    )


# ---------------------------------------------------------------------------------------- one stream each

Send = Callable[..., None]


def log_ego(send: Send, b: _Batch) -> None:
    """``world/ego``: the ego pose of every frame (global_T_ego)."""
    K = b.K
    send(E.EGO, indexes=b.idx, columns=[
        A.uniform(A.TRANSFORM["translation"], A.fixed(b.poses[:, :3, 3], A.VEC3), 1, K),
        A.uniform(A.TRANSFORM["mat3x3"], A.fixed(b.poses[:, :3, :3].transpose(0, 2, 1).reshape(K, 9), A.MAT3), 1, K)])


def log_lidar(send: Send, b: _Batch, mode: str) -> None:
    """``world/lidar`` (+ ``world/lidar/ground``): the sweep, decimated for display or in full."""
    clouds = [p.frame.points for p in b.reps]
    if mode == "full":
        n = np.array([0 if c is None else len(c) for c in clouds], np.int32)
        xyz = np.empty((int(n.sum()), 3), _F32)
        col = np.empty(len(xyz), np.uint32)
        a = 0
        for c, ln, gz in zip(clouds, n.tolist(), b.poses[:, 2, 3].tolist()):
            if ln:
                xyz[a:a + ln] = c[:, :3]  # one strided copy per cloud, straight into the batch buffer
                col[a:a + ln] = S.height_colors(xyz[a:a + ln, 2], gz)
                a += ln
        send(E.LIDAR, indexes=b.idx, columns=[A.listed(A.POINTS["positions"], A.fixed(xyz, A.VEC3), n),
                                              A.listed(A.POINTS["colors"], A.colors(col), n)])
        return
    above, ground = [], []
    for c, gz in zip(clouds, b.poses[:, 2, 3].tolist()):
        if c is None or not len(c):
            above.append(np.zeros((0, 3), _F32))
            ground.append(np.zeros((0, 3), _F32))
            continue
        xyz = np.asarray(c[:, :3], _F32)
        keep, band = display_points(xyz, gz)
        ground_row = band[keep] == 0
        above.append(xyz[keep[~ground_row]])
        ground.append(xyz[keep[ground_row]])
    for path, parts in ((E.LIDAR, above), (E.LIDAR_GROUND, ground)):
        n = np.array([len(p) for p in parts], np.int32)
        send(path, indexes=b.idx, columns=[A.listed(A.POINTS["positions"], A.fixed(_cat(parts, (3,), _F32), A.VEC3), n)])


def log_detections(send: Send, b: _Batch) -> None:
    """``world/detections/{kept,filtered,suppressed}``: raw detections by preprocessing outcome."""
    for path, code in ((E.DET_KEPT, DET_KEPT), (E.DET_FILTERED, DET_SCORE_FILTER), (E.DET_SUPPRESSED, DET_NMS)):
        sel = np.flatnonzero(b.d_reason == code)
        ln = _counts(b.d_frame[sel], b.K)
        send(path, indexes=b.idx, columns=[
            *_box_columns(b.d_box[sel], ln), A.listed(A.BOXES["class_ids"], A.u16(b.d_lab[sel]), ln),
            A.listed(A.BOXES["labels"], A.utf8(_score_labels(b.d_raw[sel], b.d_dbse[sel])), ln)])


def log_predictions(send: Send, b: _Batch, keep: np.ndarray, model_names: tuple[str, ...] | None) -> None:
    """``world/predictions/fused`` and (``model_names``) one ghost entity per model, for the ``keep`` rows."""
    p_frame = np.repeat(np.arange(b.K), b.npred)
    sel = np.flatnonzero(keep)
    ln = _counts(p_frame[sel], b.K)
    send(E.PRED_FUSED, indexes=b.idx, columns=_box_columns(b.p_box[sel], ln))
    if model_names is None:
        return
    M = len(model_names)
    pm_box = _cat([p.pred_model_box for p in b.reps], (M, 7))
    pm_mask = _cat([p.model_mask for p in b.reps], (M,), bool) & keep[:, None]
    for m, name in enumerate(model_names):
        s = np.flatnonzero(pm_mask[:, m])
        send(E.pred_model(name), indexes=b.idx, columns=_box_columns(pm_box[s, m], _counts(p_frame[s], b.K)))


def _id_labels(ids: np.ndarray) -> list[str]:
    return [str(i) for i in ids.tolist()]


def log_tracks(send: Send, b: _Batch, established: np.ndarray) -> None:
    """``world/tracks`` (reported, labelled with the id), ``world/tracks/unreported`` (the ``established``
    ones: confirmed, or matched to 2 detections) and the velocity arrows of the reported tracks."""
    t_frame = np.repeat(np.arange(b.K), b.nt)
    for path, sel in ((E.TRACKS_3D, b.t_out), (E.TRACKS_UNREPORTED, ~b.t_out & established)):
        rows = np.flatnonzero(sel)
        off = A.offsets_of(_counts(t_frame[rows], b.K))
        # reported boxes drawn thinner while coasted (no detection this frame: the box is the prediction)
        radii = [A.listed(A.BOXES["radii"], A.pa_f32(np.where(b.t_coast[rows], 0.04, 0.1)), off)] \
            if path == E.TRACKS_3D else []
        send(path, indexes=b.idx, columns=[
            *_box_columns(b.t_box[rows], off), A.listed(A.BOXES["class_ids"], A.u16(b.t_lab[rows]), off),
            A.listed(A.BOXES["labels"], A.utf8(_id_labels(b.t_ids[rows])), off), *radii])
    rows = np.flatnonzero(b.t_out)
    off = A.offsets_of(_counts(t_frame[rows], b.K))
    vel = np.zeros((len(rows), 3), _F32)
    vel[:, :2] = _cat([p.track_velocity for p in b.reps], (2,))[rows]
    send(E.VELOCITY, indexes=b.idx, columns=[
        A.listed(A.ARROWS["origins"], A.fixed(b.t_box[rows, :3], A.VEC3), off),
        A.listed(A.ARROWS["vectors"], A.fixed(vel, A.VEC3), off),
        A.listed(A.ARROWS["colors"], A.colors(S.CLASS_PACKED[b.t_lab[rows]]), off)])


class Trails:
    """``world/tracks/trails``: the last ``length`` centres of every reported track, vectorised.

    The history of the previous ``length - 1`` frames is kept across batches (cleared at each
    scene start). A track is alive on consecutive frames, so in the (id, frame)-sorted rows
    of the history window its previous centres are the rows just before it.
    """

    def __init__(self, length: int) -> None:
        self.length = int(length)
        self.hist: collections.deque = collections.deque(maxlen=self.length - 1)

    def clear(self) -> None:
        self.hist.clear()

    def log(self, send: Send, b: _Batch) -> None:
        K, N = b.K, self.length
        hist = list(self.hist)
        H = len(hist)
        h_n = np.array([len(h[0]) for h in hist] + b.nt.tolist(), np.int64)
        all_ids = np.concatenate([h[0] for h in hist] + [b.t_ids])
        all_lab = np.concatenate([h[1] for h in hist] + [b.t_lab])
        all_c = np.concatenate([h[2] for h in hist] + [np.asarray(b.t_box[:, :3], _F32)])
        all_out = np.concatenate([np.ones(len(h[0]), bool) for h in hist] + [b.t_out])
        fidx = np.repeat(np.arange(H + K), h_n)
        order = np.lexsort((fidx, all_ids))
        ids_s, f_s = all_ids[order], fidx[order]
        n = len(order)
        new = np.ones(n, bool)
        new[1:] = ids_s[1:] != ids_s[:-1]
        grp_start = np.maximum.accumulate(np.where(new, np.arange(n), 0)) if n else np.zeros(0, np.int64)
        p = np.flatnonzero((f_s >= H) & all_out[order])  # trails end at a reported track
        start = np.maximum(grp_start[p], p - (N - 1))
        ln = p - start + 1
        keep = ln >= 2
        p, start, ln = p[keep], start[keep], ln[keep]
        o = np.argsort(f_s[p], kind="stable")
        p, start, ln = p[o], start[o], ln[o]
        tot = int(ln.sum())
        first = np.repeat(np.cumsum(ln) - ln, ln)
        gather = np.repeat(start, ln) + (np.arange(tot) - first)
        pts = all_c[order][gather]
        per_frame = _counts(f_s[p] - H, K)
        send(E.TRAILS, indexes=b.idx, columns=[
            A.listed(A.STRIPS["strips"], A.strips(pts, ln), per_frame),
            A.listed(A.STRIPS["colors"], A.colors(S.CLASS_PACKED[all_lab[order][p]]), per_frame)])
        for f in range(K):  # the last N-1 frames as history for the next batch
            sl = slice(b.t_start[f], b.t_start[f + 1])
            self.hist.append((b.t_ids[sl], b.t_lab[sl], np.asarray(b.t_box[sl, :3], _F32)))


def log_associations(send: Send, b: _Batch) -> None:
    """``world/associations/stage{1,2}``: fused prediction -> matched raw detection."""
    for k in (1, 2):
        pairs = [getattr(p, f"stage{k}").pairs for p in b.reps]
        npairs = np.array([len(x) for x in pairs], np.int32)
        a = _cat([b.p_box[b.p_off[f] + x[:, 0], :3] for f, x in enumerate(pairs)], (3,))
        c = _cat([b.d_box[b.d_off[f] + x[:, 1], :3] for f, x in enumerate(pairs)], (3,))
        pts = np.stack([a, c], axis=1).reshape(-1, 3)
        send(E.association(k), indexes=b.idx,
             columns=[A.listed(A.STRIPS["strips"], A.strips(pts, np.full(len(a), 2, np.int32)), npairs)])


_GT_COLORS = np.array([S.pack1(S.GT_TP_RGB), S.pack1(S.GT_FN_RGB), S.pack1(S.GT_IDSW_RGB)], np.uint32)


def log_ground_truth(send: Send, b: _Batch, matches: list[GTMatch | None]) -> None:
    """``world/gt`` coloured TP / FN / IDSW and ``world/gt/false_positives`` (display-only matching)."""
    g_box, g_col, g_lab, g_txt, n_g = [], [], [], [], np.zeros(b.K, np.int32)
    fp_box, fp_txt, n_fp = [], [], np.zeros(b.K, np.int32)
    for f, (rep, gm) in enumerate(zip(b.reps, matches)):
        if gm is None:
            continue
        g = rep.frame.gt
        g_box.append(g.boxes[gm.gt_rows])
        g_col.append(_GT_COLORS[gm.gt_status])
        g_lab.append(g.label[gm.gt_rows])
        g_txt += [("FN" if s == GT_FN else f"TP {t}" if s == GT_TP else f"IDSW {p} -> {t}")
                  for s, t, p in zip(gm.gt_status.tolist(), gm.gt_track.tolist(), gm.gt_prev_track.tolist())]
        n_g[f] = len(gm.gt_rows)
        out = np.flatnonzero(rep.track_output)
        fp = out[gm.fp_rows]
        fp_box.append(rep.track_box[fp])
        fp_txt += [f"FP {i}" for i in rep.track_id[fp].tolist()]
        n_fp[f] = len(fp)
    z = np.zeros((0, 7))
    send(E.GT, indexes=b.idx, columns=[
        *_box_columns(_cat(g_box, (7,)) if g_box else z, n_g),
        A.listed(A.BOXES["colors"], A.colors(_cat(g_col, (), np.uint32)), n_g),
        A.listed(A.BOXES["class_ids"], A.u16(_cat(g_lab, (), np.int64)), n_g),
        A.listed(A.BOXES["labels"], A.utf8(g_txt), n_g)])
    send(E.GT_FP, indexes=b.idx, columns=[*_box_columns(_cat(fp_box, (7,)) if fp_box else z, n_fp),
                                          A.listed(A.BOXES["labels"], A.utf8(fp_txt), n_fp)])


def log_text(send: Send, b: _Batch, path: str, frames: list[int], texts: list[str], levels: list[str]) -> None:
    """A TextLog entity: one row per text at batch frame ``frames[i]``."""
    if not texts:
        return
    fr = np.array(frames)
    send(path, indexes=[t.take(fr) for t in b.idx],
         columns=[A.uniform(A.TEXTLOG["text"], A.utf8(texts), 1, len(texts)),
                  A.uniform(A.TEXTLOG["level"], A.utf8(levels), 1, len(texts))])


def log_stats(send: Send, b: _Batch, stats: np.ndarray, any_gt: bool) -> None:
    """``stats/*``: one Scalars row per frame and entity (columns in entities' *_SERIES order)."""
    for k, path in enumerate(E.STATS_ENTITIES):
        if path == E.STATS_GT and not any_gt:
            continue
        vals = np.stack(stats[:, k]).astype(np.float64)
        send(path, indexes=b.idx, columns=[A.uniform(A.SCALARS["scalars"], A.pa_f64(vals), vals.shape[1], b.K)])


# ---------------------------------------------------------------------------------------- the sink


class RerunSink:
    """A :class:`immmot.run.Sink` writing a Rerun recording of the tracker's reports.

    ``path``: the ``.rrd`` file to write (missing parent folders are created; an existing
    file is refused unless ``force``). ``connect``: also (or only, with ``path=None``) stream
    live to a running viewer's gRPC proxy (``rerun+http://127.0.0.1:9876/proxy``,
    ``host:port`` or a port). ``points``: ``"voxel"`` (or True, the default: decimated for
    display), ``"full"`` (every point, coloured by height) or ``"none"`` (or False).
    ``ghosts``: include the per-model prediction boxes. ``trail_length``: centres per trail.
    ``batch_frames``: frames per ``send_columns`` batch (default 20 for a file, 1 when
    streaming). ``routine_hits``: a track that dies with fewer matched detections is routine
    (its death goes to ``events/routine`` at DEBUG). ``gt_distance``: centre distance (m) of the display-only
    ground-truth matching. ``frame_rate``: the source's frames per second, for the time
    panel's playback (2 for nuScenes key frames, 10 for KITTI and Argoverse 2).
    ``footer=False``: no footer (chunk index) at the end of the file, for very long runs:
    Rerun keeps that index in memory until the file is closed; the file still loads in the
    viewer and with ``RrdReader(...).stream()``, but ``rerun rrd verify`` wants the footer.

    ``per_scene=True``: ``path`` is a folder and every scene goes to its own recording,
    ``<path>/<scene>.rrd``, closed (footer written, memory returned) when the next scene
    starts. The folder must be new or empty (``force``: its ``.rrd`` files are replaced).
    Files only (no ``connect``). Each file is written under a hidden temporary name and renamed
    once closed with its footer (at the next scene, or at :meth:`close`, an interrupt included);
    a file whose writing failed is removed.

    A write that fails (a full disk, a file size limit) raises
    :class:`immmot.io.atomic.OutputError` at the next batch; :meth:`close` then only releases
    the streams, quietly.

    ``first_frame``: number of the first frame on the ``frame`` timeline (for a recording
    that continues a run, as the writer processes of :mod:`viewer.process_sink` do).
    """

    def __init__(self, path: str | os.PathLike | None, *, app_id: str = "immmot", connect: str | None = None,
                 points: bool | str = True, ghosts: bool = True, force: bool = False, trail_length: int = 10,
                 batch_frames: int | None = None, routine_hits: int = 3, gt_distance: float = 2.0,
                 recording_name: str | None = None, model_names: tuple[str, ...] = MODEL_NAMES,
                 footer: bool = True, per_scene: bool = False, first_frame: int = 0,
                 frame_rate: float = KEY_FRAME_HZ) -> None:
        if path is None and connect is None:
            raise ValueError("RerunSink needs a path, a connect URL, or both")
        if per_scene and (path is None or connect is not None):
            raise InputError("one recording per scene needs a folder (--rrd) and no --connect")
        if trail_length < 2:
            raise ValueError(f"trail_length must be >= 2, got {trail_length}")
        if batch_frames is not None and batch_frames < 1:
            raise ValueError(f"batch_frames must be >= 1, got {batch_frames}")
        if not frame_rate > 0:
            raise ValueError(f"frame_rate must be > 0, got {frame_rate}")
        self.path = Path(path) if path is not None else None
        self.connect = grpc_url(connect) if connect is not None else None
        if self.connect is not None:
            check_listening(self.connect)
        self.point_mode = point_mode(points)
        self.points = self.point_mode != "none"
        self.ghosts = bool(ghosts)
        self.batch_frames = int(batch_frames) if batch_frames else (1 if self.connect else 20)
        self.routine_hits = int(routine_hits)
        self.model_names = tuple(model_names)
        self.frame_rate = float(frame_rate)
        self._model_colors = [S.pack1(c) for c in S.model_colors(self.model_names)]
        self._gt = GTMatcher(gt_distance)
        self._trails = Trails(trail_length)
        self._closed = False
        self._first_frame = self._frame_no = int(first_frame)
        self._scene: _Scene | None = None
        self._scenes_seen: list[tuple[str, int, int]] = []  # (name, first frame, last frame)
        self._hits: collections.Counter = collections.Counter()
        self._established = np.zeros(0, np.int64)  # sorted ids: confirmed or promoted, or matched to 2 detections
        self._thresholds: dict[str, tuple[float, float]] = {}
        self._viewer_ms = np.nan  # ms per frame spent in this sink during the previous batch
        self._batches = 0
        self.seconds = 0.0  # total time spent in this sink
        self.profile: dict[str, float] | None = None  # set to {} for a CPU-time breakdown (ms per section)

        self.per_scene = bool(per_scene)
        self.files: list[Path] = []  # the recordings written (one, or one per scene)
        self.series_files: list[Path] = []  # their per-track files (``series_file``), written beside them
        self._app_id, self._footer, self._force = app_id, footer, bool(force)
        self._watch = FileWatch()
        self._failed: OutputError | None = None  # a write that failed (raised once; close() is then quiet)
        self._writing: tuple[Path, Path] | None = None  # per scene: (temporary file, its final name)
        self._bp = default_blueprint(self.model_names, frame_rate=self.frame_rate)
        if self.path is not None and self.per_scene:
            _reserve_folder(self.path, force)
        elif self.path is not None:
            _reserve_file(self.path, force)  # .rrd, no overwrite without force, folders created

        self.rec: rr.RecordingStream | None = None
        self.series_rec: rr.RecordingStream | None = None
        if self.path is not None and not self.per_scene and self.connect is None:
            _reserve_file(series_file(self.path), force)
        if self.per_scene:
            return  # a stream per scene, opened by its first frame
        self.recording_id = str(uuid.uuid4())
        self.rec = rr.RecordingStream(app_id, recording_id=self.recording_id)
        bp = self._bp
        if self.path is not None and self.connect is None:
            with _rerun_writing(self.path):
                self.rec.save(self.path, default_blueprint=bp, write_footer=footer)
            self.files.append(self.path)
            self._watch.add(self.path)
        elif self.path is None:
            self.rec.connect_grpc(self.connect, default_blueprint=bp)
        else:
            with _rerun_writing(self.path):
                self.rec.set_sinks(rr.FileSink(str(self.path), write_footer=footer), rr.GrpcSink(self.connect),
                                   default_blueprint=bp)
            self.files.append(self.path)
        self.rec.send_recording_name(recording_name or (self.path.stem if self.path is not None else "immmot live"))
        self._open_series_file(self.path)
        self._log_static()

    def _open_series_file(self, main: Path | None, shown: Path | None = None) -> None:
        """The per-track entities' file beside ``main`` (same application and recording id, so a
        viewer given both merges them into one recording); live streaming only: the main stream.
        ``shown``: the name ``main`` gets when complete (per scene), for error messages."""
        self.series_rec = self.rec
        if main is None or self.connect is not None:
            return
        side = series_file(main)
        self.series_rec = rr.RecordingStream(self._app_id, recording_id=self.recording_id)
        with _rerun_writing(series_file(shown or main)):
            self.series_rec.save(side, write_footer=self._footer)
        self.series_files.append(series_file(shown or main))
        self._watch.add(side, series_file(shown or main))

    # ------------------------------------------------------------------ static content

    def _log_static(self) -> None:
        rec = self.rec
        rec.log(E.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(E.WORLD, rr.AnnotationContext([
            rr.AnnotationInfo(id=i, label=c, color=tuple(int(v) for v in S.CLASS_COLORS[i]))
            for i, c in enumerate(TRACKING_CLASSES)]), static=True)
        rec.log(E.EGO, rr.TransformAxes3D(2.0), static=True)
        rec.log(E.EGO_BODY, rr.Boxes3D(centers=[[1.3, 0.0, 0.8]], half_sizes=[[2.3, 0.95, 0.8]],
                                       colors=[S.EGO_RGB], radii=0.06, labels=["ego"], fill_mode="majorwireframe"),
                static=True)
        wire = "majorwireframe"
        if self.point_mode == "full":
            rec.log(E.LIDAR, rr.Points3D.from_fields(radii=0.04), static=True)
        elif self.point_mode == "voxel":
            rec.log(E.LIDAR, rr.Points3D.from_fields(radii=0.06, colors=[S.pack1(S.LIDAR_RGB)]), static=True)
            rec.log(E.LIDAR_GROUND, rr.Points3D.from_fields(radii=0.06, colors=[S.pack1(S.LIDAR_GROUND_RGB)]),
                    static=True)
        thin, mid = 0.03, 0.05
        rec.log(E.DET_KEPT, rr.Boxes3D.from_fields(radii=mid, fill_mode=wire, show_labels=False), static=True)
        rec.log(E.DET_FILTERED, rr.Boxes3D.from_fields(radii=thin, colors=[S.pack1(S.FILTERED_RGB)], fill_mode=wire,
                                                       show_labels=False), static=True)
        rec.log(E.DET_SUPPRESSED, rr.Boxes3D.from_fields(radii=thin, colors=[S.pack1(S.SUPPRESSED_RGB)],
                                                         fill_mode=wire, show_labels=False), static=True)
        rec.log(E.PRED_FUSED, rr.Boxes3D.from_fields(radii=thin, colors=[S.pack1(S.FUSED_RGB)], fill_mode=wire),
                static=True)
        if self.ghosts:
            for m, c in zip(self.model_names, self._model_colors):
                rec.log(E.pred_model(m), rr.Boxes3D.from_fields(radii=0.02, colors=[c], fill_mode=wire), static=True)
        rec.log(E.TRACKS_3D, rr.Boxes3D.from_fields(radii=0.1, fill_mode=wire, show_labels=True), static=True)
        rec.log(E.TRACKS_UNREPORTED, rr.Boxes3D.from_fields(radii=0.04, fill_mode=wire, show_labels=False),
                static=True)
        rec.log(E.TRAILS, rr.LineStrips3D.from_fields(radii=0.06), static=True)
        rec.log(E.VELOCITY, rr.Arrows3D.from_fields(radii=0.06), static=True)
        for k in (1, 2):
            rec.log(E.association(k), rr.LineStrips3D.from_fields(radii=0.05, colors=[S.pack1(S.STAGE_RGB[k])]),
                    static=True)
        rec.log(E.GT, rr.Boxes3D.from_fields(radii=mid, fill_mode=wire, show_labels=False), static=True)
        rec.log(E.GT_FP, rr.Boxes3D.from_fields(radii=0.08, colors=[S.pack1(S.GT_FP_RGB)], fill_mode=wire,
                                                show_labels=False), static=True)
        for path, names in ((E.STATS_DETECTIONS, E.STATS_DETECTIONS_SERIES), (E.STATS_TRACKS, E.STATS_TRACKS_SERIES),
                            (E.STATS_TIMING, E.STATS_TIMING_SERIES), (E.STATS_GT, E.STATS_GT_SERIES)):
            rec.log(path, rr.SeriesLines(names=list(names), colors=S.stats_colours(len(names))), static=True)
        self._log_scenes_doc()

    def _log_scenes_doc(self) -> None:
        lines = ["# Scenes of this recording", "",
                 "Scenes follow one another on the `frame` timeline (each start is a mark on `scene_start` and a "
                 "\"scene ... starts at frame N\" line in the events view: click it to move the time cursor there).",
                 "", "| scene | frames (timeline `frame`) | key frames |", "|---|---|---|"]
        lines += [f"| {n} | {a} - {b} | {b - a + 1} |" for n, a, b in self._scenes_seen] or ["| (none yet) | | |"]
        self.rec.log(E.SCENES, rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)

    # ------------------------------------------------------------------ the sink protocol

    def on_frame(self, report: FrameReport) -> None:
        if self._closed:
            raise RuntimeError("RerunSink.on_frame after close()")
        if self._failed is not None:
            raise self._failed
        with _sigint_deferred():
            self._on_frame(report)

    def _on_frame(self, report: FrameReport) -> None:
        t0 = time.perf_counter()
        frame = report.frame
        if self._scene is None or frame.scene != self._scene.name:
            self._end_scene()
            if self.per_scene:
                self._open_scene_file(frame.scene)
            self._scene = _Scene(frame.scene, self._frame_no, status_names=report.status_names)
            self._trails.clear()
            self._hits = collections.Counter()
            self._established = np.zeros(0, np.int64)
            self._gt.reset()
        scene = self._scene
        scene.rows.append(_Row(self._frame_no, float(frame.timestamp), report))  # the commit
        self._frame_no += 1
        if len(scene.rows) - scene.flushed >= self.batch_frames:
            self._flush_frames(scene)
        self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        """Send what is queued, flush and close the file (idempotent; safe after errors and Ctrl-C)."""
        if self._closed:
            return
        with _sigint_deferred():
            self._close()

    def _close(self) -> None:
        t0 = time.perf_counter()
        self._closed = True
        try:
            if self._failed is None:
                self._end_scene()
        finally:
            try:
                self._close_stream()
            finally:
                self.seconds += time.perf_counter() - t0

    def _fail(self, exc: OutputError) -> OutputError:
        """Remember the first failed write (raised once; :meth:`close` is then quiet)."""
        if self._failed is None:
            self._failed = exc
        return self._failed

    def _check_files(self, *streams: str) -> None:
        """After sending: raise the write failure :class:`FileWatch` sees (``streams``: "main", "series")."""
        if self.connect is not None:
            return
        sent = set()
        if "main" in streams and self._writing_main is not None:
            sent.add(self._writing_main)
        if "series" in streams and self._writing_main is not None:
            sent.add(series_file(self._writing_main))
        try:
            self._watch.check(sent)
        except OutputError as exc:
            raise self._fail(exc) from None

    @property
    def _writing_main(self) -> Path | None:
        """The main file being written now (its temporary name, per scene)."""
        if self.per_scene:
            return self._writing[0] if self._writing is not None else None
        return self.path if self.connect is None else None

    def _close_stream(self) -> None:
        """Flush and close the current streams (the files get their footers); per scene, the file
        then gets its name (or is removed when its writing failed)."""
        rec, side, self.rec, self.series_rec = self.rec, self.series_rec, None, None
        streams = [r for r in ([rec] if side is None or side is rec else [rec, side]) if r is not None]
        try:
            if self._failed is not None:
                _release_failed(streams)
            elif self.connect is not None:
                for r in streams:
                    try:
                        r.flush(timeout_sec=5.0)
                    except Exception as exc:  # a live viewer that went away must not cost the file
                        warnings.warn(f"Rerun flush did not complete: {exc}", stacklevel=2)
                    finally:
                        r.disconnect()
            else:
                main = self._writing_main
                try:
                    for r in streams:
                        self._flush_file(r, main if r is rec else series_file(main))
                except OutputError as exc:
                    self._fail(exc)
                    _release_failed(streams)
                    raise
                for r in streams:
                    r.disconnect()
        finally:
            self._watch.clear()
            self._finish_scene_file()

    def _flush_file(self, r: rr.RecordingStream, path: Path) -> None:
        """Flush the stream writing ``path`` in bounded steps, watching the file in between (a flush
        must never wait on a writer that failed: Rerun's blocking flush may then wait forever)."""
        while True:
            try:
                r.flush(timeout_sec=FLUSH_STEP_SECONDS)
                return
            except RuntimeError as exc:
                if "timed out" not in str(exc):
                    self._watch.check({path})  # the reason, when the filesystem shows one
                    shown = self._writing[1] if self.per_scene and self._writing else self.path
                    if path != self._writing_main:
                        shown = series_file(shown)
                    raise OutputError(shown, f"Rerun's file writer stopped ({exc})", "recording") from None
            self._watch.check({path})

    def _finish_scene_file(self) -> None:
        """per_scene: the closed file (and its per-track file) get their names; a failed one is removed."""
        if self._writing is None:
            return
        (tmp, final), self._writing = self._writing, None
        if self._failed is not None:
            for f in (tmp, series_file(tmp)):
                f.unlink(missing_ok=True)
            return
        with _rerun_writing(final):
            place(tmp, final, overwrite=self._force)
            if series_file(tmp).exists():
                place(series_file(tmp), series_file(final), overwrite=self._force)

    def _open_scene_file(self, scene: str) -> None:
        """per_scene: close the previous scene's recording and start ``<folder>/<scene>.rrd``
        (written as a hidden temporary file, renamed when it is closed)."""
        self._close_stream()
        _trim_heap()
        path = scene_file(self.path, scene, self.files)
        tmp = temp_name(path, "partial")
        self.recording_id = str(uuid.uuid4())
        self.rec = rr.RecordingStream(self._app_id, recording_id=self.recording_id)
        self._writing = (tmp, path)
        with _rerun_writing(path):
            self.rec.save(tmp, default_blueprint=self._bp, write_footer=self._footer)
        self._watch.add(tmp, path)
        self.rec.send_recording_name(scene)
        self.files.append(path)
        self._open_series_file(tmp, shown=path)
        self._scenes_seen = []
        self._log_static()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def frames_logged(self) -> int:
        """Frames handed to :meth:`on_frame` (all of them are in the recording once closed)."""
        return self._frame_no - self._first_frame

    # ------------------------------------------------------------------ scenes

    def _end_scene(self) -> None:
        scene, self._scene = self._scene, None
        if scene is None or not scene.rows:
            return
        t0 = time.perf_counter()
        self._flush_frames(scene)
        c0 = time.thread_time()
        _SceneEnd(self, scene).send()
        if self.profile is not None:
            key = "per-track series (scene end)"
            self.profile[key] = self.profile.get(key, 0.0) + 1e3 * (time.thread_time() - c0)
        self._scenes_seen.append((scene.name, scene.first_frame, scene.rows[-1].frame_no))
        self._log_scenes_doc()
        _trim_heap()
        self._batches = 0
        self.seconds += time.perf_counter() - t0
        self._check_files("main", "series")

    @staticmethod
    def _times(rows: list[_Row]) -> list[A.Time]:
        return [A.sequence(E.TIMELINE_FRAME, np.array([r.frame_no for r in rows])),
                A.timestamp(E.TIMELINE_TIME, np.array([r.timestamp for r in rows]))]

    # ------------------------------------------------------------------ one batch of frames

    def _flush_frames(self, scene: _Scene) -> None:
        rows = scene.rows[scene.flushed:]
        if not rows:
            return
        t0 = time.perf_counter()
        prof = _profile_start(self.profile)
        send = self.rec.send_columns
        prof("batch")
        b = _make_batch(rows, self._times(rows))
        self._thresholds = b.reps[-1].thresholds
        prof("per-frame records (gt match, events, stats)")
        rec = self._frame_records(scene, b)
        prof("ego")
        log_ego(send, b)
        if self.point_mode != "none":
            prof("lidar")
            log_lidar(send, b, self.point_mode)
        prof("detections")
        log_detections(send, b)
        prof("predictions")
        log_predictions(send, b, rec.pred_keep, self.model_names if self.ghosts else None)
        prof("tracks")
        log_tracks(send, b, rec.track_established)
        prof("trails")
        self._trails.log(send, b)
        prof("associations")
        log_associations(send, b)
        prof("gt, stats, events: send")
        log_ground_truth(send, b, rec.matches)
        log_stats(send, b, rec.stats, rec.any_gt)
        for path, (fr, txt, lvl) in rec.texts.items():
            log_text(send, b, path, fr, txt, lvl)
        prof("drop")
        for r in rows:
            r.report = None  # sent: drop the points and boxes
        prof("")
        scene.flushed += b.K
        self._batches += 1
        if self._batches % TRIM_EVERY_BATCHES == 0:
            _trim_heap()
        self._viewer_ms = 1e3 * (time.perf_counter() - t0) / b.K
        self._check_files("main")

    def _frame_records(self, scene: _Scene, b: _Batch) -> _Records:
        """Per frame, in order: ground-truth matching, hits, lifecycle events and stats (state carried
        from frame to frame); fills each row with what the scene's series need."""
        K = b.K
        out = _Records(matches=[None] * K, stats=np.full((K, 4), None, object),
                       pred_keep=np.zeros(int(b.npred.sum()), bool), track_established=np.zeros(len(b.t_ids), bool))
        texts: dict[str, tuple[list[int], list[str], list[str]]] = {p: ([], [], []) for p in
                                                                     (E.EVENTS, E.ROUTINE, E.SCENE_START)}

        def say(path: str, f: int, text: str, level: str) -> None:
            t = texts[path]
            t[0].append(f)
            t[1].append(text)
            t[2].append(level)

        M = len(self.model_names)
        for f, (row, rep) in enumerate(zip(b.rows, b.reps)):
            sl = slice(b.t_start[f], b.t_start[f + 1])
            ids, lab = b.t_ids[sl], b.t_lab[sl]
            n = len(ids)
            frame = rep.frame
            if row.frame_no == scene.first_frame:
                say(E.EVENTS, f, f"scene {scene.name} starts at frame {row.frame_no}", "INFO")
                say(E.SCENE_START, f, f"scene {scene.name}", "INFO")
            # predictions drawn for established tracks (known before this frame's update)
            out.pred_keep[b.p_off[f]:b.p_off[f + 1]] = np.isin(rep.pred_id, self._established, assume_unique=True)
            reported = np.asarray(rep.track_output, bool)
            outr = np.flatnonzero(reported)
            gtc = np.full(4, np.nan)
            gt_inst = [""] * n
            gt_yaw = np.full(n, np.nan)
            if frame.gt is not None:
                out.any_gt = True
                g = frame.gt
                gm = self._gt.match(g, rep.track_box[outr], lab[outr], ids[outr])
                out.matches[f] = gm
                for j in gm.id_switches.tolist():
                    gi = int(gm.gt_rows[j])
                    scene.id_switches.append((row.frame_no, str(g.instance[gi]), int(gm.gt_track[j]),
                                              int(gm.gt_prev_track[j]), float(g.boxes[gi, 0]), float(g.boxes[gi, 1])))
                gtc = np.array([gm.tp, gm.fp, gm.fn, gm.idsw], np.float64)
                hit = np.flatnonzero(gm.track_gt >= 0)
                grow = gm.gt_rows[gm.track_gt[hit]]
                tr = outr[hit]
                for t, gr in zip(tr.tolist(), grow.tolist()):
                    gt_inst[t] = str(g.instance[gr])
                gt_yaw[tr] = g.boxes[grow, 6]
                row.g_inst = [str(g.instance[r]) for r in gm.gt_rows.tolist()]
                row.g_status = gm.gt_status
                row.g_xy = g.boxes[gm.gt_rows, :2]
                row.has_gt = True
            # lifecycle events, with the hits each track had
            matched_now = np.asarray(rep.track_time_since_update) == 0
            self._hits.update(ids[matched_now].tolist())
            hits = self._hits
            ev = rep.events
            born = 0
            if len(ev):
                cls_of = dict(zip(ids.tolist(), lab.tolist()))
                cls_of.update(zip(rep.died_id.tolist(), rep.died_label.tolist()))
                died_xy = dict(zip(rep.died_id.tolist(), np.asarray(rep.died_box)[:, :2].tolist()))
                for tid, kind, why in zip(ev.track_id.tolist(), ev.kind, ev.reason):
                    h = hits.get(tid, 0)
                    scene.events[tid].append((row.frame_no, kind, why))
                    routine = kind == "born" or (kind == "died" and h < self.routine_hits)
                    if kind == "born":
                        born += 1
                    if kind == "died":
                        scene.died[tid] = (row.frame_no, why, np.asarray(died_xy.get(tid, (np.nan, np.nan))))
                    level = "DEBUG" if routine else "WARN" if kind in ("died", "demoted") else "INFO"
                    cname = TRACKING_CLASSES[cls_of[tid]] if tid in cls_of else "?"
                    say(E.ROUTINE if routine else E.EVENTS, f,
                        f"track {tid} ({cname}, {h} hits) " + (why if why.startswith(kind) else f"{kind}: {why}"), level)
            new = [i for i in ids[matched_now].tolist() if hits[i] >= 2]
            new += [t for t, k in zip(ev.track_id.tolist(), ev.kind) if k in ("confirmed", "promoted")] if len(ev) else []
            if new:
                self._established = np.union1d(self._established, np.array(new, np.int64))
            out.track_established[sl] = np.isin(ids, self._established)
            # per-frame global series
            reason = rep.det_reason
            n_kept = int(np.count_nonzero(reason == DET_KEPT))
            n_nms = int(np.count_nonzero(reason == DET_NMS))
            n_det = len(reason)
            n_act = int(np.count_nonzero(b.t_active[sl]))
            tm = rep.timings_ms
            out.stats[f, 0] = np.array([n_det, n_det - np.count_nonzero(reason == DET_INVALID), n_kept + n_nms,
                                        n_kept], np.float64)
            out.stats[f, 1] = np.array([n - n_act, n_act, len(outr), born, len(rep.died_id)], np.float64)
            out.stats[f, 2] = np.array([tm.get(k, np.nan) for k in E.TIMING_STAGES] + [self._viewer_ms], np.float64)
            out.stats[f, 3] = gtc
            # what the scene's per-track series need
            td = np.asarray(rep.track_det)
            upd = (td >= 0) & matched_now
            det_raw = np.full(n, np.nan)
            det_dbse = np.full(n, np.nan)
            det_raw[upd] = rep.det_score_raw[td[upd]]
            det_dbse[upd] = rep.det_score[td[upd]]
            ll = np.full((n, M), np.nan)
            pid = np.asarray(rep.pred_id)
            if len(pid) and n:
                srt = np.argsort(pid, kind="stable")
                pos = np.minimum(np.searchsorted(pid[srt], ids), len(pid) - 1)
                had = (pid[srt][pos] == ids) & upd
                ll[had] = np.asarray(rep.loglik)[srt[pos[had]]]
            row.ids, row.labels, row.mu, row.score = ids, lab, rep.track_mu, rep.track_score
            row.status, row.reported = np.asarray(rep.track_status), reported
            row.det_raw, row.det_dbse, row.matched, row.loglik = det_raw, det_dbse, upd, ll
            row.xy = np.asarray(rep.track_box[:, :2], np.float64)
            row.gt_inst, row.gt_yaw = gt_inst, gt_yaw
        out.texts = texts
        return out


@dataclass(slots=True)
class _Records:
    matches: list[GTMatch | None]
    stats: np.ndarray
    pred_keep: np.ndarray
    track_established: np.ndarray
    any_gt: bool = False
    texts: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------- scene end


class _SceneEnd:
    """Everything sent when a scene ends: per-track series and stories, focus copies, the error index."""

    def __init__(self, sink: RerunSink, scene: _Scene) -> None:
        self.sink, self.scene = sink, scene
        self.rows = [r for r in scene.rows if r.ids is not None]
        self.uid = np.zeros(0, np.int64)  # the tracks with series of their own
        self.routine_fp = [0, 0]  # false-positive boxes of routine tracks, and those tracks

    def send(self) -> None:
        rows = self.rows
        n = np.array([len(r.ids) for r in rows], np.int64)
        if not rows or n.sum() == 0:
            self._send_errors(None)
            self._send_focus(None)
            return
        cat = lambda name: np.concatenate([getattr(r, name) for r in rows])  # noqa: E731
        ids = cat("ids")
        rep = np.repeat(np.arange(len(rows)), n)
        order = np.lexsort((rep, ids))  # by track, then frame
        ids, rep = ids[order], rep[order]
        reported, status = cat("reported")[order], cat("status")[order]
        gt_inst = np.array([s for r in rows for s in r.gt_inst], object)[order]
        # series and a story of its own for every track that matters: confirmed or promoted by its
        # lifecycle, matched to routine_hits detections, or matched to ground truth in 2 frames or more
        hits = self.sink._hits  # matched detections per track in this scene
        gt_frames = collections.Counter(ids[gt_inst != ""].tolist())
        confirmed = {tid for tid, evs in self.scene.events.items() if any(k in ("confirmed", "promoted") for _, k, _ in evs)}
        # ... and every track an error event names: both tracks of an id switch, a death while following ground truth
        named = {t for _, _, new, old, _, _ in self.scene.id_switches for t in (new, old)}
        named |= {t for t in self.scene.died if gt_frames[t] > 0}
        uid = np.array(sorted({int(i) for i in np.unique(ids).tolist()
                               if hits[i] >= self.sink.routine_hits or gt_frames[i] >= 2 or i in confirmed
                               or i in named}), np.int64)
        self.track = dict(ids=ids, rep=rep, reported=reported, status=status, gt_inst=gt_inst,
                          lab=cat("labels")[order], mu=cat("mu")[order], score=cat("score")[order].astype(np.float64),
                          matched=cat("matched")[order], xy=cat("xy")[order],
                          det=np.column_stack([cat("det_raw")[order], cat("det_dbse")[order]]),
                          loglik=cat("loglik")[order], gt_yaw=cat("gt_yaw")[order])
        self.uid = uid
        self._send_errors(self.track)
        if not len(uid):
            self._send_focus(None)
            return
        sel = np.isin(ids, uid)
        frame_no = np.array([r.frame_no for r in rows])
        t = {k: v[sel] for k, v in self.track.items()}
        ser = _SceneSeries(self.sink, t["ids"], frame_no[t["rep"]], np.array([r.timestamp for r in rows])[t["rep"]],
                           self.scene.first_frame, self.scene.rows[0].timestamp)
        self._send_series(ser, t)
        self._send_stories(t, frame_no)
        self._send_focus((ser, t))

    def _send_series(self, ser: _SceneSeries, t: dict) -> None:
        sink = self.sink
        thr = np.full((len(t["ids"]), 2), np.nan)
        for ci, cname in enumerate(TRACKING_CLASSES):
            if cname in sink._thresholds:
                thr[t["lab"] == ci] = sink._thresholds[cname]
        score = t["score"]
        ser.send("imm", t["mu"], list(sink.model_names), sink._model_colors, E.track_imm)
        is_dw = ~np.isnan(thr[:, 0]) & ~np.isnan(score)
        ser.send("dw", np.column_stack([score, thr]), list(E.DW_SERIES), [S.pack1(c) for c in S.DW_SERIES_RGB],
                 E.track_dw, mask=is_dw)
        other = ~is_dw & ~np.isnan(score)  # confidence-style lifecycle scores: no thresholds to draw
        ser.send("dw", score[:, None], ["lifecycle score"], [S.pack1(S.DW_SERIES_RGB[0])], E.track_dw, mask=other)
        ser.send("det_score", t["det"], list(E.DET_SCORE_SERIES), [S.pack1(c) for c in S.DET_SCORE_RGB],
                 E.track_det_score, mask=t["matched"], points=True)
        ser.send("loglik", t["loglik"], [f"log-likelihood {m}" for m in sink.model_names], sink._model_colors,
                 E.track_loglik, mask=t["matched"] & np.isfinite(t["loglik"]).any(axis=1), points=True)

    def _send_stories(self, t: dict, frame_no: np.ndarray) -> None:
        sink, scene = self.sink, self.scene
        ids = t["ids"]
        starts, ends = _track_runs(ids)
        switches: dict[int, list[tuple[int, str, int]]] = collections.defaultdict(list)
        for f, inst, new, old, _, _ in scene.id_switches:
            switches[new].append((f, inst, old))
        names = scene.status_names
        send = sink.series_rec.send_columns
        first = scene.rows[0]
        times = [A.sequence(E.TIMELINE_FRAME, np.array([first.frame_no])), A.timestamp(E.TIMELINE_TIME,
                                                                                      np.array([first.timestamp]))]
        md_type = A.utf8([str(rr.MediaType.MARKDOWN)])
        for a, b in zip(starts.tolist(), ends.tolist()):
            tid = int(ids[a])
            cname = TRACKING_CLASSES[int(t["lab"][a])]
            died = scene.died.get(tid)
            life = TrackLife(
                track_id=tid, class_name=cname, scene=scene.name, frame_no=frame_no[t["rep"][a:b]],
                status=[names[s] if 0 <= s < len(names) else str(s) for s in t["status"][a:b].tolist()],
                reported=t["reported"][a:b], matched=t["matched"][a:b], score=t["score"][a:b],
                det_raw=t["det"][a:b, 0], det_dbse=t["det"][a:b, 1], mu=t["mu"][a:b], model_names=sink.model_names,
                gt=t["gt_inst"][a:b].tolist(), events=scene.events.get(tid, []),
                died=None if died is None else (died[0], died[1]), id_switches=switches.get(tid, []),
                thresholds=sink._thresholds.get(cname))
            # at the scene's first frame (a TextDocument view shows it wherever the cursor is in the scene);
            # one send_columns call: rr.log per story cost ~0.6 ms each
            send(E.track_story(tid), indexes=times, columns=[
                A.uniform(A.TEXTDOC["text"], A.utf8([story_markdown(life)]), 1, 1),
                A.uniform(A.TEXTDOC["media_type"], md_type, 1, 1)])

    # ------------------------------------------------------------------ the error index

    def _send_errors(self, t: dict | None) -> None:
        """``errors``: id switches, FP runs of reported tracks, FN runs of ground-truth objects, deaths
        of tracks that had matched ground truth; one row each at the frame where it starts."""
        scene, rows = self.scene, self.rows
        if not rows:
            return
        frame_no = np.array([r.frame_no for r in rows])
        ts = np.array([r.timestamp for r in rows])
        fpos = {int(f): k for k, f in enumerate(frame_no.tolist())}
        ev: list[tuple] = []  # (frame, level, text, kind, track, other, gt, last, x, y)
        for f, inst, new, old, x, y in scene.id_switches:
            ev.append((f, "ERROR", f"id switch: ground truth {inst[:8]} is now track {new}, was track {old}",
                       "idsw", new, old, inst, f, x, y))
        if t is not None:
            ids, rep = t["ids"], t["rep"]
            has_gt = np.array([r.has_gt for r in rows])[rep]
            starts, ends = _track_runs(ids)
            plotted = set(self.uid.tolist())
            for a, b in zip(starts.tolist(), ends.tolist()):
                tid = int(ids[a])
                matched_gt = t["gt_inst"][a:b] != ""
                if tid in scene.died and matched_gt.any():
                    f, why, xy = scene.died[tid]
                    inst = str(t["gt_inst"][a:b][matched_gt][-1])
                    ev.append((f, "WARN", f"track {tid} died while following ground truth {inst[:8]}: {why}",
                               "death", tid, -1, inst, f, float(xy[0]), float(xy[1])))
                fp = t["reported"][a:b] & ~matched_gt & has_gt[a:b]
                if tid not in plotted:  # a routine track (false detection): counted, not indexed
                    self.routine_fp[0] += int(np.count_nonzero(fp))
                    self.routine_fp[1] += int(fp.any())
                    continue
                for r0, r1 in runs_of(fp):
                    f0, f1 = int(frame_no[rep[a + r0]]), int(frame_no[rep[a + r1]])
                    x, y = t["xy"][a + r0]
                    ev.append((f0, "WARN", f"false positive: track {tid} ({TRACKING_CLASSES[int(t['lab'][a])]}) "
                               f"reported without ground truth in frames {f0}-{f1}", "fp", tid, -1, "", f1, x, y))
        # FN runs per ground-truth object (frames where it has LiDAR points and no reported track)
        seen: dict[str, list[tuple[int, bool, float, float]]] = collections.defaultdict(list)
        for r in rows:
            if r.has_gt:
                for inst, st, xy in zip(r.g_inst, r.g_status.tolist(), r.g_xy.tolist()):
                    seen[inst].append((r.frame_no, st == GT_FN, xy[0], xy[1]))
        for inst, obs in seen.items():
            fr = np.array([o[0] for o in obs])
            fn = np.array([o[1] for o in obs])
            for r0, r1 in runs_of(fn):  # maximal runs over the frames where the object has points
                f0, f1 = int(fr[r0]), int(fr[r1])
                ev.append((f0, "WARN", f"missed: ground truth {inst[:8]} not tracked in frames {f0}-{f1}",
                           "fn", -1, -1, inst, f1, obs[r0][2], obs[r0][3]))
        if not ev:
            return
        ev.sort(key=lambda e: (e[0], E.ERROR_KINDS.index(e[3])))
        k = np.array([fpos[int(e[0])] for e in ev])
        n = len(ev)
        self.sink.rec.send_columns(E.ERRORS, indexes=[A.sequence(E.TIMELINE_FRAME, frame_no[k]),
                                                      A.timestamp(E.TIMELINE_TIME, ts[k])], columns=[
            A.uniform(A.TEXTLOG["text"], A.utf8([e[2] for e in ev]), 1, n),
            A.uniform(A.TEXTLOG["level"], A.utf8([e[1] for e in ev]), 1, n),
            *rr.AnyValues.columns(kind=[e[3] for e in ev], track=np.array([e[4] for e in ev], np.int64),
                                  other_track=np.array([e[5] for e in ev], np.int64), gt=[e[6] for e in ev],
                                  last_frame=np.array([e[7] for e in ev], np.int64),
                                  x=np.array([e[8] for e in ev], np.float64), y=np.array([e[9] for e in ev], np.float64),
                                  scene=[scene.name] * n)])

    # ------------------------------------------------------------------ focus

    def _send_focus(self, data: tuple | None) -> None:
        scene, sink = self.scene, self.sink
        first, last = scene.rows[0], scene.rows[-1]
        lines = [f"# {scene.name}: frames {first.frame_no} - {last.frame_no} ({len(scene.rows)} key frames)", "",
                 "## Tracks in focus", ""]
        if data is None:
            lines.append("No track of this scene was confirmed, reported or matched to ground truth.")
        else:
            ser, t = data
            picks = _pick_focus(ser.ids, t["lab"], t["mu"], ser.frame_no, t["gt_yaw"], t["matched"], scene.died,
                                sink.model_names)
            for kind, pick in picks.items():
                if pick is None:
                    lines.append(f"* **{kind}**: no candidate in this scene.")
                    continue
                tid, why = pick
                ser.copy_track(tid, kind)
                cname = TRACKING_CLASSES[int(t["lab"][np.flatnonzero(ser.ids == tid)[0]])]
                lines.append(f"* **{kind}**: track {tid} ({cname}): {why}. Inspect it: "
                             f"`immmot inspect RECORDING --track {tid}`; its story: `immmot explain RECORDING "
                             f"--track {tid}`.")
        if self.routine_fp[0]:
            lines += ["", f"Not in the error index: {self.routine_fp[0]} reported boxes of {self.routine_fp[1]} routine "
                      f"tracks (fewer than {sink.routine_hits} detections, never confirmed) that matched no ground "
                      "truth: their births and deaths are in `events/routine`."]
        lines += ["", "Any other track: `immmot inspect RECORDING --track <id>` (the id is a track box's label); "
                  "its series are in the recording's per-track file (`<name>.tracks.rrd`)."]
        sink.rec.send_columns(E.FOCUS_ABOUT, indexes=sink._times([first]), columns=[
            A.uniform(A.TEXTDOC["text"], A.utf8(["\n".join(lines)]), 1, 1),
            A.uniform(A.TEXTDOC["media_type"], A.utf8([str(rr.MediaType.MARKDOWN)]), 1, 1)])


class _SceneSeries:
    """Per-track series of one scene: one Arrow array per series kind, sliced per track.

    Per-track entities carry the ``frame`` timeline only (every extra column costs each of
    the many per-track calls and every chunk's entry in the file's footer); the focus copies
    carry ``time`` as well, and start with a NaN row at the scene's first frame, which breaks
    the line: a focus plot never joins the tracks of two scenes.
    """

    def __init__(self, sink: RerunSink, ids: np.ndarray, frame_no: np.ndarray, ts: np.ndarray,
                 scene_first_frame: int, scene_first_ts: float) -> None:
        self.sink, self.ids, self.frame_no, self.ts = sink, ids, frame_no, ts
        self.scene_first_frame, self.scene_first_ts = scene_first_frame, scene_first_ts
        self.sent: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, list[str], list[int], bool]] = []

    def send(self, kind: str, values: np.ndarray, names: list[str], colors: list[int],
             path_of: Callable[[int], str], mask: np.ndarray | None = None, points: bool = False) -> None:
        rows = np.flatnonzero(mask) if mask is not None else np.arange(len(self.ids))
        if not len(rows):
            return
        vals = np.ascontiguousarray(values[rows], np.float64)
        cols = self._columns(vals, names, colors, points)
        times = [A.sequence(E.TIMELINE_FRAME, self.frame_no[rows])]
        ids = self.ids[rows]
        starts, ends = _track_runs(ids)
        send = self.sink.series_rec.send_columns
        for a, b, tid in zip(starts.tolist(), ends.tolist(), ids[starts].tolist()):
            send(path_of(tid), indexes=[t.slice(a, b - a) for t in times], columns=[c.slice(a, b - a) for c in cols])
        self.sent.append((kind, ids, rows, vals, names, colors, points))

    @staticmethod
    def _columns(vals: np.ndarray, names: list[str], colors: list[int], points: bool) -> list[A.Column]:
        R, W = vals.shape
        d = A.SPOINTS if points else A.LINES
        return [A.uniform(A.SCALARS["scalars"], A.pa_f64(vals), W, R),
                A.uniform(d["names"], A.utf8(names * R), W, R),
                A.uniform(d["colors"], A.colors(np.tile(np.asarray(colors, np.uint32), R)), W, R)]

    def copy_track(self, tid: int, focus_kind: str) -> None:
        """Send the series of one track again under ``focus/<focus_kind>/<kind>`` (with every timeline),
        after a NaN row at the scene's first frame."""
        for kind, ids, rows, vals, names, colors, points in self.sent:
            hit = np.flatnonzero(ids == tid)
            if not len(hit):
                continue
            r = rows[hit]
            v = np.vstack([np.full((1, vals.shape[1]), np.nan), vals[hit]])
            fr = np.r_[self.scene_first_frame, self.frame_no[r]]
            ts = np.r_[self.scene_first_ts, self.ts[r]]
            self.sink.rec.send_columns(E.focus(focus_kind, kind),
                                       indexes=[A.sequence(E.TIMELINE_FRAME, fr), A.timestamp(E.TIMELINE_TIME, ts)],
                                       columns=self._columns(v, names, colors, points))


def _pick_focus(ids: np.ndarray, lab: np.ndarray, mu: np.ndarray, frame_no: np.ndarray, gt_yaw: np.ndarray,
                matched: np.ndarray, died: dict[int, tuple],
                model_names: tuple[str, ...]) -> dict[str, tuple[int, str] | None]:
    """The two tracks of a scene shown in the default blueprint (rows sorted by track, then frame).

    ``switching``: with ground truth, the track (a car when one qualifies) matched to a
    ground-truth box in at least 8 frames whose ground-truth heading turns most (at least
    20 degrees): the case where the turn models (CTRV, CTRA) should take over. Without a
    turning one, the track whose model probabilities move most after its first 3 frames.
    ``died``: the track with the most detections among those that died in the scene,
    preferring a death by the DW score (``died``: track id -> (frame, reason, ...), as the scene keeps it).
    """
    starts, ends = _track_runs(ids)
    car = TRACKING_CLASSES.index("car")
    turn_models = [j for j, m in enumerate(model_names) if m.startswith("CT")]
    best_turn: tuple[tuple, int, str] | None = None
    best_tv: tuple[float, int, str] | None = None
    best_died: tuple[tuple, int, str] | None = None
    for a, b in zip(starts.tolist(), ends.tolist()):
        tid, n = int(ids[a]), b - a
        if tid in died:
            hits = int(np.count_nonzero(matched[a:b]))
            key_d = ("DW" in died[tid][1], hits, n)  # a death by the DW score first: the lifecycle at work
            if best_died is None or key_d > best_died[0]:
                best_died = (key_d, tid, f"lived {n} frames with {hits} detections, then {died[tid][1]} "
                                         f"(frame {died[tid][0]})")
        if n < 6:
            continue
        m, fr = mu[a:b], frame_no[a:b]
        arg = np.argmax(m, axis=1)
        hops = [f"{model_names[arg[k - 1]]} -> {model_names[arg[k]]} at frame {int(fr[k])}"
                for k in range(1, n) if arg[k] != arg[k - 1]]
        hop_txt = ("most likely model " + ", ".join(hops[:5])) if hops else \
            f"most likely model stays {model_names[arg[0]]}"
        is_car = int(lab[a]) == car
        y = gt_yaw[a:b]
        ok = np.flatnonzero(~np.isnan(y))
        moves = float(np.abs(np.diff(m, axis=0)).sum()) > 0.2  # single-model classes never switch
        if len(ok) >= 8 and turn_models and moves:
            d = np.abs((np.diff(y[ok]) + np.pi) % (2 * np.pi) - np.pi)
            d[d > 0.6] = 0.0  # a jump of more than ~35 degrees in one step is a matching glitch, not a turn
            turn = float(d.sum())
            if turn >= np.radians(20.0) and np.count_nonzero(d > 0.05) >= 2:
                tm = m[:, turn_models].sum(axis=1)
                key = (is_car, turn)
                if best_turn is None or key > best_turn[0]:
                    moving = ok[1:][d > 0.05]
                    f0, f1 = int(fr[moving[0]]), int(fr[moving[-1]])
                    lo = int(np.argmin(tm[:max(moving[0], 1)])) if moving[0] > 0 else 0
                    hi = int(np.argmax(tm[moving[0]:moving[-1] + 1])) + moving[0]
                    best_turn = (key, tid, (
                        f"its ground-truth heading turns by {np.degrees(turn):.0f} degrees between frames {f0} and "
                        f"{f1}; P({'+'.join(model_names[j] for j in turn_models)}) goes from {tm[lo]:.2f} "
                        f"(frame {int(fr[lo])}) to {tm[hi]:.2f} (frame {int(fr[hi])}); {hop_txt}"))
        tv = 0.5 * float(np.abs(np.diff(m[3:], axis=0)).sum()) if n > 4 else 0.0
        key_tv = tv + (100.0 if is_car and tv > 0.05 else 0.0)
        if tv > 0 and (best_tv is None or key_tv > best_tv[0]):
            best_tv = (key_tv, tid, f"{hop_txt}; the probabilities move by {tv:.2f} in total over {n} frames")
    pick = best_turn if best_turn is not None else best_tv
    return {"switching": None if pick is None else (pick[1], pick[2]),
            "died": None if best_died is None else (best_died[1], best_died[2])}

"""RerunSink: streams the tracker's FrameReports into a Rerun recording (file and/or live viewer).

Layout and timelines: see :mod:`viewer.entities` (the documented, stable tree).

Scenes: one recording holds the whole run; scenes follow one another on the ``frame``
timeline (key frames numbered across the run) and on ``time``. To pick a scene: click its
"scene ... starts at frame N" line in the event log (the time cursor jumps there), or use
the frame ranges listed in ``scenes``; ``focus/about`` names the scene under the cursor.

Why not one recording per scene: the SDK writes one file per stream and .rrd files cannot
be concatenated (each ends with a footer); merging per-scene files at the end (``rerun rrd
merge``) holds all of the data in memory and costs ~0.5 s per 60 MB, and a run interrupted
during the merge would have no recording. And why not one timeline per scene: the footer's
chunk index, which Rerun keeps in memory until the file is closed, grows with chunks x
timelines; with a timeline per scene RSS grew by 10-30 MB per scene (measured), with the
two timelines by ~2 MB.

Cost: :meth:`RerunSink.on_frame` only queues the report (no copy: reports are immutable
snapshots). Every ``batch_frames`` frames (20 for files, 1 when streaming live) the queued
frames are converted with a handful of numpy operations per entity and sent with one
``send_columns`` call per entity, built straight from numpy buffers (:mod:`viewer._arrow`).
Per-track series are kept for the whole scene and sent at its end, one call per track and
series, as slices of one Arrow array per scene; they are written for tracks matched to at
least ``series_min_hits`` detections (default 3: the many one- and two-hit tracks born
from false detections are still drawn in 3D and listed in the event log, but get no plots
of their own; each per-track series costs one chunk, ~150 us of CPU and ~4 kB of file).
``points=False`` / ``ghosts=False`` leave out the LiDAR points / per-model boxes.

Memory: the file sink is attached when the stream is created, so nothing accumulates
beyond one batch of frames and one scene's per-track series, except Rerun's index of the
chunks written, kept for the file's footer (~2 MB per scene of the demo world; ``footer=False``
for very long runs). At every scene end the allocator returns freed memory to the system
(glibc ``malloc_trim``: Rerun's writer threads free what the logging thread allocated, and
without it RSS grew by ~17 MB per scene).

Robustness: a Ctrl-C arriving while the sink works is held until it is done (then raised
as usual), so a batch is never half sent; :meth:`RerunSink.close` (which ``run_tracker``
calls also on Ctrl-C and on errors) sends whatever is queued, flushes and closes the file, which then has its footer,
passes ``rerun rrd verify`` and holds every frame handed to :meth:`RerunSink.on_frame`.
"""

from __future__ import annotations

import collections
import os
import sys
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
from immmot.report import DET_INVALID, DET_KEPT, DET_NMS, DET_SCORE_FILTER, FrameReport
from immmot.state import MODEL_NAMES
from viewer import _arrow as A
from viewer import entities as E
from viewer import style as S
from viewer._common import reserve_file as _reserve_file
from viewer._common import reserve_folder as _reserve_folder
from viewer._common import safe_name as _safe_name
from viewer._common import sigint_deferred as _sigint_deferred
from viewer.blueprint import default_blueprint
from viewer.gt_match import GT_FN, GT_TP, GTMatcher

DEFAULT_GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"
_F32 = np.float32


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
    with every scene (measured: +17 MB per scene of the demo world, 0.8 GB over 40 scenes),
    although nothing is held. Returning it at every scene end keeps the RSS flat.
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


def _box_columns(boxes: np.ndarray, lengths: np.ndarray) -> list[A.Column]:
    """(n, 7) cx cy cz w l h yaw -> centres, half sizes (box x along l), quaternions about z."""
    b = np.asarray(boxes, np.float64).reshape(-1, 7)
    off = A.offsets_of(lengths)
    half = 0.5 * b[:, [4, 3, 5]]
    q = np.zeros((len(b), 4), _F32)
    q[:, 2] = np.sin(0.5 * b[:, 6])
    q[:, 3] = np.cos(0.5 * b[:, 6])
    return [A.listed(A.BOXES["centers"], A.fixed(b[:, :3], A.VEC3), off),
            A.listed(A.BOXES["half_sizes"], A.fixed(half, A.VEC3), off),
            A.listed(A.BOXES["quaternions"], A.fixed(q, A.VEC4), off)]


def _counts(frame_of: np.ndarray, K: int) -> np.ndarray:
    return np.bincount(frame_of, minlength=K).astype(np.int32)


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


class _Profile:
    """Optional CPU-time breakdown of the batch sends (``RerunSink.profile = {}`` to collect, ms totals)."""

    __slots__ = ("acc", "t", "name")

    def __init__(self, acc: dict[str, float] | None) -> None:
        self.acc, self.t, self.name = acc, time.thread_time(), None

    @staticmethod
    def start(acc: dict[str, float] | None) -> Callable[[str], None]:
        if acc is None:
            return lambda name: None
        return _Profile(acc)

    def __call__(self, name: str) -> None:
        now = time.thread_time()
        if self.name is not None:
            self.acc[self.name] = self.acc.get(self.name, 0.0) + 1e3 * (now - self.t)
        self.t, self.name = now, name


@dataclass(slots=True)
class _Row:
    """One frame: the report until its batch is sent, then only what the scene's series need."""

    frame_no: int
    timestamp: float
    scene_index: int
    report: FrameReport | None
    # filled when the batch is sent (per live track of the frame)
    ids: np.ndarray | None = None
    labels: np.ndarray | None = None
    mu: np.ndarray | None = None
    score: np.ndarray | None = None
    det_raw: np.ndarray | None = None
    det_dbse: np.ndarray | None = None
    matched: np.ndarray | None = None
    gt_yaw: np.ndarray | None = None  # yaw of the matched ground-truth box, nan if none


@dataclass(slots=True)
class _Scene:
    name: str
    first_frame: int
    rows: list[_Row] = field(default_factory=list)
    flushed: int = 0  # rows[:flushed] are sent (per-frame entities)
    died: dict[int, tuple[int, str]] = field(default_factory=dict)  # track id -> (frame_no, reason)


class RerunSink:
    """A :class:`immmot.run.Sink` writing a Rerun recording of the tracker's reports.

    ``path``: the ``.rrd`` file to write (missing parent folders are created; an existing
    file is refused unless ``force``). ``connect``: also (or only, with ``path=None``) stream
    live to a running viewer's gRPC proxy (``rerun+http://127.0.0.1:9876/proxy``,
    ``host:port`` or a port). ``points`` / ``ghosts``: include the LiDAR points / the
    per-model ghost boxes. ``trail_length``: centres per trail. ``batch_frames``: frames per
    ``send_columns`` batch (default 20 for a file, 1 when streaming). ``series_min_hits``:
    detections a track needs for its own time series. ``gt_distance``: centre distance (m)
    of the display-only ground-truth matching. ``footer=False``: no footer (chunk index) at
    the end of the file, for very long runs: Rerun keeps that index in memory until the file
    is closed (a few kB per chunk, ~2 MB per scene of the demo world); the file still loads
    in the viewer and with ``RrdReader(...).stream()``, but ``rerun rrd verify`` wants the
    footer (add it afterwards with ``rerun rrd optimize``).

    ``per_scene=True``: ``path`` is a folder and every scene goes to its own recording,
    ``<path>/<scene>.rrd``, closed (footer written, memory returned) when the next scene
    starts, so memory stays flat however many scenes a run has, and a scene is picked by
    opening its file (``immmot view <path>`` opens them all, one recording each). The folder
    must be new or empty (``force``: its ``.rrd`` files are replaced). Files only (no
    ``connect``).

    ``first_frame``: number of the first frame on the ``frame`` timeline (for a recording
    that continues a run, as the writer processes of :mod:`viewer.process_sink` do).
    """

    def __init__(self, path: str | os.PathLike | None, *, app_id: str = "immmot", connect: str | None = None,
                 points: bool = True, ghosts: bool = True, force: bool = False, trail_length: int = 10,
                 batch_frames: int | None = None, series_min_hits: int = 3, gt_distance: float = 2.0,
                 recording_name: str | None = None, model_names: tuple[str, ...] = MODEL_NAMES,
                 footer: bool = True, per_scene: bool = False, first_frame: int = 0) -> None:
        if path is None and connect is None:
            raise ValueError("RerunSink needs a path, a connect URL, or both")
        if per_scene and (path is None or connect is not None):
            raise InputError("one recording per scene needs a folder (--rrd) and no --connect")
        if trail_length < 2:
            raise ValueError(f"trail_length must be >= 2, got {trail_length}")
        if batch_frames is not None and batch_frames < 1:
            raise ValueError(f"batch_frames must be >= 1, got {batch_frames}")
        self.path = Path(path) if path is not None else None
        self.connect = grpc_url(connect) if connect is not None else None
        if self.connect is not None:
            check_listening(self.connect)
        self.points, self.ghosts = bool(points), bool(ghosts)
        self.trail_length = int(trail_length)
        self.batch_frames = int(batch_frames) if batch_frames else (1 if self.connect else 20)
        self.series_min_hits = int(series_min_hits)
        self.model_names = tuple(model_names)
        self._model_colors = [S.pack1(c) for c in S.model_colors(self.model_names)]
        self._gt = GTMatcher(gt_distance)
        self._closed = False
        self._first_frame = self._frame_no = int(first_frame)
        self._scene: _Scene | None = None
        self._scenes_seen: list[tuple[str, int, int]] = []  # (name, first frame, last frame)
        self._trail_hist: collections.deque = collections.deque(maxlen=self.trail_length - 1)
        self._hits: collections.Counter = collections.Counter()
        self._thresholds: dict[str, tuple[float, float]] = {}
        self._viewer_ms = np.nan  # ms per frame spent in this sink during the previous batch
        self._batches = 0
        self.seconds = 0.0  # total time spent in this sink
        self.profile: dict[str, float] | None = None  # set to {} for a CPU-time breakdown (ms per section)

        self.per_scene = bool(per_scene)
        self.files: list[Path] = []  # the recordings written (one, or one per scene)
        self._app_id, self._footer = app_id, footer
        self._bp = default_blueprint(self.model_names)
        if self.path is not None and self.per_scene:
            _reserve_folder(self.path, force)
        elif self.path is not None:
            _reserve_file(self.path, force)  # .rrd, no overwrite without force, folders created

        self.rec: rr.RecordingStream | None = None
        if self.per_scene:
            return  # a stream per scene, opened by its first frame
        self.recording_id = str(uuid.uuid4())
        self.rec = rr.RecordingStream(app_id, recording_id=self.recording_id)
        bp = self._bp
        if self.path is not None and self.connect is None:
            self.rec.save(self.path, default_blueprint=bp, write_footer=footer)
            self.files.append(self.path)
        elif self.path is None:
            self.rec.connect_grpc(self.connect, default_blueprint=bp)
        else:
            self.rec.set_sinks(rr.FileSink(str(self.path), write_footer=footer), rr.GrpcSink(self.connect),
                               default_blueprint=bp)
            self.files.append(self.path)
        self.rec.send_recording_name(recording_name or (self.path.stem if self.path is not None else "immmot live"))
        self._log_static()

    # ------------------------------------------------------------------ static content

    def _log_static(self) -> None:
        rec = self.rec
        rec.log(E.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(E.WORLD, rr.AnnotationContext([
            rr.AnnotationInfo(id=i, label=c, color=tuple(int(v) for v in S.CLASS_COLORS[i]))
            for i, c in enumerate(TRACKING_CLASSES)]), static=True)
        rec.log(E.EGO, rr.TransformAxes3D(2.0), static=True)
        rec.log(E.EGO_BODY, rr.Boxes3D(centers=[[1.3, 0.0, 0.8]], half_sizes=[[2.3, 0.95, 0.8]],
                                       colors=[(255, 255, 255)], radii=0.04, labels=["ego"]), static=True)
        if self.points:
            rec.log(E.LIDAR, rr.Points3D.from_fields(radii=0.04), static=True)
        thin, mid = 0.02, 0.035
        rec.log(E.DET_KEPT, rr.Boxes3D.from_fields(radii=mid), static=True)
        rec.log(E.DET_FILTERED, rr.Boxes3D.from_fields(radii=thin, colors=[S.pack1(S.FILTERED_RGBA)]), static=True)
        rec.log(E.DET_SUPPRESSED, rr.Boxes3D.from_fields(radii=thin, colors=[S.pack1(S.SUPPRESSED_RGB)]),
                static=True)
        rec.log(E.PRED_FUSED, rr.Boxes3D.from_fields(radii=thin, colors=[S.pack1(S.FUSED_RGB)]), static=True)
        if self.ghosts:
            for m, c in zip(self.model_names, self._model_colors):
                rec.log(E.pred_model(m), rr.Boxes3D.from_fields(radii=0.015, colors=[c]), static=True)
        rec.log(E.TRAILS, rr.LineStrips3D.from_fields(radii=0.05), static=True)
        rec.log(E.VELOCITY, rr.Arrows3D.from_fields(radii=0.05), static=True)
        for k in (1, 2):
            rec.log(E.association(k), rr.LineStrips3D.from_fields(radii=0.04, colors=[S.pack1(S.STAGE_RGB[k])]),
                    static=True)
        rec.log(E.GT, rr.Boxes3D.from_fields(radii=mid), static=True)
        rec.log(E.GT_FP, rr.Boxes3D.from_fields(radii=0.06, colors=[S.pack1(S.GT_FP_RGB)]), static=True)
        for path, names in ((E.STATS_DETECTIONS, E.STATS_DETECTIONS_SERIES), (E.STATS_TRACKS, E.STATS_TRACKS_SERIES),
                            (E.STATS_TIMING, E.STATS_TIMING_SERIES), (E.STATS_GT, E.STATS_GT_SERIES)):
            colors = [S.STATS_PALETTE[i % len(S.STATS_PALETTE)] for i in range(len(names))]
            rec.log(path, rr.SeriesLines(names=list(names), colors=colors), static=True)
        self._log_scenes_doc()

    def _log_scenes_doc(self) -> None:
        lines = ["# Scenes of this recording", "",
                 "Scenes follow one another on the `frame` timeline. Pick one by clicking its "
                 "\"scene ... starts at frame N\" line in the events log (the time cursor jumps there), "
                 "or move the time cursor into its range below.", "",
                 "| scene | frames (timeline `frame`) | key frames |", "|---|---|---|"]
        lines += [f"| {n} | {a} - {b} | {b - a + 1} |" for n, a, b in self._scenes_seen] or ["| (none yet) | | |"]
        self.rec.log(E.SCENES, rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)

    # ------------------------------------------------------------------ the sink protocol

    def on_frame(self, report: FrameReport) -> None:
        if self._closed:
            raise RuntimeError("RerunSink.on_frame after close()")
        with _sigint_deferred():
            self._on_frame(report)

    def _on_frame(self, report: FrameReport) -> None:
        t0 = time.perf_counter()
        frame = report.frame
        if self._scene is None or frame.scene != self._scene.name:
            self._end_scene()
            if self.per_scene:
                self._open_scene_file(frame.scene)
            self._scene = _Scene(frame.scene, self._frame_no)
            self._trail_hist.clear()
            self._hits = collections.Counter()
            self._gt.reset()
        scene = self._scene
        scene.rows.append(_Row(self._frame_no, float(frame.timestamp), int(frame.index), report))  # the commit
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
            self._end_scene()
        finally:
            try:
                self._close_stream()
            finally:
                self.seconds += time.perf_counter() - t0

    def _close_stream(self) -> None:
        """Flush and close the current stream (the file gets its footer)."""
        rec, self.rec = self.rec, None
        if rec is None:
            return
        try:
            rec.flush(timeout_sec=5.0 if self.connect else 1e38)
        except Exception as exc:  # a live viewer that went away must not cost the file
            warnings.warn(f"Rerun flush did not complete: {exc}", stacklevel=2)
        finally:
            rec.disconnect()

    def _open_scene_file(self, scene: str) -> None:
        """per_scene: close the previous scene's recording and start ``<folder>/<scene>.rrd``."""
        self._close_stream()
        _trim_heap()
        path = self.path / f"{_safe_name(scene)}.rrd"
        k = 2
        while path in self.files:  # a scene name seen again in this run: never overwrite its file
            path = self.path / f"{_safe_name(scene)}-{k}.rrd"
            k += 1
        self.recording_id = str(uuid.uuid4())
        self.rec = rr.RecordingStream(self._app_id, recording_id=self.recording_id)
        self.rec.save(path, default_blueprint=self._bp, write_footer=self._footer)
        self.rec.send_recording_name(scene)
        self.files.append(path)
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
        self._send_track_series(scene)
        if self.profile is not None:
            key = "per-track series (scene end)"
            self.profile[key] = self.profile.get(key, 0.0) + 1e3 * (time.thread_time() - c0)
        self._scenes_seen.append((scene.name, scene.first_frame, scene.rows[-1].frame_no))
        self._log_scenes_doc()
        _trim_heap()
        self._batches = 0
        self.seconds += time.perf_counter() - t0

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
        prof = _Profile.start(self.profile)
        reps = [r.report for r in rows]
        K = len(rows)
        send = self.rec.send_columns
        idx = self._times(rows)
        self._thresholds = reps[-1].thresholds

        prof("ego")
        # ego
        poses = np.stack([np.asarray(p.frame.ego_pose, np.float64) for p in reps])
        send(E.EGO, indexes=idx, columns=[
            A.uniform(A.TRANSFORM["translation"], A.fixed(poses[:, :3, 3], A.VEC3), 1, K),
            A.uniform(A.TRANSFORM["mat3x3"], A.fixed(poses[:, :3, :3].transpose(0, 2, 1).reshape(K, 9), A.MAT3),
                      1, K)])

        prof("lidar")
        # lidar
        if self.points:
            clouds = [p.frame.points for p in reps]
            n = np.array([0 if c is None else len(c) for c in clouds], np.int32)
            xyz = np.empty((int(n.sum()), 3), _F32)
            col = np.empty(len(xyz), np.uint32)
            a = 0
            for c, ln, gz in zip(clouds, n.tolist(), poses[:, 2, 3].tolist()):
                if ln:
                    xyz[a:a + ln] = c[:, :3]  # one strided copy per cloud, straight into the batch buffer
                    col[a:a + ln] = S.height_colors(xyz[a:a + ln, 2], gz)
                    a += ln
            send(E.LIDAR, indexes=idx, columns=[
                A.listed(A.POINTS["positions"], A.fixed(xyz, A.VEC3), n),
                A.listed(A.POINTS["colors"], A.colors(col), n)])

        prof("detections")
        # detections by preprocessing outcome
        dets = [p.frame.detections for p in reps]
        nd = np.array([len(d) for d in dets])
        d_frame = np.repeat(np.arange(K), nd)
        d_box = _cat([d.boxes for d in dets], (7,))
        d_lab = _cat([d.label for d in dets], (), np.int64)
        d_reason = _cat([p.det_reason for p in reps], (), np.int8)
        d_raw = _cat([p.det_score_raw for p in reps])
        d_dbse = _cat([p.det_score for p in reps])
        d_off = np.r_[0, np.cumsum(nd)]
        for path, code in ((E.DET_KEPT, DET_KEPT), (E.DET_FILTERED, DET_SCORE_FILTER), (E.DET_SUPPRESSED, DET_NMS)):
            sel = np.flatnonzero(d_reason == code)
            ln = _counts(d_frame[sel], K)
            send(path, indexes=idx, columns=[
                *_box_columns(d_box[sel], ln),
                A.listed(A.BOXES["class_ids"], A.u16(d_lab[sel]), ln),
                A.listed(A.BOXES["labels"], A.utf8(_score_labels(d_raw[sel], d_dbse[sel])), ln)])

        prof("predictions")
        # predictions (fused and per model)
        npred = np.array([len(p.pred_id) for p in reps])
        p_box = _cat([p.pred_box for p in reps], (7,))
        p_lab = _cat([p.pred_label for p in reps], (), np.int64)
        p_off = np.r_[0, np.cumsum(npred)]
        send(E.PRED_FUSED, indexes=idx, columns=[
            *_box_columns(p_box, npred), A.listed(A.BOXES["class_ids"], A.u16(p_lab), npred)])
        if self.ghosts:
            M = len(self.model_names)
            p_frame = np.repeat(np.arange(K), npred)
            pm_box = _cat([p.pred_model_box for p in reps], (M, 7))
            pm_mask = _cat([p.model_mask for p in reps], (M,), bool)
            for m, name in enumerate(self.model_names):
                sel = np.flatnonzero(pm_mask[:, m])
                send(E.pred_model(name), indexes=idx, columns=_box_columns(pm_box[sel, m], _counts(p_frame[sel], K)))

        prof("tracks")
        # tracks
        nt = np.array([len(p.track_id) for p in reps])
        t_ids = _cat([p.track_id for p in reps], (), np.int64)
        t_lab = _cat([p.track_label for p in reps], (), np.int64)
        t_box = _cat([p.track_box for p in reps], (7,))
        t_score = _cat([p.track_score for p in reps])
        t_status = _cat([p.track_status for p in reps], (), np.int8)
        names = reps[-1].status_names
        active = t_status == (names.index("active") if "active" in names else 1)
        colors = np.where(active, S.CLASS_PACKED[t_lab], S.CLASS_PACKED_DIM[t_lab])
        tail = np.where(np.isnan(t_score), 102, _score_idx(t_score))
        txt = _SCORE_TXT + [""]
        letters = np.where(active, " A ", " T ").tolist()
        labels = [f"{i}{s}{txt[k]}" for i, s, k in zip(t_ids.tolist(), letters, tail.tolist())]
        t_off = A.offsets_of(nt)
        send(E.TRACKS_3D, indexes=idx, columns=[
            *_box_columns(t_box, nt), A.listed(A.BOXES["colors"], A.colors(colors), t_off),
            A.listed(A.BOXES["class_ids"], A.u16(t_lab), t_off),
            A.listed(A.BOXES["labels"], A.utf8(labels), t_off),
            A.listed(A.BOXES["radii"], A.pa_f32(np.where(active, 0.07, 0.035)), t_off)])
        vel = np.zeros((len(t_ids), 3), _F32)
        vel[:, :2] = _cat([p.track_velocity for p in reps], (2,))
        send(E.VELOCITY, indexes=idx, columns=[
            A.listed(A.ARROWS["origins"], A.fixed(t_box[:, :3], A.VEC3), t_off),
            A.listed(A.ARROWS["vectors"], A.fixed(vel, A.VEC3), t_off),
            A.listed(A.ARROWS["colors"], A.colors(S.CLASS_PACKED[t_lab]), t_off)])
        prof("trails")
        self._send_trails(rows, nt, t_ids, t_lab, t_box[:, :3], idx)

        prof("associations")
        # associations: fused prediction -> raw detection, per stage
        for k in (1, 2):
            pairs = [getattr(p, f"stage{k}").pairs for p in reps]
            npairs = np.array([len(x) for x in pairs], np.int32)
            a = _cat([p_box[p_off[f] + x[:, 0], :3] for f, x in enumerate(pairs)], (3,))
            b = _cat([d_box[d_off[f] + x[:, 1], :3] for f, x in enumerate(pairs)], (3,))
            pts = np.stack([a, b], axis=1).reshape(-1, 3)
            send(E.association(k), indexes=idx,
                 columns=[A.listed(A.STRIPS["strips"], A.strips(pts, np.full(len(a), 2, np.int32)), npairs)])

        prof("per-frame loop (gt match, events, stats)")
        # ground truth (display-only matching), lifecycle events, per-frame stats; per frame, in order
        g_box, g_col, g_lab, g_txt, n_g = [], [], [], [], np.zeros(K, np.int32)
        fp_box, fp_txt, n_fp = [], [], np.zeros(K, np.int32)
        ev_txt: list[str] = []
        ev_lvl: list[str] = []
        ev_frame: list[int] = []
        stats = np.full((K, 4), None, object)
        any_gt = False
        gt_colors = np.array([S.pack1(S.GT_TP_RGB), S.pack1(S.GT_FN_RGB), S.pack1(S.GT_IDSW_RGB)], np.uint32)
        t_start = np.r_[0, np.cumsum(nt)]
        for f, (row, rep) in enumerate(zip(rows, reps)):
            sl = slice(t_start[f], t_start[f + 1])
            ids, lab = t_ids[sl], t_lab[sl]
            frame = rep.frame
            texts, levels = [], []
            if row.frame_no == scene.first_frame:
                texts.append(f"scene {scene.name} starts at frame {row.frame_no}")
                levels.append("INFO")
            out = np.flatnonzero(rep.track_output)
            gtc = np.full(4, np.nan)
            gt_yaw = np.full(len(ids), np.nan)
            if frame.gt is not None:
                any_gt = True
                gm = self._gt.match(frame.gt, rep.track_box[out], lab[out], ids[out])
                g = frame.gt
                g_box.append(g.boxes[gm.gt_rows])
                g_col.append(gt_colors[gm.gt_status])
                g_lab.append(g.label[gm.gt_rows])
                g_txt += [("FN" if s == GT_FN else f"TP {t}" if s == GT_TP else f"IDSW {p} -> {t}")
                          for s, t, p in zip(gm.gt_status.tolist(), gm.gt_track.tolist(), gm.gt_prev_track.tolist())]
                n_g[f] = len(gm.gt_rows)
                fp = out[gm.fp_rows]
                fp_box.append(rep.track_box[fp])
                fp_txt += [f"FP {i}" for i in ids[fp].tolist()]
                n_fp[f] = len(fp)
                for j in gm.id_switches.tolist():
                    gi = int(gm.gt_rows[j])
                    texts.append(f"id switch: ground truth {g.instance[gi][:8]} ({TRACKING_CLASSES[int(g.label[gi])]})"
                                 f" is now track {int(gm.gt_track[j])}, was track {int(gm.gt_prev_track[j])}")
                    levels.append("ERROR")
                gtc = np.array([gm.tp, gm.fp, gm.fn, gm.idsw], np.float64)
                hit = gm.track_gt >= 0
                gt_yaw[out[hit]] = g.boxes[gm.gt_rows[gm.track_gt[hit]], 6]
            # lifecycle events, with the hits each track had
            matched_now = np.asarray(rep.track_time_since_update) == 0
            self._hits.update(ids[matched_now].tolist())
            ev = rep.events
            born = 0
            if len(ev):
                cls_of = dict(zip(ids.tolist(), lab.tolist()))
                cls_of.update(zip(rep.died_id.tolist(), rep.died_label.tolist()))
                hits = self._hits
                for tid, kind, why in zip(ev.track_id.tolist(), ev.kind, ev.reason):
                    h = hits.get(tid, 0)
                    if kind == "born":
                        born += 1
                        level = "DEBUG"
                    elif kind == "died":
                        level = "WARN" if h >= self.series_min_hits else "DEBUG"
                        scene.died[tid] = (row.frame_no, why)
                    elif kind == "demoted":
                        level = "WARN"
                    else:
                        level = "INFO"
                    cname = TRACKING_CLASSES[cls_of[tid]] if tid in cls_of else "?"
                    texts.append(f"track {tid} ({cname}, {h} hits) " + (why if why.startswith(kind) else
                                                                          f"{kind}: {why}"))
                    levels.append(level)
            ev_txt += texts
            ev_lvl += levels
            ev_frame += [f] * len(texts)
            # per-frame global series
            reason = rep.det_reason
            n_kept = int(np.count_nonzero(reason == DET_KEPT))
            n_nms = int(np.count_nonzero(reason == DET_NMS))
            n_det = len(reason)
            n_act = int(np.count_nonzero(active[sl]))
            tm = rep.timings_ms
            stats[f, 0] = np.array([n_det, n_det - np.count_nonzero(reason == DET_INVALID), n_kept + n_nms, n_kept],
                                   np.float64)
            stats[f, 1] = np.array([len(ids) - n_act, n_act, len(out), born, len(rep.died_id)], np.float64)
            stats[f, 2] = np.array([tm.get(k, np.nan) for k in E.TIMING_STAGES] + [self._viewer_ms], np.float64)
            stats[f, 3] = gtc
            # what the scene's per-track series need (references into the report, no copies)
            td = np.asarray(rep.track_det)
            upd = (td >= 0) & matched_now
            det_raw = np.full(len(ids), np.nan)
            det_dbse = np.full(len(ids), np.nan)
            det_raw[upd] = rep.det_score_raw[td[upd]]
            det_dbse[upd] = rep.det_score[td[upd]]
            row.ids, row.labels, row.mu, row.score = ids, lab, rep.track_mu, rep.track_score
            row.det_raw, row.det_dbse, row.matched, row.gt_yaw = det_raw, det_dbse, upd, gt_yaw

        prof("gt, stats, events: send")
        z = np.zeros((0, 7))
        send(E.GT, indexes=idx, columns=[
            *_box_columns(_cat(g_box, (7,)) if g_box else z, n_g),
            A.listed(A.BOXES["colors"], A.colors(_cat(g_col, (), np.uint32)), n_g),
            A.listed(A.BOXES["class_ids"], A.u16(_cat(g_lab, (), np.int64)), n_g),
            A.listed(A.BOXES["labels"], A.utf8(g_txt), n_g)])
        send(E.GT_FP, indexes=idx, columns=[
            *_box_columns(_cat(fp_box, (7,)) if fp_box else z, n_fp),
            A.listed(A.BOXES["labels"], A.utf8(fp_txt), n_fp)])
        for k, path in enumerate(E.STATS_ENTITIES):
            if path == E.STATS_GT and not any_gt:
                continue
            vals = np.stack(stats[:, k]).astype(np.float64)
            send(path, indexes=idx, columns=[A.uniform(A.SCALARS["scalars"], A.pa_f64(vals), vals.shape[1], K)])
        if ev_txt:
            fr = np.array(ev_frame)
            send(E.EVENTS, indexes=[t.take(fr) for t in idx],
                 columns=[A.uniform(A.TEXTLOG["text"], A.utf8(ev_txt), 1, len(ev_txt)),
                          A.uniform(A.TEXTLOG["level"], A.utf8(ev_lvl), 1, len(ev_txt))])
        prof("drop")
        for r in rows:
            r.report = None  # sent: drop the points and boxes
        prof("")
        scene.flushed += K
        self._batches += 1
        if self._batches % TRIM_EVERY_BATCHES == 0:
            _trim_heap()
        self._viewer_ms = 1e3 * (time.perf_counter() - t0) / K

    def _send_trails(self, rows: list[_Row], nt: np.ndarray, ids: np.ndarray, labels: np.ndarray,
                     centers: np.ndarray, idx: list[A.Time]) -> None:
        """Last ``trail_length`` centres of every live track at every frame of the batch, vectorised.

        A track is alive on consecutive frames, so in the (id, frame)-sorted rows of the
        history window its previous centres are the rows just before it.
        """
        K, N = len(rows), self.trail_length
        hist = list(self._trail_hist)
        H = len(hist)
        h_n = np.array([len(h[0]) for h in hist] + nt.tolist(), np.int64)
        all_ids = np.concatenate([h[0] for h in hist] + [ids])
        all_lab = np.concatenate([h[1] for h in hist] + [labels])
        all_c = np.concatenate([h[2] for h in hist] + [np.asarray(centers, _F32)])
        fidx = np.repeat(np.arange(H + K), h_n)
        order = np.lexsort((fidx, all_ids))
        ids_s, f_s = all_ids[order], fidx[order]
        n = len(order)
        new = np.ones(n, bool)
        new[1:] = ids_s[1:] != ids_s[:-1]
        grp_start = np.maximum.accumulate(np.where(new, np.arange(n), 0)) if n else np.zeros(0, np.int64)
        p = np.flatnonzero(f_s >= H)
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
        self.rec.send_columns(E.TRAILS, indexes=idx, columns=[
            A.listed(A.STRIPS["strips"], A.strips(pts, ln), per_frame),
            A.listed(A.STRIPS["colors"], A.colors(S.CLASS_PACKED[all_lab[order][p]]), per_frame)])
        # keep the last N-1 frames as history for the next batch
        bounds = np.r_[0, np.cumsum(nt)]
        for f in range(K):
            sl = slice(bounds[f], bounds[f + 1])
            self._trail_hist.append((ids[sl], labels[sl], np.asarray(centers[sl], _F32)))

    # ------------------------------------------------------------------ per-track series (scene end)

    def _send_track_series(self, scene: _Scene) -> None:
        rows = [r for r in scene.rows if r.ids is not None]
        n = np.array([len(r.ids) for r in rows], np.int64)
        if not rows or n.sum() == 0:
            self._send_focus(scene, None)
            return
        ids = np.concatenate([r.ids for r in rows])
        rep = np.repeat(np.arange(len(rows)), n)
        uid = np.unique(ids)
        hits = np.array([self._hits.get(int(i), 0) for i in uid])
        sel = np.flatnonzero(np.isin(ids, uid[hits >= self.series_min_hits]))
        if not len(sel):
            self._send_focus(scene, None)
            return
        order = sel[np.lexsort((rep[sel], ids[sel]))]  # by track, then frame
        ro = rep[order]
        ser = _SceneSeries(self, scene.name, ids[order],
                           np.array([r.frame_no for r in rows])[ro], np.array([r.timestamp for r in rows])[ro])
        lab = np.concatenate([r.labels for r in rows])[order]
        mu = np.concatenate([r.mu for r in rows])[order]
        score = np.concatenate([r.score for r in rows])[order].astype(np.float64)
        matched = np.concatenate([r.matched for r in rows])[order]
        det = np.column_stack([np.concatenate([r.det_raw for r in rows])[order],
                               np.concatenate([r.det_dbse for r in rows])[order]])
        thr = np.full((len(order), 2), np.nan)
        for ci, cname in enumerate(TRACKING_CLASSES):
            if cname in self._thresholds:
                thr[lab == ci] = self._thresholds[cname]
        ser.send("imm", mu, list(self.model_names), self._model_colors, E.track_imm)
        is_dw = ~np.isnan(thr[:, 0]) & ~np.isnan(score)
        ser.send("dw", np.column_stack([score, thr]), list(E.DW_SERIES), [S.pack1(c) for c in S.DW_SERIES_RGB],
                 E.track_dw, mask=is_dw)
        other = ~is_dw & ~np.isnan(score)  # confidence-style lifecycle scores: no thresholds to draw
        ser.send("dw", score[:, None], ["lifecycle score"], [S.pack1(S.DW_SERIES_RGB[0])], E.track_dw, mask=other)
        ser.send("det_score", det, list(E.DET_SCORE_SERIES), [S.pack1(c) for c in S.DET_SCORE_RGB],
                 E.track_det_score, mask=matched, points=True)
        self._send_focus(scene, (ser, lab, mu, np.concatenate([r.gt_yaw for r in rows])[order], matched))

    def _send_focus(self, scene: _Scene, data: tuple | None) -> None:
        first, last = scene.rows[0], scene.rows[-1]
        lines = [f"# {scene.name}: frames {first.frame_no} - {last.frame_no} ({len(scene.rows)} key frames)", "",
                 "## Tracks in focus", ""]
        if data is None:
            lines.append("No track of this scene was matched to enough detections to be plotted.")
        else:
            ser, lab, mu, gt_yaw, matched = data
            picks = _pick_focus(ser.ids, lab, mu, ser.frame_no, gt_yaw, matched, scene.died, self.model_names)
            for kind, pick in picks.items():
                if pick is None:
                    lines.append(f"* **{kind}**: no candidate in this scene.")
                    continue
                tid, why = pick
                ser.copy_track(tid, kind)
                cname = TRACKING_CLASSES[int(lab[np.flatnonzero(ser.ids == tid)[0]])]
                lines.append(f"* **{kind}**: track {tid} ({cname}): {why}. Its own series: `tracks/{tid}/imm`, "
                             f"`tracks/{tid}/dw`, `tracks/{tid}/det_score`.")
        lines += ["", "Other tracks: drag `tracks/<id>/...` from the streams panel into a plot, or set a plot's "
                  "entity filter to `/tracks/<id>/**` (the id is the first number of a track box's label)."]
        self.rec.send_columns(E.FOCUS_ABOUT, indexes=self._times([first]), columns=[
            A.uniform(A.TEXTDOC["text"], A.utf8(["\n".join(lines)]), 1, 1),
            A.uniform(A.TEXTDOC["media_type"], A.utf8([str(rr.MediaType.MARKDOWN)]), 1, 1)])


class _SceneSeries:
    """Per-track series of one scene: one Arrow array per series kind, sliced per track.

    Per-track entities carry the ``frame`` timeline only (every extra column costs each of
    the many per-track calls and every chunk's entry in the file's footer); the focus copies
    carry ``time`` as well.
    """

    def __init__(self, sink: RerunSink, scene: str, ids: np.ndarray, frame_no: np.ndarray, ts: np.ndarray) -> None:
        self.sink, self.scene = sink, scene
        self.ids, self.frame_no, self.ts = ids, frame_no, ts
        self.sent: list[tuple[str, np.ndarray, np.ndarray, list[A.Column]]] = []

    def send(self, kind: str, values: np.ndarray, names: list[str], colors: list[int],
             path_of: Callable[[int], str], mask: np.ndarray | None = None, points: bool = False) -> None:
        rows = np.flatnonzero(mask) if mask is not None else np.arange(len(self.ids))
        if not len(rows):
            return
        R, W = len(rows), values.shape[1]
        vals = A.pa_f64(np.ascontiguousarray(values[rows], np.float64))
        d = A.SPOINTS if points else A.LINES
        cols = [A.uniform(A.SCALARS["scalars"], vals, W, R),
                A.uniform(d["names"], A.utf8(names * R), W, R),
                A.uniform(d["colors"], A.colors(np.tile(np.asarray(colors, np.uint32), R)), W, R)]
        times = [A.sequence(E.TIMELINE_FRAME, self.frame_no[rows])]
        ids = self.ids[rows]
        starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
        ends = np.r_[starts[1:], len(ids)]
        send = self.sink.rec.send_columns
        for a, b, tid in zip(starts.tolist(), ends.tolist(), ids[starts].tolist()):
            send(path_of(tid), indexes=[t.slice(a, b - a) for t in times], columns=[c.slice(a, b - a) for c in cols])
        self.sent.append((kind, ids, rows, cols))

    def copy_track(self, tid: int, focus_kind: str) -> None:
        """Send the series of one track again under ``focus/<focus_kind>/<kind>`` (with every timeline)."""
        for kind, ids, rows, cols in self.sent:
            hit = np.flatnonzero(ids == tid)
            if not len(hit):
                continue
            a, n = int(hit[0]), len(hit)
            r = rows[a:a + n]
            times = [A.sequence(E.TIMELINE_FRAME, self.frame_no[r]), A.timestamp(E.TIMELINE_TIME, self.ts[r])]
            self.sink.rec.send_columns(E.focus(focus_kind, kind), indexes=times, columns=[c.slice(a, n) for c in cols])


def _pick_focus(ids: np.ndarray, lab: np.ndarray, mu: np.ndarray, frame_no: np.ndarray, gt_yaw: np.ndarray,
                matched: np.ndarray, died: dict[int, tuple[int, str]],
                model_names: tuple[str, ...]) -> dict[str, tuple[int, str] | None]:
    """The two tracks of a scene shown in the default blueprint (rows sorted by track, then frame).

    ``switching``: with ground truth, the track (a car when one qualifies) matched to a
    ground-truth box in at least 8 frames whose ground-truth heading turns most (at least
    20 degrees): the case where the turn models (CTRV, CTRA) should take over. Without a
    turning one, the track whose model probabilities move most after its first 3 frames.
    ``died``: the track with the most detections among those that died in the scene,
    preferring a death by the DW score.
    """
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    ends = np.r_[starts[1:], len(ids)]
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

"""RecordingProcess: the Rerun recording written by writer child processes.

Why: Rerun 0.41 keeps memory for every chunk written (the footer's chunk index, and ~40 B
per chunk even without a footer) and does not give it back when a stream is closed; the
one dependable way to return it is to let the process that wrote end. So the tracking
process only hands its FrameReports (immutable, picklable) to a child process that runs a
:class:`viewer.logger.RerunSink`; with ``per_scene=True`` every scene gets a fresh child,
closed (its file gets its footer) when the next scene starts, so no process lives longer
than one scene's recording and the tracking process never imports rerun. Most of the
logging work moves off the tracking thread onto another core, at the price of more CPU in
all (pickling, unpickling): faster only when a core is free (benchmarks/bench_viewer.py
measures both).

Transport: every frame is pickled on the tracking thread (errors raise right there) and put
into a bounded queue (``queue_frames``, default 32): when the writer is slower, ``on_frame``
waits, so memory stays bounded. Only the reports cross; the recording's content is exactly
the in-process sink's (same entity tree, same ``frame`` numbering across scenes).

Start method: ``forkserver``, preloading :mod:`viewer._writer_boot` (rerun, numpy, pyarrow
and the sink's modules, imported once, ~2 s, while the tracker loads its data): a writer
then starts in ~10-40 ms (~20 ms of it blocking the tracker). ``fork`` from the tracking process (numba, rerun and BLAS threads)
is not safe, and ``spawn`` pays ~2 s of interpreter and imports per writer. The forkserver
never records anything (its memory stays flat); the writers it forks ignore SIGINT from
their first instruction. The caller's ``__main__`` is not re-imported in the writers (it is
not needed, and a script without a ``__main__`` guard would run again in each of them).

Guarantees (those of RerunSink): a Ctrl-C reaches the whole process group (so does a
terminal's SIGHUP); the writers ignore SIGINT, SIGTERM and SIGHUP, and the tracking process's
``close()`` (which ``run_tracker`` calls on Ctrl-C and errors too) closes them, so every file
passes ``rerun rrd verify`` and holds every frame handed to :meth:`RecordingProcess.on_frame`.
One recording per scene: each writer writes its file under a hidden temporary name, which the
tracking process renames when the writer has closed it (a failed writer's file is removed).
An error in a writer is raised in the tracking process (at the next ``on_frame`` or at
``close``) as :class:`RecordingProcessError` with the writer's message and traceback, or as
itself when it is a user-facing :class:`immmot.errors.ImmmotError` (a write that failed: one
line naming the file); a writer that dies (killed, crashed) is reported by exit code or
signal, never waited for; a writer that stops consuming for ``timeout`` seconds is killed and
reported. Overwrites are refused (without ``force``) in the tracking process before any writer
starts. ``close()`` is idempotent.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import pickle
import queue
import signal
import sys
import threading
import time
import traceback
import weakref
from pathlib import Path

import numpy as np

from immmot.errors import ImmmotError
from immmot.io.atomic import OutputError, place, temp_name, writing
from immmot.state import MODEL_NAMES
from viewer._common import (KEY_FRAME_HZ, STOP_SIGNALS, point_mode, reserve_file, reserve_folder, scene_file,
                            series_file, sigint_deferred)

PRELOAD = ["viewer._writer_boot"]
CLOSING_AT_ONCE = 2  # writers still finishing their file while the next scene's runs


class RecordingProcessError(RuntimeError):
    """A writer process failed, died or stopped responding (its message and traceback included)."""


class _RemoteTraceback(Exception):
    def __init__(self, tb: str) -> None:
        super().__init__(tb)
        self.tb = tb

    def __str__(self) -> str:
        return "\n\n(in the writer process)\n" + self.tb


# ---------------------------------------------------------------------------------------- starting


def _context(start_method: str | None):
    method = start_method or ("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    ctx = mp.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(PRELOAD)
    return ctx


def start_forkserver(ctx) -> None:
    """Start the forkserver now, without waiting for it (its preload overlaps the caller's work).

    SIGTERM and SIGHUP are blocked while it (and multiprocessing's resource tracker) start, so that
    both, and every writer the forkserver forks, inherit them blocked: a terminal's SIGHUP reaches
    the whole process group, and the tracking process, not they, must decide when the writers end
    (a dead forkserver leaves its writers' exits unknown, a dead resource tracker prints tracebacks).
    A signal arriving meanwhile is delivered to the caller right after."""
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        with _blocked(STOP_SIGNALS):
            forkserver.ensure_running()


@contextlib.contextmanager
def _blocked(signals: tuple[int, ...]):
    """Block ``signals`` in this thread (inherited by the processes started meanwhile); pending ones
    are delivered when the block ends."""
    if not signals or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


_launch_lock = threading.Lock()


@contextlib.contextmanager
def _without_main():
    """While starting a writer: leave the caller's ``__main__`` out of what the child re-imports."""
    from multiprocessing import spawn

    real = spawn.get_preparation_data

    def prep(name):
        d = real(name)
        d.pop("init_main_from_path", None)
        d.pop("init_main_from_name", None)
        return d

    with _launch_lock:
        spawn.get_preparation_data = prep
        try:
            yield
        finally:
            spawn.get_preparation_data = real


def _exit_text(code: int | None) -> str:
    if code is None:
        return "is still running"
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def _proc_mb(*keys: str) -> dict[str, float]:
    """Fields of /proc/self/status and smaps_rollup in MB (Linux; empty elsewhere)."""
    out: dict[str, float] = {}
    for name in ("/proc/self/status", "/proc/self/smaps_rollup"):
        try:
            with open(name) as f:
                for line in f:
                    k, _, v = line.partition(":")
                    if k in keys and v.strip().endswith("kB"):
                        out[k] = out.get(k, 0.0) + int(v.split()[0]) / 1024.0
        except OSError:
            pass
    return out


_NO_PAIRS, _NO_COSTS = np.zeros((0, 2), np.int64), np.zeros(0)


def _for_writer(report, points: bool):
    """The report as sent to a writer: without what the recording never shows.

    The association stages' compared pairs and their costs are not recorded (the sink draws the
    matched pairs), nor the LiDAR points with ``points=False``.
    """
    s1, s2, frame = report.stage1, report.stage2, report.frame
    kw = {"stage1": dataclasses.replace(s1, compared=_NO_PAIRS, compared_cost=_NO_COSTS),
          "stage2": dataclasses.replace(s2, compared=_NO_PAIRS, compared_cost=_NO_COSTS)}
    if not points and frame.points is not None:
        kw["frame"] = dataclasses.replace(frame, points=None)
    return dataclasses.replace(report, **kw)


# ---------------------------------------------------------------------------------------- the child


def _child_main(q, conn) -> None:
    """A writer process: ``open`` a RerunSink, log every ``frame``, ``close``; report back."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # already so from the forkserver; here for spawn
    for s in STOP_SIGNALS:  # the tracking process stops its writers (a terminal's SIGHUP reaches the group)
        signal.signal(s, signal.SIG_IGN)
    t_enter = time.time()
    sink = None
    parent = mp.parent_process()
    try:
        while True:
            try:
                data = q.get(timeout=1.0)
            except queue.Empty:
                if parent is not None and not parent.is_alive():
                    break  # the tracking process is gone: finish the file with what it sent
                continue
            msg = pickle.loads(data)
            kind = msg[0]
            if kind == "frame":
                sink.on_frame(msg[1])
            elif kind == "open":
                from viewer.logger import RerunSink

                _, path, name, first_frame, opts = msg
                sink = RerunSink(path, force=True, recording_name=name, first_frame=first_frame, **opts)
            elif kind == "close":
                break
            elif kind == "raise":  # tests: an error inside the writer
                raise RuntimeError(msg[1])
        if sink is not None:
            sink.close()
        mem = _proc_mb("VmHWM", "VmRSS", "Pss", "Private_Clean", "Private_Dirty")
        conn.send(("done", {
            "frames": 0 if sink is None else sink.frames_logged, "seconds": 0.0 if sink is None else sink.seconds,
            "cpu_seconds": time.process_time(),  # the writer's CPU (all its threads: unpickling, logging, Rerun's)
            "pid": os.getpid(), "t_enter": t_enter, "hwm_mb": mem.get("VmHWM", float("nan")),
            "rss_mb": mem.get("VmRSS", float("nan")), "pss_mb": mem.get("Pss", float("nan")),
            "private_mb": mem.get("Private_Clean", 0.0) + mem.get("Private_Dirty", 0.0)}))
    except BaseException as exc:  # noqa: BLE001 - everything goes back to the parent
        tb = traceback.format_exc()
        if sink is not None:
            with contextlib.suppress(BaseException):
                sink.close()  # keep what was written readable
        with contextlib.suppress(BaseException):
            conn.send(("error", f"{type(exc).__name__}: {exc}", tb, exc if isinstance(exc, ImmmotError) else None))
        sys.exit(1)


# ---------------------------------------------------------------------------------------- one writer


class _Writer:
    """The tracking process's handle of one writer process (one recording)."""

    def __init__(self, ctx, queue_frames: int, timeout: float) -> None:
        self.q = ctx.Queue(maxsize=queue_frames)
        self.conn, child_conn = ctx.Pipe(duplex=False)
        self.timeout = timeout
        self.path: Path | None = None  # the file the writer writes
        self.final: Path | None = None  # per scene: the name it gets once closed (``path`` is a temporary name)
        self.frames = 0
        self.result: dict | None = None
        self.error: RecordingProcessError | ImmmotError | None = None
        self.reported = False
        self.released = False
        self.proc = ctx.Process(target=_child_main, args=(self.q, child_conn), name="immmot-rrd-writer",
                                daemon=False)
        t0 = time.perf_counter()
        self.t_start = time.time()
        with _without_main():
            self.proc.start()
        self.start_seconds = time.perf_counter() - t0
        child_conn.close()

    def what(self) -> str:
        return f"the recording writer process (pid {self.proc.pid}) of {self.final or self.path}"

    def _user_error(self, exc: ImmmotError) -> None:
        """A user-facing error of the writer, raised as itself (naming the file by its final name)."""
        if self.error is None:
            if isinstance(exc, OutputError) and self.final is not None and self.path is not None:
                if exc.path == self.path:
                    exc = OutputError(self.final, exc.reason, exc.what)
                elif exc.path == series_file(self.path):
                    exc = OutputError(series_file(self.final), exc.reason, exc.what)
            self.error = exc

    def _fail(self, text: str, tb: str | None = None) -> None:
        if self.error is None:
            self.error = RecordingProcessError(text)
            if tb:
                self.error.__cause__ = _RemoteTraceback(tb)

    def poll(self, timeout: float = 0.0) -> bool:
        """Collect what the child reported; True once it is finished (done, failed or dead)."""
        if self.result is not None or self.error is not None:
            return True
        ready = mpc.wait([self.conn, self.proc.sentinel], timeout)
        if self.conn in ready or self.proc.sentinel in ready:
            try:
                while self.conn.poll():
                    msg = self.conn.recv()
                    if msg[0] == "done":
                        self.result = msg[1]
                    elif msg[0] == "error" and len(msg) > 3 and msg[3] is not None:
                        self._user_error(msg[3])
                    elif msg[0] == "error":
                        self._fail(f"{self.what()} failed: {msg[1]}", msg[2])
            except (EOFError, OSError):
                pass
            if self.result is None and self.error is None and self.proc.sentinel in ready:
                self.proc.join(1.0)
                self._fail(f"{self.what()} {_exit_text(self.proc.exitcode)} before finishing its recording "
                           f"({self.frames} frames sent; the file may be incomplete)")
        return self.result is not None or self.error is not None

    def send(self, data: bytes) -> None:
        """Queue one pickled message; waits while the queue is full, raises if the writer is gone."""
        deadline = time.monotonic() + self.timeout
        while True:
            if self.poll():
                if self.error is None:
                    self._fail(f"{self.what()} finished unexpectedly")
                self.reported = True
                raise self.error
            try:
                self.q.put(data, timeout=0.25)
                return
            except queue.Full:
                if time.monotonic() > deadline:
                    self.kill()
                    self._fail(f"{self.what()} took no frame for {self.timeout:.0f} s; stopped it")
                    self.reported = True
                    raise self.error from None

    def wait(self, timeout: float | None = None) -> None:
        """Wait until the writer has finished (after ``close`` was sent); kill it after ``timeout``."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while not self.poll(0.5):
            if time.monotonic() > deadline:
                self.kill()
                self._fail(f"{self.what()} did not finish its recording within {self.timeout:.0f} s; stopped it")

    def kill(self) -> None:
        if not self.released and self.proc.exitcode is None:
            with contextlib.suppress(Exception):
                self.proc.kill()
                self.proc.join(5.0)

    def release(self) -> None:
        """Free the queue and the process handle (never blocks on a dead reader; idempotent)."""
        if self.released:
            return
        if self.result is not None:
            self.proc.join(5.0)
        if self.proc.exitcode is None:
            self.kill()
        self.q.cancel_join_thread()  # what is still buffered for a dead child is dropped, not waited for
        self.q.close()
        self.conn.close()
        with contextlib.suppress(Exception):
            self.proc.close()
        self.released = True


def _abandon(writers: list[_Writer]) -> None:
    """At exit or garbage collection without ``close()``: finish the writers' files, quietly."""
    for w in writers:
        with contextlib.suppress(BaseException):
            if w.result is None and w.error is None:
                w.q.put(pickle.dumps(("close",)), timeout=1.0)
    for w in writers:
        with contextlib.suppress(BaseException):
            w.wait(60.0)


# ---------------------------------------------------------------------------------------- the sink


class RecordingProcess:
    """A :class:`immmot.run.Sink` whose Rerun recording is written by writer processes.

    The options are those of :class:`viewer.logger.RerunSink` (files only: a live
    ``--connect`` stream stays in-process). ``per_scene=True``: ``path`` is a folder, one
    recording ``<path>/<scene>.rrd`` per scene, each written by its own process (a scene
    name seen again in the same run gets ``<scene>-2.rrd``, never overwriting the first).
    ``queue_frames``: frames in flight to a writer before ``on_frame`` waits. ``timeout``:
    seconds a writer may go without taking a frame, or to finish its file, before it is
    stopped and reported. ``start_method``: multiprocessing start method (default
    ``forkserver``).

    After the run: ``files``, ``frames_logged``, ``seconds`` (time spent in the tracking
    process), ``writer_seconds`` (logging time in the writers) and ``writer_stats`` (per
    writer: frames, seconds, ``cpu_seconds``, start latency, peak RSS ``hwm_mb``, ``pss_mb``,
    ``private_mb``).
    """

    def __init__(self, path: str | os.PathLike, *, app_id: str = "immmot", points: bool | str = True,
                 ghosts: bool = True, force: bool = False, trail_length: int = 10, batch_frames: int | None = None,
                 routine_hits: int = 3, gt_distance: float = 2.0, recording_name: str | None = None,
                 model_names: tuple[str, ...] = MODEL_NAMES, footer: bool = True, per_scene: bool = False,
                 queue_frames: int = 32, timeout: float = 120.0, start_method: str | None = None,
                 frame_rate: float = KEY_FRAME_HZ) -> None:
        if path is None:
            raise ValueError("RecordingProcess writes files: it needs a path (stream live with RerunSink)")
        if trail_length < 2:
            raise ValueError(f"trail_length must be >= 2, got {trail_length}")
        if batch_frames is not None and batch_frames < 1:
            raise ValueError(f"batch_frames must be >= 1, got {batch_frames}")
        if queue_frames < 1:
            raise ValueError(f"queue_frames must be >= 1, got {queue_frames}")
        self.path = Path(path)
        self.connect = None
        self.point_mode = point_mode(points)
        self.points, self.ghosts = self.point_mode != "none", bool(ghosts)
        self.per_scene = bool(per_scene)
        self.recording_name = recording_name
        self._force = bool(force)
        self.queue_frames, self.timeout = int(queue_frames), float(timeout)
        self._opts = dict(app_id=app_id, points=self.point_mode, ghosts=self.ghosts, trail_length=int(trail_length),
                          batch_frames=batch_frames, routine_hits=int(routine_hits),
                          gt_distance=float(gt_distance), model_names=tuple(model_names), footer=bool(footer),
                          frame_rate=float(frame_rate))
        if self.per_scene:
            reserve_folder(self.path, force)
            self.files: list[Path] = []
        else:
            reserve_file(self.path, force)
            reserve_file(series_file(self.path), force)
            self.files = [self.path]
        self.seconds = 0.0
        self.writer_stats: list[dict] = []
        self._frame_no = 0
        self._scene: str | None = None
        self._current: _Writer | None = None
        self._closing: list[_Writer] = []
        self._writers: list[_Writer] = []  # every writer not yet released (for the finalizer)
        self._all: list[_Writer] = []  # every writer of the run
        self._closed = False
        self._ctx = _context(start_method)
        self.start_method = self._ctx.get_start_method()
        start_forkserver(self._ctx)
        self._finalizer = weakref.finalize(self, _abandon, self._writers)
        atexit.register(self._finalizer)  # before multiprocessing's own exit handler, which joins the writers

    # ------------------------------------------------------------------ the sink protocol

    def on_frame(self, report) -> None:
        if self._closed:
            raise RuntimeError("RecordingProcess.on_frame after close()")
        with sigint_deferred():
            t0 = time.perf_counter()
            try:
                self._reap()
                frame = report.frame
                if self.per_scene and frame.scene != self._scene:
                    self._next_scene(frame.scene)
                elif self._current is None:
                    self._open(self.path, self.recording_name or self.path.stem)
                data = pickle.dumps(("frame", _for_writer(report, self.points)), protocol=pickle.HIGHEST_PROTOCOL)
                self._current.send(data)
                self._current.frames += 1
                self._frame_no += 1
            finally:
                self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        """Close every writer (their files get their footers) and wait for them (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with sigint_deferred():
            t0 = time.perf_counter()
            try:
                if not self.per_scene and not self._all:  # no frame: still a valid (empty) recording
                    with contextlib.suppress(RecordingProcessError):
                        self._open(self.path, self.recording_name or self.path.stem)
                self._retire_current()
                for w in list(self._closing):
                    self._finish(w)
            finally:
                for w in list(self._writers):  # anything left (errors above): never left running
                    w.kill()
                    w.release()
                    self._name_file(w)
                self._writers.clear()
                self._finalizer.detach()
                atexit.unregister(self._finalizer)
                self.seconds += time.perf_counter() - t0
            errors = [w for w in self._all if w.error is not None and not w.reported]
            for w in errors:
                w.reported = True
            if errors:
                err = errors[0].error
                if len(errors) > 1 and isinstance(err, RecordingProcessError):
                    err.args = (err.args[0] + f" (and {len(errors) - 1} more writer error(s))",)
                raise err

    def __enter__(self) -> RecordingProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def frames_logged(self) -> int:
        """Frames handed to :meth:`on_frame` and accepted by a writer (in the files once closed)."""
        return self._frame_no

    @property
    def writer_seconds(self) -> float:
        """Logging time spent in the writer processes (those finished so far)."""
        return sum(s["seconds"] for s in self.writer_stats)

    # ------------------------------------------------------------------ writers

    def _open(self, path: Path, name: str, final: Path | None = None) -> None:
        w = _Writer(self._ctx, self.queue_frames, self.timeout)
        w.path, w.final = path, final
        self._writers.append(w)
        self._all.append(w)
        self._current = w
        w.send(pickle.dumps(("open", str(path), name, self._frame_no, self._opts)))

    def _next_scene(self, scene: str) -> None:
        self._retire_current()
        while len(self._closing) >= CLOSING_AT_ONCE:
            self._finish(self._closing[0])
        path = scene_file(self.path, scene, self.files)
        self._scene = scene
        self.files.append(path)
        self._open(temp_name(path, "partial"), scene, final=path)

    def _retire_current(self) -> None:
        """Tell the current writer to close its file; it finishes while the next one starts."""
        w, self._current = self._current, None
        if w is None:
            return
        self._closing.append(w)
        try:
            w.send(pickle.dumps(("close",)))
        except RecordingProcessError:
            pass  # recorded in w.error, raised by the caller (_reap / close)

    def _finish(self, w: _Writer) -> None:
        w.wait()
        self._done(w)

    def _done(self, w: _Writer) -> None:
        if w in self._closing:
            self._closing.remove(w)
        if w in self._writers:
            w.release()
            self._writers.remove(w)
            self._name_file(w)
        if w.result is not None:
            self.writer_stats.append({**w.result, "path": str(w.path), "start_seconds": w.start_seconds,
                                      "start_latency": w.result["t_enter"] - w.t_start})

    def _reap(self) -> None:
        """Collect the writers that finished; raise a writer's error (once)."""
        for w in list(self._closing):
            if w.poll():
                self._done(w)
        for w in self._all:
            if w.error is not None and not w.reported:
                w.reported = True
                raise w.error
        if self._current is not None and self._current.poll():
            w = self._current
            self._current = None
            if w.error is None:
                w._fail(f"{w.what()} finished unexpectedly")
            w.reported = True
            self._done(w)
            raise w.error

    def _name_file(self, w: _Writer) -> None:
        """per_scene: a writer's finished file (and its per-track file) get their names; a failed
        writer's are removed."""
        if w.final is None or w.path is None:
            return
        tmp, final = w.path, w.final
        if w.result is None or w.error is not None:
            for f in (tmp, series_file(tmp)):
                f.unlink(missing_ok=True)
            return
        try:
            with writing(final, "recording"):
                place(tmp, final, overwrite=self._force)
                if series_file(tmp).exists():
                    place(series_file(tmp), series_file(final), overwrite=self._force)
        except ImmmotError as exc:
            w.error, w.reported = exc, False

    # tests: make the current writer raise
    def _inject_error(self, message: str) -> None:
        self._current.send(pickle.dumps(("raise", message)))

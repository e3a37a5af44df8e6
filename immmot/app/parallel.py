"""Scene-parallel tracking (``immmot track --workers N``): the same results as one process, sooner.

Scenes are independent (a new scene resets the tracker), so each is tracked in a process of its
own, at most ``N`` at a time, forked from the pipeline's process after the inputs were read and
checked and the kernels compiled: a worker shares the source's records copy-on-write and sends
back only its scene's results (a few arrays per frame). What one process guarantees holds here:

* **Results byte-identical.** One process numbers tracks across scenes (:class:`immmot.tracker.Tracker`);
  a worker numbers its scene's tracks from 0 and says how many it numbered, and scene ``k``'s
  ids are shifted by the count of scenes ``0 .. k-1`` when the results are merged in scene order
  (``writer.merge(other, id_offset)``).
* **Recordings show the results' ids** (one file per scene, ``--rrd-per-scene``). Their ids are
  known only once the scenes before are counted, so a recorded run tracks in two passes: the
  results pass above, then every scene again from its first id (``first_id``) with the recording
  sink only. Tracking is the small part of a recorded run (the logging dominates), so the second
  pass costs little; the scene's frames keep their run-wide numbers on the ``frame`` timeline.
* **Errors.** The first scene that fails ends the run: its error is raised here, one line naming
  the scene; the other workers are stopped; the pipeline writes nothing (its outputs are atomic).
  A worker that dies without a word (killed, out of memory) is such an error too.
* **Interrupts.** Ctrl-C (or SIGTERM / SIGHUP through the CLI) stops every worker; the recordings of
  the scenes that were finished are kept (the pipeline's ``<name>.partial/``), unfinished ones removed.
* **Progress.** Workers report their frames as they go; the one-line display counts them.

Workers use the ``fork`` start method (POSIX): nothing of the source is pickled, and the
compiled kernels come along. Where ``fork`` is missing, :func:`fork_available` says so and the
pipeline refuses ``--workers`` with one line.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import signal
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from immmot.config.tree import TrackerConfig
from immmot.errors import ImmmotError, InputError
from immmot.io.atomic import OutputError, place, temp_name
from immmot.run import Progress, RunStats, run_tracker

POLL_SECONDS = 0.2
"""How often the parent looks at its workers while no message arrives."""
PROGRESS_SECONDS = 0.2
"""How often a worker reports its frames."""


def fork_available() -> bool:
    return "fork" in mp.get_all_start_methods()


@dataclass
class SceneRecordings:
    """What the workers recorded, shaped like a recording sink for :func:`viewer.cli_support.recording_summary`."""

    path: Path
    files: list[Path] = field(default_factory=list)
    frames_logged: int = 0
    seconds: float = 0.0
    per_scene: bool = True
    connect: None = None


@dataclass(frozen=True)
class _Task:
    index: int  # position of the scene in source.scene_sizes()
    scene: str
    first_frame: int  # the scene's first frame number in the whole run
    first_id: int  # the recording pass: where the scene's track ids start
    record_to: Path | None  # the recording pass: the scene's file (final name in the staging folder)


class _Reporter(Progress):
    """A worker's progress: frame counts sent to the parent every :data:`PROGRESS_SECONDS`."""

    def __init__(self, q, index: int, scene: str) -> None:
        super().__init__(None, enabled=False)
        self.q, self.index, self.scene = q, index, scene
        self._sent = 0
        self._at = time.perf_counter()
        self._parent = os.getppid()

    def update(self, frame) -> None:
        self.frames += 1
        now = time.perf_counter()
        if now - self._at > PROGRESS_SECONDS:
            if os.getppid() != self._parent:  # the parent is gone: nobody will take the results
                os._exit(1)
            self.flush()
            self._at = now

    def flush(self) -> None:
        if self.frames > self._sent:
            self.q.put(("progress", self.index, self.frames - self._sent))
            self._sent = self.frames

    def close(self) -> None:
        self.flush()


class _Warnings:
    """The pipeline's time-gap warnings, sent to the parent as lines."""

    def __init__(self, q, index: int) -> None:
        self.q, self.index = q, index

    def on_frame(self, report) -> None:
        if report.time_gap is not None:
            self.q.put(("warn", self.index, report.time_gap.warning()))

    def close(self) -> None:
        pass


def _worker(task: _Task, source, cfg: TrackerConfig, rec, q) -> None:
    """One scene in a forked process: results (``record_to`` None) or its recording; the outcome goes to ``q``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when workers stop (it terminates them)
    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)
    try:
        progress = _Reporter(q, task.index, task.scene)
        if task.record_to is None:
            writer = source.results_writer()
            stats = run_tracker(source.frames(False, only=[task.index]), cfg, [writer, _Warnings(q, task.index)],
                                progress=progress)
            q.put(("done", task.index, {"writer": writer, "stats": stats}))
        else:
            from viewer.logger import RerunSink

            from viewer._common import series_file

            tmp = temp_name(task.record_to, "partial")
            try:
                sink = RerunSink(tmp, points=rec.points, ghosts=rec.ghosts, force=True, recording_name=task.scene,
                                 first_frame=task.first_frame, frame_rate=source.frame_rate)
                stats = run_tracker(source.frames(sink.points, only=[task.index]), cfg, [sink], progress=progress,
                                    first_id=task.first_id)
                files = _place_recording(tmp, task.record_to)
            except OutputError as exc:  # named after the scene's file, not its temporary name
                final = {tmp: task.record_to, series_file(tmp): series_file(task.record_to)}.get(exc.path, exc.path)
                raise OutputError(final, exc.reason, exc.what) from None
            q.put(("done", task.index, {"stats": stats, "files": files, "frames_logged": sink.frames_logged,
                                        "seconds": sink.seconds}))
    except BaseException as exc:  # noqa: BLE001 - everything goes to the parent, which decides
        q.put(("error", task.index, _portable(exc)))
    finally:
        q.close()
        q.join_thread()


def _place_recording(tmp: Path, final: Path) -> list[Path]:
    from viewer._common import series_file

    place(tmp, final, overwrite=True)
    if series_file(tmp).exists():
        place(series_file(tmp), series_file(final), overwrite=True)
    return [final]


def _portable(exc: BaseException) -> tuple[str, Any, str]:
    """(kind, the exception or its text, traceback): project errors travel as themselves when they pickle."""
    import pickle

    tb = "".join(traceback.format_exception(exc))
    if isinstance(exc, ImmmotError):
        try:
            pickle.loads(pickle.dumps(exc))
            return "user", exc, tb
        except Exception:  # noqa: BLE001
            return "user", str(exc), tb
    return "bug", f"{type(exc).__name__}: {exc}", tb


class WorkerError(RuntimeError):
    """A worker failed for a reason that is not the user's (a bug): its traceback is in the message."""


def _raise(scene: str, kind: str, payload: Any, tb: str, shown: Callable[[OutputError], OutputError]) -> None:
    if kind == "user":
        if isinstance(payload, OutputError):
            raise shown(payload) from None
        if isinstance(payload, ImmmotError):
            if scene in str(payload):
                raise payload from None
            raise type(payload)(f"scene {scene}: {payload}") from None
        raise InputError(f"scene {scene}: {payload}") from None
    raise WorkerError(f"scene {scene}: {payload}\n\n(in its worker process)\n{tb}")


class _Pool:
    """At most ``workers`` forked processes at a time, one task each; messages on one queue."""

    def __init__(self, workers: int, target: Callable, args: tuple, scenes: list[str], progress: Progress,
                 warn: Callable[[str], None], shown: Callable[[OutputError], OutputError]) -> None:
        self.ctx = mp.get_context("fork")
        self.q = self.ctx.Queue()
        self.workers, self.target, self.args = workers, target, args
        self.scenes, self.progress, self.warn, self.shown = scenes, progress, warn, shown
        self.running: dict[int, Any] = {}
        self.started: set[int] = set()

    def run(self, tasks: list[_Task], on_done: Callable[[_Task, dict], None]) -> None:
        pending = list(reversed(tasks))
        by_index = {t.index: t for t in tasks}
        try:
            while pending or self.running:
                while pending and len(self.running) < self.workers:
                    t = pending.pop()
                    p = self.ctx.Process(target=self.target, args=(t, *self.args, self.q), daemon=False,
                                         name=f"immmot-scene-{t.index}")
                    p.start()
                    self.running[t.index] = p
                try:
                    msg = self.q.get(timeout=POLL_SECONDS)
                except queue_mod.Empty:
                    self._check_alive(by_index, on_done)
                    continue
                self._handle(msg, by_index, on_done)
        except BaseException:
            self.stop()
            raise

    def _handle(self, msg: tuple, by_index: dict[int, _Task], on_done: Callable[[_Task, dict], None]) -> None:
        kind, index = msg[0], msg[1]
        scene = self.scenes[index]
        if kind == "progress":
            self.progress.advance(msg[2], scene, new_scene=index not in self.started)
            self.started.add(index)
        elif kind == "warn":
            self.warn(msg[2])
        elif kind == "done":
            self.running.pop(index).join()
            on_done(by_index[index], msg[2])
        elif kind == "error":
            self.running.pop(index).join()
            _raise(scene, *msg[2], shown=self.shown)

    def _check_alive(self, by_index: dict[int, _Task], on_done: Callable[[_Task, dict], None]) -> None:
        """A worker that ended: its last message may still be on its way; without one it died."""
        ended = [i for i, p in self.running.items() if p.exitcode is not None]
        if not ended:
            return
        try:
            while True:
                self._handle(self.q.get(timeout=POLL_SECONDS), by_index, on_done)
        except queue_mod.Empty:
            pass
        for index in ended:
            if index in self.running:
                code = self.running.pop(index).exitcode
                how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
                raise WorkerError(f"scene {self.scenes[index]}: its worker process ended without a result ({how})")

    def stop(self) -> None:
        """Terminate every running worker and wait for it."""
        for p in self.running.values():
            if p.exitcode is None:
                p.terminate()
        for p in self.running.values():
            p.join(timeout=10)
            if p.exitcode is None:
                p.kill()
                p.join()
        self.running.clear()


def track_scenes(source, cfg: TrackerConfig, writer, *, workers: int, progress: Progress,
                 warn: Callable[[str], None], record_dir: Path | None = None, rec=None,
                 shown: Callable[[OutputError], OutputError] = lambda e: e) -> tuple[RunStats, SceneRecordings | None]:
    """Track every scene of ``source`` in up to ``workers`` processes; the results are merged into ``writer``.

    ``record_dir``: the (staging) folder of one recording per scene, written by a second pass
    (:data:`rec`: the pipeline's :class:`~immmot.app.pipeline.RecordingOptions`). Returns the run's
    statistics (frames, scenes, tracking time summed over the workers; wall time of the whole) and
    what was recorded."""
    if not fork_available():
        raise InputError("--workers needs the 'fork' start method of multiprocessing, which this platform lacks")
    t0 = time.perf_counter()
    sizes = source.scene_sizes()
    names = [n for n, _ in sizes]
    stats = RunStats()
    got: dict[int, dict] = {}

    def keep(task: _Task, payload: dict) -> None:
        got[task.index] = payload

    pool = _Pool(workers, _worker, (source, cfg, rec), names, progress, warn, shown)
    try:
        tasks = [_Task(i, n, 0, 0, None) for i, n in enumerate(names)]
        pool.run(tasks, keep)
        first_ids, next_id = [], 0
        for i in range(len(names)):  # scene order: ids continue where the scene before left off
            p = got[i]
            first_ids.append(next_id)
            writer.merge(p["writer"], next_id)
            stats.add(p["stats"])
            next_id += p["stats"].next_id
        progress.close()
        recordings = None
        if record_dir is not None:  # the recording pass: a progress line of its own
            progress = Progress(progress.total, enabled=progress.enabled)
            recordings = _record(pool, sizes, first_ids, record_dir, progress)
            progress.close()
    except BaseException:
        if progress.enabled:
            progress.close()
        raise
    stats.next_id = next_id
    stats.seconds_total = time.perf_counter() - t0
    return stats, recordings


def _record(pool: _Pool, sizes: list[tuple[str, int]], first_ids: list[int], folder: Path,
            progress: Progress) -> SceneRecordings:
    """The recording pass: every scene again, from its first id, with the recording sink only."""
    from viewer._common import scene_file

    folder.mkdir(parents=True, exist_ok=True)
    tasks, files, frame = [], set(), 0
    for i, (scene, n) in enumerate(sizes):
        files.add(path := scene_file(folder, scene, files))
        tasks.append(_Task(i, scene, frame, first_ids[i], path))
        frame += n
    out = SceneRecordings(folder)
    done: dict[int, dict] = {}
    pool.started.clear()
    pool.progress = progress

    def keep(task: _Task, payload: dict) -> None:
        done[task.index] = payload

    try:
        pool.run(tasks, keep)
    except BaseException:
        finished = {f for p in done.values() for f in p["files"]}
        _remove_unfinished(folder, finished)
        raise
    for i in sorted(done):
        out.files += done[i]["files"]
        out.frames_logged += done[i]["frames_logged"]
        out.seconds += done[i]["seconds"]
    return out


def _remove_unfinished(folder: Path, finished: set[Path]) -> None:
    """An interrupted recording pass: only the finished scenes' recordings (and their per-track files) stay."""
    from viewer._common import series_file

    keep = finished | {series_file(f) for f in finished}
    for f in folder.iterdir():
        if f not in keep and f.is_file():
            f.unlink(missing_ok=True)

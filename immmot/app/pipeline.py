"""One pipeline for every source: config -> frames -> run_tracker -> sinks -> results -> evaluation.

A :class:`Source` (:mod:`immmot.app.sources`: nuScenes, KITTI, Argoverse 2) contributes what
differs: its frames, its results writer, its frame rate and its evaluation. Everything else
is done here, once, the same way for all:

1. every output (results, metrics, recording) is checked before the first frame: an
   existing one is replaced only with ``force``, and each must be creatable (its folder is
   one, or can be made, and is writable: :func:`immmot.io.atomic.check_writable`);
2. the frames are tracked by :func:`immmot.run.run_tracker`, feeding the results writer
   and the recording sink (when one is asked for);
3. results and metrics are built in a temporary folder beside the results, and the
   recording under a temporary name beside its own; only when the whole run (evaluation
   included) succeeded are they moved into place (:mod:`immmot.io.atomic`). A failed run
   leaves every earlier output untouched and nothing partial under a final name; an
   interrupted run (Ctrl-C, or SIGTERM / SIGHUP through the CLI) keeps what it recorded as
   ``<name>.partial.rrd`` (one recording per scene: the folder ``<name>.partial``) and says so.
   A write that fails (a full disk, a permission) is an :class:`immmot.io.atomic.OutputError`
   naming the output the user gave, at once for the recording (its sink watches the file).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Collection, Iterator, Literal, Protocol

from immmot.config.tree import TrackerConfig
from immmot.errors import InputError
from immmot.frames import Frame
from immmot.io.atomic import (WRITE_ERRNOS, OutputError, check_folder, check_writable, place, refuse_existing,
                              swap_folder, temp_name, writing)
from immmot.report import FrameReport
from immmot.run import Progress, RunStats, run_tracker
from viewer._common import check_scene_folder, partial_name, series_file


class ResultsWriter(Protocol):
    """A sink that collects the reported boxes and writes them in its source's format."""

    kind: Literal["file", "folder"]
    marker: str | None  # folders: the file that marks a folder as written by this writer

    def on_frame(self, report: FrameReport) -> None: ...

    def close(self) -> None: ...

    def write(self, path: Path) -> None:
        """Write the results at ``path`` (a file, or a folder to create)."""


@dataclass
class Evaluation:
    """What a source's evaluation produced: metric files (built in the work folder) and text."""

    files: dict[str, Path]  # final name -> the file built in the work folder
    text: list[str]
    figures: dict = field(default_factory=dict)
    into_results: bool = False  # folder results: the metric files go inside the results folder


class Source(Protocol):
    """What a dataset contributes to the pipeline (see the module docstring)."""

    name: str  # the recording's default name
    frame_rate: float  # frames per second (the recording's time panel)
    n_frames: int

    def describe(self) -> list[str]:
        """Lines about the inputs, printed once they are all read and valid."""

    def scene_sizes(self) -> list[tuple[str, int]]:
        """(name, frames) of every scene, in tracking order (the units of a scene-parallel run)."""

    def frames(self, load_points: bool, only: Collection[int] | None = None) -> Iterator[Frame]:
        """The frames, in order; ``only``: those of these scenes (positions in :meth:`scene_sizes`)."""

    def results_writer(self) -> ResultsWriter: ...

    def metric_names(self) -> tuple[str, ...]:
        """The metric files :meth:`evaluate` writes (checked before the run)."""

    def evaluate(self, writer: ResultsWriter, results: Path, work: Path) -> Evaluation:
        """Score the results built at ``results``; metric files go into ``work``."""

    def describe_results(self, writer: ResultsWriter, out: Path) -> str:
        """One line after the results were written."""


@dataclass(frozen=True)
class RecordingOptions:
    """``--rrd`` / ``--connect`` and what goes into the recording."""

    rrd: Path | None = None
    connect: str | None = None
    points: bool | str = "voxel"
    ghosts: bool = True
    per_scene: bool = False
    name: str | None = None  # the recording's name (default: the file's stem, or the source's name)

    @property
    def wanted(self) -> bool:
        return self.rrd is not None or self.connect is not None


@dataclass
class TrackRun:
    """What :func:`track` did."""

    out: Path
    stats: RunStats
    writer: ResultsWriter
    evaluation: Evaluation | None = None
    recording: Path | None = None


class TimeGapWarnings:
    """A sink printing one ``warning:`` line for every frame the tracker tracked after a time gap
    (``report.time_gap``: the tracks it ended, the scene started again there)."""

    def __init__(self, warn: Callable[[str], None]) -> None:
        self.warn = warn

    def on_frame(self, report: FrameReport) -> None:
        if report.time_gap is not None:
            self.warn(report.time_gap.warning())

    def close(self) -> None:
        pass


def partial_folder(folder: Path) -> Path:
    """Where an interrupted run keeps its recordings of one file per scene: ``<name>.partial``."""
    return folder.with_name(folder.name + ".partial")


def check_results_path(out: Path, force: bool, *, folder: bool) -> None:
    """The results path, checked before any input is read: not a folder where one file is written
    (``folder=False``), not existing unless ``force``, creatable (:func:`check_writable`)."""
    out = Path(out)
    if not folder and out.is_dir():
        raise InputError(f"{out}: is a folder; the results are one file (choose a file name for --out)")
    refuse_existing(out, force)
    check_writable(out, "results")


def speed_line(stats: RunStats, workers: int = 1) -> str:
    """One line: frames, scenes and the tracker's speed per stage (with workers: per worker)."""
    per = {k: v / max(stats.frames, 1) for k, v in stats.stage_ms.items()}
    stages = ", ".join(f"{k} {per[k]:.2f}" for k in ("preprocess", "predict", "associate", "update", "lifecycle")
                       if k in per)
    where = "in the tracker" if workers == 1 else f"in each tracker ({workers} worker processes)"
    return (f"tracked {stats.frames} frames in {stats.scenes} scenes: {stats.fps:.0f} frames/s overall, "
            f"{stats.fps_tracking:.0f} frames/s {where} (ms/frame: {stages})")


def _check_workers(workers: int, rec: RecordingOptions) -> None:
    """``--workers``: a positive count; with more than one, recordings only as one file per scene."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers must be an integer >= 1, got {workers!r}")
    if workers == 1:
        return
    if rec.connect is not None:
        raise InputError("--workers N > 1 cannot stream to one live viewer (--connect): track with --workers 1, "
                         "or write one recording per scene with --rrd FOLDER --rrd-per-scene")
    if rec.rrd is not None and not rec.per_scene:
        raise InputError(f"{rec.rrd}: with --workers N > 1 every scene is recorded in a file of its own: "
                         "add --rrd-per-scene (--rrd then names a folder)")


def _check_outputs(source: Source, writer: ResultsWriter, out: Path, rec: RecordingOptions, evaluate: bool,
                   force: bool) -> None:
    if writer.kind == "folder":
        check_folder(out, force, marker=writer.marker, what="results", maker="immmot's results writer")
        check_writable(out, "results")
    else:
        check_results_path(out, force, folder=False)
    if evaluate and writer.kind == "file":
        for name in source.metric_names():
            refuse_existing(out.parent / name, force)
    if rec.rrd is not None and not rec.per_scene:
        if rec.rrd.suffix != ".rrd":
            raise InputError(f"{rec.rrd}: a Rerun recording must end in .rrd")
        if rec.rrd.is_dir():
            raise InputError(f"{rec.rrd}: is a folder (a recording is one .rrd file; --rrd-per-scene takes a folder)")
        refuse_existing(rec.rrd, force)
        refuse_existing(series_file(rec.rrd), force)
        check_writable(rec.rrd, "recording")
    elif rec.rrd is not None:
        check_scene_folder(rec.rrd, force)  # creatable, and replaced only with force


def _shown(exc: OutputError, staged_rrd: Path | None, staged_dir: Path | None, rrd: Path | None) -> OutputError:
    """The recording's write error naming the user's ``--rrd``, not the temporary name it was written under."""
    p = exc.path
    if staged_rrd is not None and p in (staged_rrd, series_file(staged_rrd)):
        return OutputError(rrd if p == staged_rrd else series_file(rrd), exc.reason, exc.what)
    if staged_dir is not None and p.parent == staged_dir:
        return OutputError(rrd / p.name, exc.reason, exc.what)
    return exc


def track(source: Source, cfg: TrackerConfig, out: str | Path, *, recording: RecordingOptions = RecordingOptions(),
          evaluate: bool = False, force: bool = False, progress: bool | None = None, workers: int = 1,
          echo: Callable[[str], None] = print, warn: Callable[[str], None] | None = None) -> TrackRun:
    """Track ``source`` with ``cfg``; write its results at ``out`` (and metrics, and a recording).

    ``workers``: scenes tracked in parallel processes (:mod:`immmot.app.parallel`: the same
    results as one process); ``progress``: the one-line progress display (None: on a terminal
    only); ``echo``: where the report lines go; ``warn``: where the ``warning:`` lines go
    (default ``echo``)."""
    from viewer.cli_support import make_sink, needs_points, recording_summary

    out = Path(out)
    rec = recording
    writer = source.results_writer()
    _check_workers(workers, rec)
    _check_outputs(source, writer, out, rec, evaluate, force)
    for line in source.describe():  # inputs are all read and valid: report them
        (warn or echo)(line) if line.startswith("warning:") else echo(line)
    from immmot.warmup import warm_up

    warm_up([cfg], echo)  # numba compiles (or loads) the kernels here, never inside the timed loop
    with writing(out, "results"):
        out.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{out.name}.work-", dir=out.parent))
    staged_rrd = staged_dir = None  # the recording (one file, or a folder of one per scene) while it is written
    if rec.rrd is not None:
        with writing(rec.rrd, "recording"):
            rec.rrd.parent.mkdir(parents=True, exist_ok=True)
        if rec.per_scene:
            staged_dir = temp_name(rec.rrd, "partial")
        else:
            staged_rrd = temp_name(rec.rrd, "partial")
    sink = None
    done = False
    workers = min(workers, len(source.scene_sizes())) if workers > 1 else 1
    try:
        if workers > 1:
            from immmot.app.parallel import track_scenes

            stats, sink = track_scenes(source, cfg, writer, workers=workers, warn=warn or echo, record_dir=staged_dir,
                                       rec=rec, progress=Progress(source.n_frames, enabled=progress),
                                       shown=lambda e: _shown(e, staged_rrd, staged_dir, rec.rrd))
            echo(speed_line(stats, workers))
        elif rec.wanted:
            sink = make_sink(staged_rrd or staged_dir, connect=rec.connect,
                             points=rec.points, ghosts=rec.ghosts, force=force, per_scene=rec.per_scene,
                             recording_name=rec.name or (rec.rrd.stem if staged_rrd is not None else source.name),
                             frame_rate=source.frame_rate)
        if workers == 1:
            frames = source.frames(needs_points(sink))
            try:
                stats = run_tracker(frames, cfg, [writer] + ([sink] if sink else []) + [TimeGapWarnings(warn or echo)],
                                    progress=Progress(source.n_frames, enabled=progress))
            except OutputError as exc:
                raise _shown(exc, staged_rrd, staged_dir, rec.rrd) from None
            echo(speed_line(stats))
        built = work / out.name
        with writing(out, "results"):
            writer.write(built)
        metrics_at = (out if writer.kind == "folder" else out.parent) / next(iter(source.metric_names()), "metrics")
        with writing(metrics_at, "metrics", errnos=WRITE_ERRNOS):
            evaluation = source.evaluate(writer, built, work) if evaluate else None
        if evaluation is not None and evaluation.into_results:
            for name, f in evaluation.files.items():
                shutil.move(f, built / name)
        # everything succeeded: move the outputs into place
        with writing(out, "results"):
            if writer.kind == "folder":
                if writer.marker is not None:
                    (built / writer.marker).write_text("written by immmot track; replaced by --force\n",
                                                       encoding="utf-8")
                check_folder(out, force, marker=writer.marker, what="results", maker="immmot's results writer")
                swap_folder(built, out, overwrite=force)
            else:
                place(built, out, overwrite=force)
        echo(source.describe_results(writer, out))
        if evaluation is not None:
            where = out if evaluation.into_results else out.parent
            if not evaluation.into_results:
                for name, f in evaluation.files.items():
                    with writing(where / name, "metrics"):
                        place(f, where / name, overwrite=force)
            for line in evaluation.text:
                echo(line)
            if evaluation.files:
                echo(f"metrics: {where / next(iter(evaluation.files))}")
        with writing(rec.rrd or out, "recording"):
            if staged_rrd is not None:
                place(staged_rrd, rec.rrd, overwrite=force)
                if series_file(staged_rrd).exists():  # the recording's per-track file goes with it
                    place(series_file(staged_rrd), series_file(rec.rrd), overwrite=force)
            elif staged_dir is not None:
                check_scene_folder(rec.rrd, force)
                swap_folder(staged_dir, rec.rrd, overwrite=force)
        if sink is not None:
            echo(recording_summary(sink, path=rec.rrd))
        done = True
        return TrackRun(out, stats, writer, evaluation, rec.rrd)
    except KeyboardInterrupt:
        if staged_rrd is not None and staged_rrd.exists():
            keep = partial_name(rec.rrd)
            place(staged_rrd, keep, overwrite=True)
            if series_file(staged_rrd).exists():
                place(series_file(staged_rrd), series_file(keep), overwrite=True)
            echo(f"interrupted: the frames recorded so far are in {keep}")
        elif staged_dir is not None and staged_dir.is_dir() and any(staged_dir.iterdir()):
            keep = partial_folder(rec.rrd)
            swap_folder(staged_dir, keep, overwrite=True)
            echo(f"interrupted: the frames recorded so far are in {keep}/ (one recording per scene)")
        raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
        if staged_rrd is not None and not done:
            staged_rrd.unlink(missing_ok=True)
            series_file(staged_rrd).unlink(missing_ok=True)
        if staged_dir is not None and not done:
            shutil.rmtree(staged_dir, ignore_errors=True)

"""The ``immmot`` command line (typer). Thin: parses, calls the library, prints.

Every user-facing error (:class:`immmot.errors.ImmmotError`) is printed as one line
``error: ...`` on stderr with exit code 2; nothing partial is left behind by the
library calls (they write atomically). An interrupt ends a command the same way whether it is
a Ctrl-C (SIGINT), a SIGTERM or a SIGHUP: one line ``interrupted`` on stderr, exit code 128 +
the signal's number (130, 143, 129).
"""

from __future__ import annotations

import os

# The tracker's linear algebra is on stacks of tiny matrices, where BLAS threads only add
# contention. Set before numpy is first imported; a user's explicit setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import contextlib
import functools
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Annotated, Callable, Optional

import typer

from immmot.errors import ImmmotError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="IMM-MOT 3D multi-object tracker with a Rerun visual debugger.")

from immmot.config.presets import DEMO_WORLD_PRESET, TRACKER_PRESET, preset  # noqa: E402

DEMO_WORLD_CONFIG = preset(DEMO_WORLD_PRESET)


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP while a command runs: raised in the main thread like a Ctrl-C, so every
    clean-up a Ctrl-C runs (the recording's footer, ``<name>.partial.rrd``, no partial output
    under a final name) runs for them too."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def signals_as_interrupts():
    """Inside the block SIGTERM and SIGHUP raise :class:`Terminated` in the main thread (Ctrl-C
    raises KeyboardInterrupt as always); the previous handlers come back afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    from viewer._common import STOP_SIGNALS  # the signals the recording sinks hold like a Ctrl-C

    def handler(signum: int, frame: object) -> None:
        raise Terminated(signum)

    previous = {}
    try:
        for s in STOP_SIGNALS:
            previous[s] = signal.signal(s, handler)
    except ValueError:  # not the main interpreter
        pass
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


def _os_error_line(exc: OSError) -> str | None:
    """``<file>: <the OS's reason>`` for an OS error naming a file (a permission, a full disk), else None."""
    if exc.filename is None or not exc.strerror:
        return None
    return f"{exc.filename}: {exc.strerror}"


def user_errors(fn: Callable) -> Callable:
    """Turn ImmmotError (and an OS error naming a file) into one line on stderr and exit code 2;
    an interrupt (Ctrl-C, SIGTERM, SIGHUP) into one line and exit code 128 + the signal."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            with signals_as_interrupts():
                return fn(*args, **kwargs)
        except ImmmotError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        except KeyboardInterrupt as exc:
            signum = exc.signum if isinstance(exc, Terminated) else signal.SIGINT
            name = signal.Signals(signum).name
            typer.echo("interrupted" if signum == signal.SIGINT else f"interrupted by {name}", err=True)
            raise typer.Exit(128 + int(signum)) from None
        except OSError as exc:
            line = _os_error_line(exc)
            if line is None:
                raise
            typer.echo(f"error: {line}", err=True)
            raise typer.Exit(2) from None

    return wrapper


RrdOpt = Annotated[Optional[Path], typer.Option("--rrd", help="Write a Rerun recording (.rrd) of the run.")]
ConnectOpt = Annotated[Optional[str], typer.Option(
    "--connect", help="Stream live to a running Rerun viewer (e.g. rerun+http://127.0.0.1:9876/proxy).")]
NoPointsOpt = Annotated[bool, typer.Option("--no-points", help="Leave the LiDAR points out of the recording.")]
PointsOpt = Annotated[str, typer.Option(
    "--points", help="LiDAR points in the recording: voxel (decimated for display), full (every point) or none.")]
PerSceneOpt = Annotated[bool, typer.Option(
    "--rrd-per-scene", help="--rrd names a folder: one recording per scene (flat memory on long runs).")]
NoGhostsOpt = Annotated[bool, typer.Option("--no-ghosts", help="Leave the per-model prediction boxes out.")]
DataPortOpt = Annotated[int, typer.Option(
    help="Port of the plain HTTP server that hands the recording file to the web viewer page.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a config key: a.b.c=value (repeatable).")]


@app.command()
@user_errors
def synth(
    out: Annotated[Path, typer.Argument(help="Dataroot folder to create.")],
    config: Annotated[Path, typer.Option(help="World config (YAML).")] = DEMO_WORLD_CONFIG,
    set_: SetOpt = None,
    scenes: Annotated[Optional[int], typer.Option(help="Number of scenes (overrides world.n_scenes).")] = None,
    seed: Annotated[Optional[int], typer.Option(help="Seed (overrides world.seed).")] = None,
    sweeps: Annotated[bool, typer.Option(help="Also write the non-key LiDAR sweeps.")] = False,
    stats: Annotated[bool, typer.Option(help="Print the fidelity report (vs real CenterPoint detections).")] = False,
    workers: Annotated[int, typer.Option(help="Worker processes (scenes in parallel).")] = 1,
    force: Annotated[bool, typer.Option(help="Replace an existing dataroot.")] = False,
) -> None:
    """Write a synthetic world as a nuScenes dataroot plus a detections file."""
    from immmot.errors import InputError
    from immmot.synth.pipeline import generate, load_synth_config

    overrides = list(set_ or [])
    if scenes is not None:
        if scenes < 1:
            raise InputError(f"--scenes must be >= 1, got {scenes}")
        overrides.append(f"world.n_scenes={scenes}")
    if seed is not None:
        overrides.append(f"world.seed={seed}")
    if sweeps:
        overrides.append("sweeps=true")
    cfg = load_synth_config(config, overrides)
    summary = generate(cfg, out, overwrite=force, workers=workers, keep_products=stats)
    typer.echo(f"wrote {summary.root} ({cfg.version}): {summary.n_scenes} scenes, {summary.n_samples} samples, "
               f"{summary.n_annotations} annotations, {summary.n_detections} detections "
               f"-> {summary.detections_path} in {summary.seconds:.1f} s")
    if stats:
        from immmot.synth.calibration import real_detection_stats
        from immmot.synth.stats import format_report

        try:
            real = real_detection_stats()
        except (ImmmotError, OSError):
            real = None
        typer.echo(format_report(summary.scenes, real))


@app.command("eval")
@user_errors
def eval_(
    results: Annotated[Optional[Path], typer.Argument(help="Tracking results JSON (nuScenes format).")] = None,
    dataroot: Annotated[Optional[Path], typer.Option(help="nuScenes dataroot.")] = None,
    version: Annotated[str, typer.Option(help="Dataset version folder.")] = "v1.0-synth",
    split: Annotated[str, typer.Option(help="Split to evaluate.")] = "synth_val",
    out: Annotated[Optional[Path], typer.Option(
        help="Folder for the metrics (default: next to the results; KITTI: the results folder).")] = None,
    verbose: Annotated[bool, typer.Option(help="Show the devkit's own output.")] = False,
    fast: Annotated[bool, typer.Option(
        help="The project's vectorised evaluation (the devkit's metrics, tested equal to it; no details file).")] = False,
    kitti: Annotated[Optional[Path], typer.Option(
        help="KITTI: folder of <seq>.txt tracking results (instead of RESULTS and --dataroot).")] = None,
    labels: Annotated[Optional[Path], typer.Option(help="KITTI: folder of <seq>.txt label files.")] = None,
    seqs: Annotated[Optional[str], typer.Option(
        help="KITTI: comma-separated sequences (default: every <seq>.txt of the results folder).")] = None,
    classes: Annotated[Optional[str], typer.Option(
        help="KITTI: comma-separated classes of Car,Pedestrian,Cyclist (default: all three).")] = None,
    force: Annotated[bool, typer.Option(help="KITTI: overwrite an existing kitti_metrics.json.")] = False,
) -> None:
    """Evaluate tracking results: nuScenes (the devkit's AMOTA, AMOTP, MOTA, IDS, ...) or KITTI (--kitti:
    the 3D-MOT protocol's sAMOTA / AMOTA / AMOTP, and HOTA / CLEAR / Identity on the image boxes)."""
    from immmot.errors import InputError

    t0 = time.perf_counter()
    if kitti is not None:
        from immmot.eval.kitti import METRICS_FILE, evaluate_folders, parse_classes, write_metrics
        from immmot.io.atomic import check_writable, refuse_existing

        if results is not None or dataroot is not None:
            raise InputError("--kitti takes the results folder itself: give no RESULTS argument and no --dataroot")
        if labels is None:
            raise InputError("--kitti needs --labels (the folder of <seq>.txt KITTI tracking label files)")

        def csv(text: str | None) -> list[str] | None:
            return [v.strip() for v in text.split(",") if v.strip()] if text is not None else None

        target = (out if out is not None else kitti) / METRICS_FILE
        parse_classes(csv(classes))
        refuse_existing(target, force)
        check_writable(target, "metrics")
        ev = evaluate_folders(kitti, labels, csv(seqs), csv(classes))
        for table in ev.tables():
            typer.echo(table)
        write_metrics(ev, target, overwrite=force)
        typer.echo(f"metrics: {target} ({len(ev.sequences)} sequences, evaluated in {time.perf_counter() - t0:.1f} s)")
        return
    if results is None or dataroot is None:
        raise InputError("give RESULTS and --dataroot (nuScenes), or --kitti RESULTS_DIR --labels LABEL_DIR")
    from immmot.eval.nuscenes import evaluate, format_summary

    if fast:
        from immmot.eval.fast import evaluate as evaluate_fast

        summary = evaluate_fast(results, dataroot, version, split, out)
    else:
        summary = evaluate(results, dataroot, version, split, out, verbose=verbose)
    typer.echo(format_summary(summary))
    typer.echo(f"evaluated in {time.perf_counter() - t0:.1f} s")


TRACKER_CONFIG = preset(TRACKER_PRESET)


@app.command()
@user_errors
def track(
    dataroot: Annotated[Optional[Path], typer.Option(help="nuScenes dataroot.")] = None,
    detections: Annotated[Optional[Path], typer.Option(
        help="Detection results JSON (nuScenes format; for --av2-log keyed by timestamp).")] = None,
    out: Annotated[Optional[Path], typer.Option(
        help="Tracking results to write: a JSON file (nuScenes, AV2) or a folder (KITTI).")] = None,
    version: Annotated[str, typer.Option(help="Dataset version folder.")] = "v1.0-synth",
    split: Annotated[str, typer.Option(help="Split to track.")] = "synth_val",
    config: Annotated[Optional[Path], typer.Option(help="Tracker config (YAML).")] = None,
    set_: SetOpt = None,
    evaluate_: Annotated[bool, typer.Option("--eval", help="Evaluate the results afterwards.")] = False,
    rrd: RrdOpt = None,
    connect: ConnectOpt = None,
    no_points: NoPointsOpt = False,
    points: PointsOpt = "voxel",
    no_ghosts: NoGhostsOpt = False,
    rrd_per_scene: PerSceneOpt = False,
    sweeps: Annotated[int, typer.Option(help="nuScenes: accumulate N non-key sweeps into each point cloud.")] = 0,
    av2_log: Annotated[Optional[Path], typer.Option(help="Argoverse 2 sensor log folder (instead of --dataroot).")] = None,
    simulate_detections: Annotated[bool, typer.Option(
        help="AV2: detections from the simulated detector applied to the log's ground truth.")] = False,
    kitti_detections: Annotated[Optional[Path], typer.Option(
        help="KITTI: root holding pointrcnn_<Class>_<split>/<seq>.txt (instead of --dataroot).")] = None,
    kitti_calib: Annotated[Optional[Path], typer.Option(help="KITTI: folder of <seq>.txt calibration files.")] = None,
    kitti_labels: Annotated[Optional[Path], typer.Option(help="KITTI: folder of <seq>.txt label files (for --eval).")] = None,
    kitti_classes: Annotated[Optional[str], typer.Option(
        help="KITTI: comma-separated classes to track, of Car,Pedestrian,Cyclist (default: all whose folders exist).")] = None,
    seqs: Annotated[Optional[str], typer.Option(help="KITTI: comma-separated sequences (default: all found).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of --simulate-detections.")] = 0,
    workers: Annotated[int, typer.Option(
        help="Scenes tracked in parallel processes (the same results as 1; recordings need --rrd-per-scene).")] = 1,
    force: Annotated[bool, typer.Option(help="Overwrite existing outputs.")] = False,
) -> None:
    """Track a source (nuScenes dataroot, Argoverse 2 log or KITTI detection files): tracks, recording, metrics."""
    from immmot.app.pipeline import RecordingOptions, check_results_path
    from immmot.app.pipeline import track as run_pipeline
    from immmot.app.sources import SourceOptions, open_source
    from immmot.errors import InputError

    opts = SourceOptions(dataroot=dataroot, detections=detections, version=version, split=split, config=config,
                         overrides=tuple(set_ or ()), sweeps=sweeps, av2_log=av2_log,
                         simulate_detections=simulate_detections, seed=seed, kitti_detections=kitti_detections,
                         kitti_calib=kitti_calib, kitti_labels=kitti_labels, kitti_classes=_tuple(kitti_classes),
                         seqs=_tuple(seqs))
    opts.check()
    if out is None:
        raise InputError("--out is required")
    check_results_path(out, force, folder=opts.is_kitti)
    recording = RecordingOptions(rrd=rrd, connect=connect, points="none" if no_points else points,
                                 ghosts=not no_ghosts, per_scene=rrd_per_scene)
    source, cfg, _ = open_source(opts, evaluate=evaluate_)
    run_pipeline(source, cfg, out, recording=recording, evaluate=evaluate_, force=force, workers=workers,
                 echo=typer.echo, warn=lambda s: typer.echo(s, err=True))


def _tuple(text: str | None) -> tuple[str, ...] | None:
    """A comma-separated option as a tuple (None when not given)."""
    return tuple(s.strip() for s in text.split(",") if s.strip()) if text else None


DEMO_MARKER = ".immmot-demo"


@app.command()
@user_errors
def demo(
    out: Annotated[Path, typer.Option(help="Folder for the demo's world, results and metrics.")] = Path("out/demo"),
    config: Annotated[Optional[Path], typer.Option(help="Tracker config (YAML).")] = TRACKER_CONFIG,
    world: Annotated[Path, typer.Option(help="World config (YAML).")] = DEMO_WORLD_CONFIG,
    rrd: Annotated[Path, typer.Option("--rrd", help="Recording to write (replaced on every demo run).")] = Path(
        "recordings/demo.rrd"),
    no_points: NoPointsOpt = False,
) -> None:
    """The main job on the embedded default: synthesise a world, track it, evaluate with the devkit, record."""
    import shutil

    from immmot.errors import InputError
    from immmot.eval.nuscenes import evaluate, format_summary
    from immmot.synth.pipeline import VAL_SPLIT, generate, load_synth_config

    if out.exists() and any(out.iterdir()):
        if not (out / DEMO_MARKER).exists():
            raise InputError(f"{out}: exists and was not made by `immmot demo`; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / DEMO_MARKER).write_text("made by immmot demo; replaced by the next run\n")
    wcfg = load_synth_config(world)
    typer.echo(f"1/3 synthesising {wcfg.world.n_scenes} scenes ...")
    g = generate(wcfg, out / "world", workers=1)
    typer.echo(f"    {g.n_samples} samples, {g.n_annotations} annotations, {g.n_detections} detections "
               f"in {g.seconds:.1f} s")
    typer.echo("2/3 tracking and recording ...")
    from immmot.app.pipeline import RecordingOptions, track
    from immmot.app.sources import NuScenesSource
    from immmot.config.tree import load_tracker_config

    results = out / "results.json"
    source = NuScenesSource(g.root, wcfg.version, VAL_SPLIT, g.detections_path, config_label=str(config))
    track(source, load_tracker_config(config), results, force=True,
          recording=RecordingOptions(rrd=rrd, points="none" if no_points else "voxel", name="demo"),
          echo=lambda s: typer.echo("    " + s))
    typer.echo("3/3 evaluating with the nuScenes devkit ...")
    summary = evaluate(results, g.root, wcfg.version, VAL_SPLIT)
    typer.echo(format_summary(summary))
    typer.echo(f"results: {results}; metrics: {summary.summary_path}")


@app.command()
@user_errors
def view(
    rrd: Annotated[Path, typer.Argument(help="Recording to open (.rrd).")],
    web: Annotated[bool, typer.Option(help="Serve Rerun's web viewer on localhost (no display needed).")] = False,
    web_port: Annotated[int, typer.Option(help="Port of the web viewer page.")] = 9090,
    data_port: DataPortOpt = 9091,
    no_browser: Annotated[bool, typer.Option("--no-browser", help="Do not open a browser with --web.")] = False,
) -> None:
    """Open a recording in the Rerun viewer (or say how, when there is no display)."""
    from viewer.cli_support import view_command

    raise typer.Exit(view_command(rrd, web=web, web_port=web_port, data_port=data_port, open_browser=not no_browser))


@app.command("inspect")
@user_errors
def inspect_(
    rrd: Annotated[Path, typer.Argument(help="Recording (.rrd) with an error index.")],
    track: Annotated[Optional[int], typer.Option(help="Track id to inspect.")] = None,
    event: Annotated[Optional[str], typer.Option(
        help="Error event kind: idsw (id switch), fp (false positive), fn (missed object), death.")] = None,
    next_: Annotated[Optional[int], typer.Option(
        "--next", help="Which matching event, 0-based in frame order: 0 the first (default), 1 the next, ...")] = None,
    web: Annotated[bool, typer.Option(
        help="Serve Rerun's web viewer on localhost (the default without a display).")] = False,
    connect: Annotated[Optional[str], typer.Option(
        help="Drive a running native viewer (rerun+http://127.0.0.1:9876/proxy, host:port or a port).")] = None,
    web_port: Annotated[int, typer.Option(help="Port of the web viewer page.")] = 9090,
    data_port: DataPortOpt = 9091,
    no_browser: Annotated[bool, typer.Option("--no-browser", help="Do not open a browser with --web.")] = False,
    blueprint_out: Annotated[Optional[Path], typer.Option(
        help="Write the inspector blueprint (.rbl) here and exit without opening a viewer.")] = None,
) -> None:
    """Show one error of a recording: the frame, the track's plots and story, the 3D view at the place.

    --event KIND: the first event of that kind (of --track if given; an id switch counts for both its tracks).

    --next K: the K-th matching event instead, 0-based, in frame order.

    --track alone: the track's first error event, else its first frame. Neither: the first error event.
    """
    from immmot.errors import InputError
    from viewer import inspect as insp

    if web and connect is not None:
        raise InputError("give --web or --connect, not both")
    index = insp.read_index(rrd)
    target = insp.select(index, track=track, kind=event, nth=next_)
    typer.echo(insp.describe(target))
    if blueprint_out is not None:
        insp.save_blueprint(index, target, blueprint_out)
        files = " ".join(str(f) for f in (index.files or (rrd,)))
        typer.echo(f"wrote {blueprint_out} (blueprint of application {index.application_id!r}; open it with the "
                   f"recording: `rerun {files} {blueprint_out}`; its time panel holds the cursor at frame "
                   f"{target.frame})")
        return
    raise typer.Exit(insp.show(index, target, web=web, connect=connect, web_port=web_port, data_port=data_port,
                               open_browser=not no_browser, out=typer.echo))


@app.command()
@user_errors
def explain(
    rrd: Annotated[Path, typer.Argument(help="Recording (.rrd).")],
    track: Annotated[int, typer.Option(help="Track id.")],
) -> None:
    """Print a track's life story and its error events."""
    from viewer import inspect as insp

    typer.echo(insp.explain(insp.read_index(rrd), track))


from immmot.bench.cli import bench_app  # noqa: E402

app.add_typer(bench_app, name="bench")


def main() -> None:  # pragma: no cover - entry point
    app()


from immmot.app.fit_cli import fit as _fit  # noqa: E402
from immmot.app.sweep_cli import sweep as _sweep  # noqa: E402

app.command("fit")(_fit)
app.command("sweep")(_sweep)

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

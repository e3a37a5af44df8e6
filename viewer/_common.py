"""Helpers shared by the in-process sink (:mod:`viewer.logger`) and the writer-process sink
(:mod:`viewer.process_sink`): recording file names and reservations, Ctrl-C deferral.

Kept free of rerun (and of pyarrow, pandas, scipy) so that a tracking process that writes
its recording through writer processes never imports them (~100 MB of RSS, ~1.5 s).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path

from immmot.errors import InputError

KEY_FRAME_HZ = 2.0  # nuScenes key frames: the default playback rate (KITTI and Argoverse 2 pass 10)
POINT_MODES = ("voxel", "full", "none")


SERIES_SUFFIX = ".tracks.rrd"


def series_file(recording: str | Path) -> Path:
    """``run.rrd`` -> ``run.tracks.rrd``: the file of the per-track series and stories.

    Thousands of one-track entities are most of the cost of loading a recording in the viewer
    (each is a chunk of its own), and only the inspector shows them; kept beside the recording
    with the same recording id, they load only when asked for (``immmot inspect``, or both
    files given to the viewer, which merges them into one recording).
    """
    p = Path(recording)
    stem = p.name[:-len(".rrd")] if p.name.endswith(".rrd") else p.name
    return p.with_name(stem + SERIES_SUFFIX)


def recording_files(path: str | Path) -> tuple[Path, ...]:
    """The files of one recording: the ``.rrd`` and, when it was written beside it, its per-track
    file (``series_file``); a viewer given both merges them."""
    p = Path(path)
    side = series_file(p)
    return (p, side) if side.is_file() and side != p else (p,)


def point_mode(points: bool | str | None) -> str:
    """``True`` / ``"voxel"``: decimated for display; ``"full"``: every point; ``False`` / ``"none"``: none."""
    if points is True:
        return "voxel"
    if points is False or points is None:
        return "none"
    if points not in POINT_MODES:
        raise InputError(f"--points {points}: expected one of {', '.join(POINT_MODES)}")
    return str(points)


def safe_name(name: str) -> str:
    """A file name for a scene name: letters, digits, '.', '_' and '-' kept, the rest '_'."""
    out = "".join(c if c.isalnum() or c in "._-" else "_" for c in name).strip(".")
    return out or "scene"


def reserve_folder(path: Path, force: bool) -> None:
    """The folder of a per-scene run: created, or empty, or (``force``) its .rrd files removed."""
    if path.suffix == ".rrd":
        raise InputError(f"{path}: one recording per scene needs a folder, not a .rrd file name")
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder")
    if path.is_dir():
        entries = list(path.iterdir())
        if entries and not force:
            raise InputError(f"{path}: folder exists and is not empty; pass --force to replace its recordings")
        others = [e.name for e in entries if e.suffix != ".rrd"]
        if others:
            raise InputError(f"{path}: holds files that are not recordings ({', '.join(sorted(others)[:3])}); "
                             "choose another folder")
        for e in entries:
            e.unlink()
    path.mkdir(parents=True, exist_ok=True)


def reserve_file(path: Path, force: bool) -> None:
    """A one-file recording: must end in .rrd, not exist (unless ``force``); parent folders created.

    Without ``force`` the name is reserved atomically (an empty file) against a concurrent run.
    """
    if path.suffix != ".rrd":
        raise InputError(f"{path}: a Rerun recording must end in .rrd")
    if path.is_dir():
        raise InputError(f"{path}: is a directory")
    if path.exists() and not force:
        raise InputError(f"{path}: already exists; pass --force to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not force:
        try:
            with open(path, "xb"):
                pass
        except FileExistsError:
            raise InputError(f"{path}: already exists; pass --force to overwrite it") from None


@contextlib.contextmanager
def sigint_deferred():
    """Hold a Ctrl-C (SIGINT) until the block is done, then raise it as usual.

    Sending a batch or closing the file is never cut in half: an interrupt arriving then
    is raised right after, when the sink is consistent again and ``close()`` can finish the
    recording. Only possible in the main thread (elsewhere there is no SIGINT to hold).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[tuple] = []
    try:
        old = signal.signal(signal.SIGINT, lambda *a: caught.append(a))
    except ValueError:  # not the main interpreter
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if caught:
            if callable(old):
                old(*caught[0])
            elif old == signal.SIG_DFL:
                raise KeyboardInterrupt

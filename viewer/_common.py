"""Helpers shared by the in-process sink (:mod:`viewer.logger`) and the writer-process sink
(:mod:`viewer.process_sink`): recording file names and reservations, the watch on Rerun's file
writer, Ctrl-C (and SIGTERM, SIGHUP) deferral.

Kept free of rerun (and of pyarrow, pandas, scipy) so that a tracking process that writes
its recording through writer processes never imports them (~100 MB of RSS, ~1.5 s).
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import threading
import time
from pathlib import Path

from immmot.errors import InputError
from immmot.io.atomic import OutputError, check_writable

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


PARTIAL_SUFFIX = ".partial.rrd"


def partial_name(rrd: str | Path) -> Path:
    """Where an interrupted run keeps its recording: ``<stem>.partial.rrd`` beside ``rrd``."""
    rrd = Path(rrd)
    return rrd.with_name(rrd.stem + PARTIAL_SUFFIX)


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


def scene_file(folder: Path, scene: str, taken) -> Path:
    """``<folder>/<scene>.rrd`` of a per-scene run, or ``<scene>-2.rrd``, ``-3``, ... when that name is
    in ``taken`` (the files of this run so far): a scene name seen again never overwrites a recording."""
    base = safe_name(scene)
    path, k = folder / f"{base}.rrd", 2
    while path in taken:
        path, k = folder / f"{base}-{k}.rrd", k + 1
    return path


def check_scene_folder(path: Path, force: bool) -> None:
    """The folder of a per-scene run may be (re)written: a folder name (not ``.rrd``), absent or
    empty or (``force``) holding recordings only, and creatable or writable
    (:func:`immmot.io.atomic.check_writable`). Changes nothing."""
    path = Path(path)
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
        check_writable(path / "scene.rrd", "recordings")
    else:
        check_writable(path, "recordings")


def reserve_folder(path: Path, force: bool) -> None:
    """The folder of a per-scene run: created, or empty, or (``force``) its .rrd files removed
    (checked first by :func:`check_scene_folder`)."""
    check_scene_folder(path, force)
    if path.is_dir():
        for e in path.iterdir():
            e.unlink()
    path.mkdir(parents=True, exist_ok=True)


def reserve_file(path: Path, force: bool) -> None:
    """A one-file recording: must end in .rrd, not exist (unless ``force``), its folder writable
    (:func:`immmot.io.atomic.check_writable`); parent folders created.

    Without ``force`` the name is reserved atomically (an empty file) against a concurrent run.
    """
    if path.suffix != ".rrd":
        raise InputError(f"{path}: a Rerun recording must end in .rrd")
    if path.is_dir():
        raise InputError(f"{path}: is a directory")
    if path.exists() and not force:
        raise InputError(f"{path}: already exists; pass --force to overwrite it")
    check_writable(path, "recording")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not force:
        try:
            with open(path, "xb"):
                pass
        except FileExistsError:
            raise InputError(f"{path}: already exists; pass --force to overwrite it") from None


STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))
"""Signals the CLI turns into the Ctrl-C path (:func:`immmot.app.cli.user_errors`); held like SIGINT
by :func:`sigint_deferred` while a Python handler is installed for them."""


@contextlib.contextmanager
def sigint_deferred():
    """Hold a Ctrl-C (SIGINT) until the block is done, then raise it as usual; SIGTERM and SIGHUP
    too when a Python handler turns them into an exception (the CLI's), so they cut nothing in half.

    Sending a batch or closing the file is never cut in half: an interrupt arriving then
    is raised right after, when the sink is consistent again and ``close()`` can finish the
    recording. Only possible in the main thread (elsewhere there is no SIGINT to hold).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[tuple] = []
    held: dict[int, object] = {}
    try:
        held[signal.SIGINT] = signal.signal(signal.SIGINT, lambda *a: caught.append(a))
        for s in STOP_SIGNALS:
            if callable(signal.getsignal(s)):
                held[s] = signal.signal(s, lambda *a: caught.append(a))
    except ValueError:  # not the main interpreter
        for s, h in held.items():
            signal.signal(s, h)
        yield
        return
    try:
        yield
    finally:
        for s, h in held.items():
            signal.signal(s, h)
        if caught:
            old = held[caught[0][0]]
            if callable(old):
                old(*caught[0])
            elif old == signal.SIG_DFL:
                raise KeyboardInterrupt


# ---------------------------------------------------------------------------------------- Rerun's file writer

STALL_SECONDS = 60.0
"""A recording file that has not grown for this long while frames were sent to it: its writer failed."""


def _free_bytes(folder: Path) -> int | None:
    """Bytes this process may still write on ``folder``'s filesystem (None when unknown)."""
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):
        return None
    blocks = st.f_bfree if hasattr(os, "geteuid") and os.geteuid() == 0 else st.f_bavail
    return blocks * st.f_frsize


def _file_size_limit() -> int | None:
    """The process's file size limit (``ulimit -f``), None when unlimited or unknown."""
    try:
        import resource
    except ImportError:
        return None
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    return None if soft == resource.RLIM_INFINITY else int(soft)


class FileWatch:
    """Watches the files Rerun's file writer threads write, to notice at once when one failed.

    Rerun 0.41's file sink logs a write error (a full disk, a file size limit) as a Rust ERROR
    line and stops writing, while logging goes on without a word; a blocking ``flush`` issued
    while that thread dies can wait forever. So the sink never asks the writer: after every batch
    it asks the filesystem (:meth:`check`). A file sent data that did not grow while its
    filesystem has no free space left, or that reached the process's file size limit, has failed;
    one whose data has not landed for :data:`STALL_SECONDS` has too. Each file is named in the
    error by the name given to :meth:`add` (the output the user named, not a temporary file).
    """

    def __init__(self) -> None:
        self._files: dict[Path, list] = {}  # path -> [shown name, size at the last check, waiting since]

    def add(self, path: Path, shown: Path | None = None) -> None:
        self._files[Path(path)] = [Path(shown or path), -1, None]

    def remove(self, path: Path) -> None:
        self._files.pop(Path(path), None)

    def clear(self) -> None:
        self._files.clear()

    def check(self, sent: set[Path] | None = None) -> None:
        """Raise :class:`immmot.io.atomic.OutputError` for a file whose writer failed. ``sent``: the
        files sent data since the previous check (default: all of them)."""
        now = time.monotonic()
        limit = _file_size_limit()
        for path, st in self._files.items():
            shown = st[0]
            try:
                size = path.stat().st_size
            except OSError as exc:
                raise OutputError(shown, f"the recording file went away ({exc.strerror})", "recording") from None
            if limit is not None and size >= limit:
                raise OutputError(shown, f"{os.strerror(errno.EFBIG)} (the file size limit is {limit} bytes)",
                                  "recording")
            grew, st[1] = size != st[1], size
            if grew:
                st[2] = None
            elif sent is None or path in sent:
                free = _free_bytes(path.parent)
                if free is not None and free <= 0:
                    raise OutputError(shown, os.strerror(errno.ENOSPC), "recording")
                st[2] = now if st[2] is None else st[2]
            if st[2] is not None and now - st[2] > STALL_SECONDS:
                raise OutputError(shown, f"nothing was written for {now - st[2]:.0f} s although frames were sent "
                                         "(Rerun's file writer stopped: its ERROR line above says why)", "recording")

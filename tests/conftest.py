"""What the test files share: parallel runs, the numba warm-up, the synthetic worlds, the ``slow`` rule,
shared functions.

* Parallel runs: ``make test`` runs the suite on pytest-xdist workers (``-n 2 --dist loadfile``: each
  test file on one worker, so that a module-scoped fixture is built once); a plain ``pytest`` runs it
  in one process. What the processes of one run share lives in :func:`run_folder` (pytest's base
  temporary folder of the run), each shared thing made by one of them under a lock (:func:`run_lock`);
  :func:`free_port` hands each worker ports that no other worker gets.
* numba: at session start every compiled kernel is compiled, or loaded from numba's on-disk cache,
  on a tiny input (:func:`warm_numba`: :mod:`immmot.warmup`), so that no test carries the compile
  time and the child processes some tests start find the cache filled. Under xdist each worker
  does it (one at a time, so that a cold cache is compiled once and loaded by the others) and the
  controller, which runs no test, does not.
* Synthetic worlds: :class:`SynthWorlds` generates each distinct world once per run (session
  scope, in the run's shared folder, whichever worker asks first) and each process reads its
  frames once; ``demo_scene`` (one scene of configs/synth_demo.yaml, 40 key frames) is the world
  several test files share. The worlds are read-only: after each test file that uses them they are
  checked unchanged (their frames and their files), and a file that changed one gets an error.
* ``slow`` marks the tests that run the nuScenes devkit's evaluation (itself or through a fixture
  they set up); a test that runs it in this process without the marker fails. CI runs every test;
  ``-m "not slow"`` leaves them out of a quick local run.
* Shared functions: :class:`Keep` (a sink keeping every report), reading a recording back (:func:`recording_rows`,
  :func:`recording_entities`, :func:`rrd_verify`), :func:`three_scenes`, :data:`CHILD_PROLOGUE` of the SIGINT
  tests' child scripts, and the small Argoverse 2 logs (:func:`write_small_log`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import functools
import hashlib
import itertools
import os
import pickle
import random
import socket
import subprocess
import textwrap
import warnings
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
TRACKER_CFG = CONFIGS / "imm_mot_nuscenes.yaml"
WORLD_CFG = CONFIGS / "synth_demo.yaml"

# ----------------------------------------------------------------------------- parallel runs


def xdist_worker(config: pytest.Config) -> str | None:
    """This process's pytest-xdist worker id (``gw0``, ...), or None when it is not a worker."""
    workerinput = getattr(config, "workerinput", None)
    return workerinput["workerid"] if workerinput is not None else None


def xdist_controller(config: pytest.Config) -> bool:
    """Whether this process is pytest-xdist's controller, which hands the tests to its workers and runs none."""
    return xdist_worker(config) is None and getattr(config.option, "dist", "no") != "no"


def run_folder(factory: pytest.TempPathFactory) -> Path:
    """The folder every process of this run shares: pytest's base temporary folder of the run. A
    worker's own base folder (``popen-gw0``, ...) is inside the controller's; a run without workers
    has only its own. Never the folder above that, which other runs share."""
    base = factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@contextlib.contextmanager
def run_lock(factory: pytest.TempPathFactory, name: str) -> Iterator[Path]:
    """Hold the run-wide lock ``name`` (an exclusive ``flock`` on ``shared/<name>.lock`` of
    :func:`run_folder`) while the block runs; yields that ``shared`` folder."""
    shared = run_folder(factory) / "shared"
    shared.mkdir(exist_ok=True)
    with open(shared / f"{name}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield shared
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _ephemeral_low() -> int:
    """The lowest port the OS hands out by itself (to ``bind(port 0)`` and to outgoing connections)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


PORT_BASE = 10000
"""The first port of the band :func:`free_port` splits between the workers (the band ends below the
ports the OS hands out itself)."""


def _port_band() -> range:
    """This process's share of the ports from :data:`PORT_BASE` up to the OS's own ones: one slice per
    xdist worker (``PYTEST_XDIST_WORKER`` = ``gwN``, ``PYTEST_XDIST_WORKER_COUNT``), all of it without workers."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if worker[2:].isdigit() else 0
    count = max(int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1), index + 1)
    size = (_ephemeral_low() - PORT_BASE) // count
    return range(PORT_BASE + index * size, PORT_BASE + (index + 1) * size)


def _bindable(port: int) -> bool:
    """Whether a server could listen on 127.0.0.1:port now (SO_REUSEADDR, as the servers the tests start)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@functools.cache
def _port_sequence() -> Iterator[int]:
    """This process's ports, each handed out once: its band from a random place, round to that place."""
    band = _port_band()
    if len(band) < 100:  # no room below the OS's ports: let the OS pick (viewer.app.free_port)
        return iter(())
    start = random.Random().randrange(len(band))  # another run of the suite on this machine starts elsewhere
    return itertools.chain(band[start:], band[:start])


def free_port() -> int:
    """A TCP port on 127.0.0.1 that can be bound now, for a test that must name a port before
    something listens on it (a child process given ``--web-port N``). Each xdist worker takes its
    ports from its own band (:func:`_port_band`), below the range the OS picks ports from for
    ``bind(0)`` and outgoing connections, and never hands out a port twice: no other worker, and no
    connection of this one, can take the port between this call and the child's ``bind``."""
    for port in _port_sequence():
        if _bindable(port):
            return port
    from viewer.app import free_port as os_pick

    return os_pick()


# ----------------------------------------------------------------------------- numba warm-up


def warm_numba() -> tuple[float, int]:
    """Every kernel of every preset kind of tracker compiled or loaded (:func:`immmot.warmup.warm_up`:
    the paper's method, the baseline, each association metric, each lifecycle kind). (Seconds taken,
    kernels compiled.)"""
    from immmot.warmup import warm_up

    done = warm_up(echo=None)
    return done.seconds, done.compiled


_WARM_UP_LINES = pytest.StashKey[list]()


def pytest_sessionstart(session: pytest.Session) -> None:
    """The numba warm-up, before any test runs (not on xdist's controller: its workers each do it,
    one at a time under a run-wide lock, so that a cold cache is compiled by the first and loaded by
    the others). A failure here is only reported: the tests that use the failing code fail on their
    own, with their own names."""
    config = session.config
    if xdist_controller(config):
        return
    try:
        if xdist_worker(config) is not None:
            with run_lock(config._tmp_path_factory, "numba"):  # the factory pytest's tmp_path_factory returns
                seconds, compiled = warm_numba()
        else:
            seconds, compiled = warm_numba()
        line = (f"numba warm-up: every kernel compiled or loaded from the cache in {seconds:.1f} s"
                f" ({compiled} compiled)")
    except Exception as exc:  # noqa: BLE001 - the tests report it properly
        line = f"numba warm-up failed ({type(exc).__name__}: {exc}); the tests will show where"
    if xdist_worker(config) is not None:
        config.workeroutput["numba_warm_up"] = line  # reported by the controller (pytest_testnodedown)
        return
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line(line)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:
    """xdist's controller: keep each worker's warm-up line for the end of the report."""
    line = getattr(node, "workeroutput", {}).get("numba_warm_up")
    if line:
        lines = node.config.stash.setdefault(_WARM_UP_LINES, [])
        lines.append(f"{node.workerinput['workerid']}: {line}")


def pytest_terminal_summary(terminalreporter, exitstatus, config: pytest.Config) -> None:
    """xdist's controller: each worker's warm-up line (a run without workers printed its own at the start)."""
    for line in sorted(config.stash.get(_WARM_UP_LINES, [])):
        terminalreporter.write_line(line)


# ----------------------------------------------------------------------------- the slow marker

_DEVKIT_RUNS = [0]
_RUNS_AT_SETUP = pytest.StashKey[int]()


def _count_devkit_runs() -> None:
    """Count every ``TrackingEval.main`` of the nuScenes devkit run in this process."""
    try:
        from nuscenes.eval.tracking.evaluate import TrackingEval
    except Exception:  # noqa: BLE001 - no devkit: nothing runs it
        return
    main = TrackingEval.main

    @functools.wraps(main)
    def counted(self, *args, **kwargs):
        _DEVKIT_RUNS[0] += 1
        return main(self, *args, **kwargs)

    TrackingEval.main = counted


def pytest_configure(config: pytest.Config) -> None:
    _count_devkit_runs()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    item.stash[_RUNS_AT_SETUP] = _DEVKIT_RUNS[0]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """A test that ran the devkit's evaluation (in its setup, call or teardown) must be marked ``slow``."""
    outcome = yield
    report = outcome.get_result()
    ran = _DEVKIT_RUNS[0] - item.stash.get(_RUNS_AT_SETUP, _DEVKIT_RUNS[0])
    if report.when == "teardown" and ran and report.passed and item.get_closest_marker("slow") is None:
        report.outcome = "failed"
        report.longrepr = (f"{item.nodeid} ran the nuScenes devkit's evaluation {ran} time(s) "
                           "but is not marked @pytest.mark.slow")


# ----------------------------------------------------------------------------- synthetic worlds


class SynthWorld(NamedTuple):
    """A generated world: its folder (the dataroot, ``summary.root``), how it was made, its frames."""

    folder: Path
    summary: object  # immmot.synth.pipeline.GenerationSummary
    cfg: object  # immmot.synth.pipeline.SynthConfig
    frames: list  # the key frames of split synth_val, ground truth included


def _fingerprint(world: SynthWorld) -> tuple[str, str]:
    """What a test must not change of a world: (digest of its frames, digest of its files' names, sizes
    and modification times)."""
    frames = hashlib.sha256(pickle.dumps(world.frames, protocol=pickle.HIGHEST_PROTOCOL)).hexdigest()
    files = hashlib.sha256()
    for f in sorted(world.folder.rglob("*")):
        st = f.lstat()
        files.update(f"{f.relative_to(world.folder)} {st.st_size} {st.st_mtime_ns}\n".encode())
    return frames, files.hexdigest()


class SynthWorlds:
    """Worlds of configs/synth_demo.yaml with overrides, each generated once per run (by the first
    process of the run that asks for it, into ``shared/world-<digest of the overrides>`` of
    :func:`run_folder`, under that world's :func:`run_lock`) and read once per process."""

    def __init__(self, factory: pytest.TempPathFactory) -> None:
        self._factory = factory
        self._cache: dict[tuple, SynthWorld] = {}
        self._fingerprints: dict[tuple, tuple[str, str]] = {}

    def get(self, *overrides: str, points: bool = True) -> SynthWorld:
        """The world with ``overrides`` (``world.n_scenes=1``, ...); ``points``: frames with their LiDAR points."""
        key = (overrides, points)
        if key not in self._cache:
            from immmot.data.nuscenes.reader import iter_frames
            from immmot.data.nuscenes.results import load_detections
            from immmot.synth.pipeline import VAL_SPLIT, generate, load_synth_config

            name = "world-" + hashlib.sha256(repr(overrides).encode()).hexdigest()[:16]
            with run_lock(self._factory, name) as shared:
                folder = shared / name
                made = folder / "made.pickle"  # (cfg, summary), written last: the world is whole
                if not made.is_file():
                    cfg = load_synth_config(WORLD_CFG, list(overrides))
                    summary = generate(cfg, folder / "world", overwrite=True)  # over a crashed attempt's
                    tmp = made.with_suffix(".tmp")
                    tmp.write_bytes(pickle.dumps((cfg, summary)))
                    tmp.replace(made)
                cfg, summary = pickle.loads(made.read_bytes())
            dets, _ = load_detections(summary.detections_path)
            frames = list(iter_frames(summary.root, cfg.version, VAL_SPLIT, dets, load_points=points))
            world = SynthWorld(folder / "world", summary, cfg, frames)
            self._cache[key] = world
            self._fingerprints[key] = _fingerprint(world)
        return self._cache[key]

    def changed(self) -> list[str]:
        """The worlds changed since they were read or last checked (their frames in this process, their
        files by any process): one line each. The worlds as they are now are the next check's reference."""
        out = []
        for key, world in self._cache.items():
            now = _fingerprint(world)
            what = [w for w, a, b in zip(("its frames", "its files"), now, self._fingerprints[key]) if a != b]
            if what:
                out.append(f"the world {' '.join(key[0])} (points={key[1]}): {' and '.join(what)}")
            self._fingerprints[key] = now
        return out


@pytest.fixture(scope="session")
def synth_worlds(tmp_path_factory: pytest.TempPathFactory) -> SynthWorlds:
    """The run's synthetic worlds, shared and read-only (copy what you change: ``copy.deepcopy(frames)``,
    your own folder): :func:`worlds_unchanged` fails a test file that changed one."""
    return SynthWorlds(tmp_path_factory)


_WORLD_USERS = pytest.StashKey[set]()


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list) -> None:
    config.stash[_WORLD_USERS] = {item.path for item in items if "synth_worlds" in item.fixturenames}


@pytest.fixture(scope="module", autouse=True)
def worlds_unchanged(request: pytest.FixtureRequest) -> Iterator[None]:
    """After the last test of a file that uses the synthetic worlds: an error naming the file if one of
    its tests changed a world's frames (in this process) or files (the next file's tests would get
    the changed world)."""
    if request.path not in request.config.stash.get(_WORLD_USERS, set()):
        yield
        return
    worlds: SynthWorlds = request.getfixturevalue("synth_worlds")
    yield
    changed = worlds.changed()  # said once, by this file
    assert not changed, f"{request.node.nodeid} changed what the other test files share: " + "; ".join(changed)


@pytest.fixture(scope="session")
def demo_scene(synth_worlds: SynthWorlds) -> SynthWorld:
    """One scene of the demo world (20 s, 40 key frames, points included): the same world as
    ``immmot demo --world`` with ``n_scenes: 1``. Read-only: tests write into their own folders."""
    return synth_worlds.get("world.n_scenes=1")


# ----------------------------------------------------------------------------- tracking and recordings


class Keep:
    """A sink keeping every report."""

    def __init__(self) -> None:
        self.reports = []

    def on_frame(self, report) -> None:
        self.reports.append(report)

    def close(self) -> None:
        pass


class Compiles:
    """How many numba compilations started inside :func:`counting_compiles`."""

    n = 0


@contextlib.contextmanager
def counting_compiles() -> Iterator[Compiles]:
    """``with counting_compiles() as c: ...``: ``c.n`` numba compilations started inside the block."""
    from numba.core import event

    count = Compiles()

    class Listener(event.Listener):
        def on_start(self, ev) -> None:
            count.n += 1

        def on_end(self, ev) -> None:
            pass

    with event.install_listener("numba:compile", Listener()):
        yield count


def nonblank_lines(text: str) -> list[str]:
    """The lines of a command's output that are not blank."""
    return [ln for ln in text.splitlines() if ln.strip()]


def one_error_line(r) -> str:
    """A CLI result that failed the way a user error must: exit code 2 and exactly one ``error:`` line."""
    lines = nonblank_lines(r.output)
    assert r.exit_code == 2, r.output
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


def three_scenes(frames: list) -> list:
    """The first 36 frames as three scenes of 12 (the first keeps its name, then "second", "third"), no points."""
    names = [frames[0].scene, "second", "third"]
    return [dataclasses.replace(f, scene=names[k // 12], index=k % 12, points=None) for k, f in enumerate(frames[:36])]


@functools.lru_cache(maxsize=16)
def _all_chunks(path: str, mtime_ns: int, static: bool) -> tuple:
    """Every (static or temporal) chunk of a recording and of its per-track file beside it (the
    same recording): one RrdReader pass each, then filtered in Python."""
    from rerun.chunk import RrdReader

    from viewer._common import recording_files

    files = [str(f) for f in recording_files(path)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # files without a footer (live --save) warn "legacy format"
        return tuple(c for f in files for c in RrdReader(f).stream().filter(is_static=static).to_chunks())


def recording_chunks(path: Path, entity: str, static: bool = False) -> list:
    """The chunks of one entity of a recording (and of its per-track file)."""
    e = entity if entity.startswith("/") else "/" + entity
    return [c for c in _all_chunks(str(path), path.stat().st_mtime_ns, static) if c.entity_path == e]


def recording_rows(path: Path, entity: str, component: str) -> dict[int, list]:
    """frame -> the component's value at that frame (temporal data of one entity)."""
    from viewer import entities as E

    out: dict[int, list] = {}
    for c in recording_chunks(path, entity):
        b = c.to_record_batch()
        for f, v in zip(b.column(E.TIMELINE_FRAME).to_pylist(), b.column(component).to_pylist()):
            out[f] = v
    return out


def rrd_verify(path: Path) -> subprocess.CompletedProcess:
    """``rerun rrd verify`` of one file."""
    from viewer.app import rerun_binary

    return subprocess.run([rerun_binary(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "CI": "1"})


def recording_entities(path: Path, *, with_series: bool = True) -> set[str]:
    """The entity paths of a recording (``with_series``: and of its per-track file)."""
    from rerun.chunk import RrdReader

    from viewer._common import recording_files

    files = recording_files(path) if with_series else (path,)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {c.entity_path for f in files for c in RrdReader(f).stream()}


CHILD_PROLOGUE = textwrap.dedent("""
    import signal
    # a terminal's process: Ctrl-C raises KeyboardInterrupt, whatever the test runner's disposition
    # (a shell's background jobs start with SIGINT ignored, and the child would inherit that)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import dataclasses, os, sys, time
    os.environ["CI"] = "1"
    from immmot.config.tree import load_tracker_config
    from immmot.data.nuscenes.reader import iter_frames
    from immmot.data.nuscenes.results import load_detections
    from immmot.run import run_tracker


    class Progress:  # a sink that prints every frame the tracker hands out (the parent waits for the lines)
        n = 0
        def on_frame(self, r):
            self.n += 1
            print("logged", self.n, flush=True)
        def close(self):
            pass
""")
"""The start of the SIGINT tests' child scripts (tests/test_viewer.py and tests/test_viewer_process.py)."""


# ----------------------------------------------------------------------------- small Argoverse 2 logs

SHIPPED_LOG_ID = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
T0 = 315966253660357000  # ns
DT = 100_000_000  # 10 Hz


def shipped_log() -> Path:
    """The real AV2 log of the shared data folder."""
    from immmot.paths import shared_data_dir

    return shared_data_dir() / "av2" / SHIPPED_LOG_ID


needs_log = pytest.mark.skipif(not shipped_log().is_dir(), reason="shared AV2 log not present")


def quat_z(yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation by ``yaw`` about z."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_euler("z", yaw).as_quat()
    return float(w), float(x), float(y), float(z)


def write_table(path: Path, columns: dict) -> None:
    """One Feather file (parents created)."""
    import pyarrow as pa
    import pyarrow.feather as pf

    path.parent.mkdir(parents=True, exist_ok=True)
    pf.write_feather(pa.table(columns), str(path))


def ego_pose(t: float) -> tuple[np.ndarray, float]:
    """The small log's ego: drives along +x at 2 m/s from (100, 200, 10), yaw 0.3 rad, turning 0.1 rad/s."""
    return np.array([100.0 + 2.0 * t, 200.0, 10.0]), 0.3 + 0.1 * t


def write_small_log(root: Path, *, n: int = 12, categories: tuple[str, ...] = ("REGULAR_VEHICLE", "PEDESTRIAN"),
                    sweep_frames: tuple[int, ...] = (3,), drop_pose: int | None = None,
                    annotation_overrides: dict | None = None, drop_annotation_column: str | None = None) -> Path:
    """A log of ``n`` frames at 10 Hz. Object k of ``categories`` moves in the CITY frame at
    (5 m/s, 0) from (110 + 10 k, 205, 10.8); its cuboid is written in the ego frame."""
    from scipy.spatial.transform import Rotation

    ts = [T0 + i * DT for i in range(n)]
    rows: dict[str, list] = {k: [] for k in ("timestamp_ns", "track_uuid", "category", "length_m", "width_m",
                                             "height_m", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m",
                                             "num_interior_pts")}
    for i, t_ns in enumerate(ts):
        t = i * DT * 1e-9
        e_t, e_yaw = ego_pose(t)
        R = Rotation.from_euler("z", e_yaw).as_matrix()
        for k, cat in enumerate(categories):
            city = np.array([110.0 + 10 * k + 5.0 * t, 205.0, 10.8])
            local = R.T @ (city - e_t)
            obj_yaw = 0.0 - e_yaw  # heading +x in the city
            q = quat_z(obj_yaw)
            for key, v in zip(("timestamp_ns", "track_uuid", "category", "length_m", "width_m", "height_m",
                               "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m", "num_interior_pts"),
                              (t_ns, f"track-{k}", cat, 4.5, 1.9, 1.6, *q, *local, 200)):
                rows[key].append(v)
    for key, (row, value) in (annotation_overrides or {}).items():
        rows[key][row] = value
    if drop_annotation_column:
        rows.pop(drop_annotation_column)
    write_table(root / "annotations.feather", rows)

    # ego poses at 20 Hz-ish: the annotated timestamps plus in-between ones (as real logs)
    pose_ts = sorted(set(ts) | {t + DT // 2 for t in ts})
    if drop_pose is not None:
        pose_ts.remove(ts[drop_pose])
    p: dict[str, list] = {k: [] for k in ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")}
    for t_ns in pose_ts:
        e_t, e_yaw = ego_pose((t_ns - T0) * 1e-9)
        for key, v in zip(p, (t_ns, *quat_z(e_yaw), *e_t)):
            p[key].append(v)
    write_table(root / "city_SE3_egovehicle.feather", p)

    write_table(root / "calibration" / "egovehicle_SE3_sensor.feather", {
        "sensor_name": ["ring_front_center", "up_lidar", "down_lidar"],
        "qw": [0.5, 1.0, 0.0], "qx": [-0.5, 0.0, -1.0], "qy": [0.5, 0.0, 0.0], "qz": [-0.5, 0.0, 0.0],
        "tx_m": [1.6, 1.35, 1.35], "ty_m": [0.0, 0.0, 0.0], "tz_m": [1.4, 1.64, 1.52]})
    for i in (k for k in sweep_frames if k < n):
        write_table(root / "sensors" / "lidar" / f"{ts[i]}.feather", {
            "x": np.array([1.0, 0.0, 3.0], np.float16), "y": np.array([0.0, 2.0, 0.0], np.float16),
            "z": np.array([0.0, 0.5, -1.0], np.float16), "intensity": np.array([10, 20, 30], np.uint8),
            "laser_number": np.array([0, 1, 40], np.uint8), "offset_ns": np.array([0, 1000, 2000], np.int32)})
    return root

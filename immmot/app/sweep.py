"""``immmot sweep``: tracker parameter sweeps, each trial tracked and scored in a worker process.

A sweep varies keys of the tracker config (the keys of ``--set``) on top of a preset and fixed
overrides, either over a grid (``--grid KEY=v1,v2``, the cartesian product of every ``--grid``) or
by an Optuna search (``--search KEY=LO:HI`` float, ``KEY=LO:HI:log`` float on a log scale,
``KEY=LO:HI:int`` integer, ``KEY=a|b|c`` choice; ``--trials`` trials of a seeded sampler, TPE by
default). Every key and value is validated before the first trial runs.

One trial (:func:`run_trial`) loads the config with its overrides, tracks the split of a nuScenes
dataroot (:func:`immmot.data.nuscenes.reader.iter_frames`, detections read once per worker process
and kept there), writes the results to a temporary file and scores them with the fast evaluation
(:mod:`immmot.eval.fast`): :func:`track_and_score`, which ``immmot bench accuracy`` uses too.
What a worker receives is the unit of work only (paths and override strings), never arrays, so the
same trial runs in a local process pool, on a Ray instance started in this process, or on an
existing Ray cluster (``--address``), whose nodes then need immmot installed and the same dataroot,
detections and config paths (a shared file system).

Trials run ``workers`` at a time; an Optuna search asks for one batch of ``workers`` trials, runs
them, tells their values, and asks again. The outputs (``sweep.json``, ``sweep.md``, PNG plots and
``best.yaml``, a preset reproducing the best trial) are written into a folder built under a
temporary name and swapped in at the end (:class:`immmot.io.atomic.AtomicFolder`): an error or an
interrupt leaves nothing.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import json
import math
import os
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Iterator, Literal, Mapping, Protocol, Sequence

from immmot.classes import TRACKING_CLASSES
from immmot.errors import ConfigError, ImmmotError, InputError
from immmot.io.atomic import AtomicFolder

MARKER = ".immmot-sweep"
"""The file marking an output folder as made by ``immmot sweep`` (replaced only then, with --force)."""

Direction = Literal["max", "min"]

METRIC_DIRECTIONS: Mapping[str, Direction] = MappingProxyType({
    "amota": "max", "mota": "max", "recall": "max", "mt": "max", "tp": "max",
    "amotp": "min", "ml": "min", "ids": "min", "fp": "min", "fn": "min", "frag": "min",
})
"""Every metric a sweep can optimise (the fields of :class:`immmot.eval.nuscenes.ClassMetrics`) and
whether a better tracker has more of it (``max``) or less (``min``). AMOTP is a distance."""

SAMPLERS = ("tpe", "random")
BACKENDS = ("ray", "pool")
SearchKind = Literal["float", "log", "int", "choice"]


# ----------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class GridAxis:
    """One ``--grid KEY=v1,v2,...``: the key and its values as written (each one a ``--set`` value)."""

    key: str
    values: tuple[str, ...]


@dataclass(frozen=True)
class SearchParam:
    """One ``--search`` key: a float range (``log``: sampled on a log scale), an integer range, or choices."""

    key: str
    kind: SearchKind
    low: float | int | None = None
    high: float | int | None = None
    choices: tuple[str, ...] = ()

    def override(self, value: Any) -> str:
        """The ``--set`` text of one sampled value (floats by ``repr``: read back exactly)."""
        if self.kind in ("float", "log"):
            return f"{self.key}={float(value)!r}"
        if self.kind == "int":
            return f"{self.key}={int(value)}"
        return f"{self.key}={value}"

    def describe(self) -> str:
        if self.kind == "choice":
            return f"{self.key} in {{{', '.join(self.choices)}}}"
        scale = {"float": "float", "log": "float, log scale", "int": "integer"}[self.kind]
        return f"{self.key} in [{self.low}, {self.high}] ({scale})"


@dataclass(frozen=True)
class Metric:
    """The objective: a metric, overall (``cls`` None) or of one class (``amota:car``), and its direction."""

    name: str
    cls: str | None = None

    @property
    def direction(self) -> Direction:
        return METRIC_DIRECTIONS[self.name]

    @property
    def label(self) -> str:
        return self.name if self.cls is None else f"{self.name}:{self.cls}"

    def value(self, overall: Mapping[str, float | None], per_class: Mapping[str, Mapping[str, float | None]]) -> float:
        """The objective's value of one trial's metrics (NaN where the class has no ground truth)."""
        v = overall.get(self.name) if self.cls is None else per_class.get(self.cls, {}).get(self.name)
        return math.nan if v is None else float(v)

    def better_first(self, value: float) -> tuple[int, float]:
        """A sort key putting better values first and NaN last."""
        if math.isnan(value):
            return (1, 0.0)
        return (0, -value if self.direction == "max" else value)


_KEY_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.")


def _split_key(spec: str, option: str) -> tuple[str, str]:
    if "=" not in spec:
        raise InputError(f"{option} {spec!r}: expected KEY=VALUES, e.g. {option} lifecycle.override=dw,count")
    key, rest = (s.strip() for s in spec.split("=", 1))
    if not key or not set(key) <= _KEY_CHARS or key.startswith(".") or key.endswith(".") or ".." in key:
        raise InputError(f"{option} {spec!r}: {key!r} is not a config key (a dotted path such as "
                         "lifecycle.classes.car.dw.active)")
    return key, rest


def _split_values(text: str) -> list[str]:
    """Comma-separated values; commas inside brackets (a YAML list or mapping) do not split."""
    out, depth, cur = [], 0, []
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return out


def _check_unique(keys: Sequence[str], option: str) -> None:
    seen: set[str] = set()
    for k in keys:
        if k in seen:
            raise InputError(f"{option} {k}: the key is given twice")
        seen.add(k)


def parse_grid(specs: Sequence[str]) -> list[GridAxis]:
    """``--grid KEY=v1,v2,...`` specs as axes (InputError naming the key on a malformed spec)."""
    axes = []
    for spec in specs:
        key, rest = _split_key(spec, "--grid")
        values = _split_values(rest)
        if not rest or any(not v for v in values):
            raise InputError(f"--grid {key}: expected comma-separated values, got {rest!r}")
        dup = next((v for i, v in enumerate(values) if v in values[:i]), None)
        if dup is not None:
            raise InputError(f"--grid {key}: the value {dup!r} is given twice")
        axes.append(GridAxis(key, tuple(values)))
    _check_unique([a.key for a in axes], "--grid")
    return axes


def grid_points(axes: Sequence[GridAxis]) -> list[tuple[str, ...]]:
    """The cartesian product of the axes, as ``--set`` texts per point (the first axis varies slowest)."""
    return [tuple(f"{a.key}={v}" for a, v in zip(axes, combo)) for combo in itertools.product(*(a.values for a in axes))]


def _number(text: str, key: str, what: str) -> float | int:
    from immmot.config.yamlio import parse_yaml

    try:
        v = parse_yaml(text)
    except Exception:  # noqa: BLE001 - any YAML error: not a number
        v = None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"--search {key}: {what} {text!r} is not a finite number")
    return v


def parse_search(specs: Sequence[str]) -> list[SearchParam]:
    """``--search`` specs: ``KEY=LO:HI`` (float), ``KEY=LO:HI:log``, ``KEY=LO:HI:int``, ``KEY=a|b|c``."""
    params = []
    for spec in specs:
        key, rest = _split_key(spec, "--search")
        if "|" in rest:
            choices = tuple(c.strip() for c in rest.split("|"))
            if any(not c for c in choices) or len(choices) < 2:
                raise InputError(f"--search {key}: expected two or more choices a|b|c, got {rest!r}")
            dup = next((c for i, c in enumerate(choices) if c in choices[:i]), None)
            if dup is not None:
                raise InputError(f"--search {key}: the choice {dup!r} is given twice")
            params.append(SearchParam(key, "choice", choices=choices))
            continue
        parts = rest.split(":")
        if len(parts) not in (2, 3):
            raise InputError(f"--search {key}: expected LO:HI, LO:HI:int, LO:HI:log or a|b|c, got {rest!r}")
        kind = parts[2].strip() if len(parts) == 3 else "float"
        if kind not in ("int", "log", "float"):
            raise InputError(f"--search {key}: unknown range kind {kind!r} (int, log or float)")
        lo, hi = (_number(p.strip(), key, w) for p, w in zip(parts[:2], ("LO", "HI")))
        if kind == "int":
            if not (isinstance(lo, int) and isinstance(hi, int)):
                raise InputError(f"--search {key}: an integer range needs integer bounds, got {rest!r}")
        else:
            lo, hi = float(lo), float(hi)
        if not lo < hi:
            raise InputError(f"--search {key}: LO must be < HI, got {rest!r}")
        if kind == "log" and lo <= 0:
            raise InputError(f"--search {key}: a log-scale range needs LO > 0, got {rest!r}")
        params.append(SearchParam(key, kind, lo, hi))  # type: ignore[arg-type]
    _check_unique([p.key for p in params], "--search")
    return params


def parse_metric(text: str) -> Metric:
    """``amota`` (overall) or ``amota:car`` (one class)."""
    name, _, cls = text.strip().partition(":")
    name = name.strip().lower()
    if name not in METRIC_DIRECTIONS:
        raise InputError(f"--metric {text!r}: unknown metric {name!r}; one of {', '.join(METRIC_DIRECTIONS)} "
                         "(optionally :CLASS)")
    cls = cls.strip() or None
    if cls is not None and cls not in TRACKING_CLASSES:
        raise InputError(f"--metric {text!r}: unknown class {cls!r}; one of {', '.join(TRACKING_CLASSES)}")
    return Metric(name, cls)


def params_of(overrides: Sequence[str]) -> dict[str, Any]:
    """Key -> value (as the config reads it) of ``--set`` texts."""
    from immmot.config.yamlio import parse_override

    out = {}
    for text in overrides:
        parts, value = parse_override(text)
        out[".".join(parts)] = value
    return out


# ----------------------------------------------------------------------------- validation


def _named(exc: ConfigError, texts: Sequence[str], option: str) -> ConfigError:
    """The error of a config built with ``texts`` as one line naming the option and the key at fault."""
    msg = str(exc)
    for text in texts:
        prefix = f"--set {text}: "
        if msg.startswith(prefix):
            others = [t for t in texts if t != text]
            return ConfigError(f"{option} {text}: {msg[len(prefix):]}" + (f" (with {' '.join(others)})" if others else ""))
    return ConfigError(f"{option} {' '.join(texts)}: {msg}")


def check_overrides(config: Path, fixed: Sequence[str], keys: Sequence[str], candidates: Sequence[Sequence[Sequence[str]]],
                    option: str) -> None:
    """The swept overrides load as configs over ``config`` + ``fixed`` (ConfigError naming the option and key).

    ``candidates``: per value to check, the override sets any one of which must load (a grid point is
    one set; a search value is tried alone and beside the other keys' bounds, since keys may constrain
    each other, as a threshold its hysteresis partner)."""
    from immmot.config.tree import load_tracker_config

    load_tracker_config(config, list(fixed))  # the base itself: errors name the file or the --set
    fixed_keys = set(params_of(fixed))
    for key in keys:
        if key in fixed_keys:
            raise ConfigError(f"{option} {key}: the key is also fixed with --set; sweep it or fix it, not both")
    for sets in candidates:
        first = None
        for texts in sets:
            try:
                load_tracker_config(config, [*fixed, *texts])
                break
            except ConfigError as exc:
                first = first or _named(exc, texts, option)
        else:
            raise first  # type: ignore[misc]


def search_candidates(params: Sequence["SearchParam"]) -> list[list[tuple[str, ...]]]:
    """For :func:`check_overrides`: every bound (or choice) of every key, alone, beside the other keys'
    lower bounds (first choices), and beside their upper bounds (last choices)."""
    def ends(p: SearchParam) -> list[Any]:
        return list(p.choices) if p.kind == "choice" else [p.low, p.high]

    out = []
    for p in params:
        others = [q for q in params if q is not p]
        for v in ends(p):
            mine = p.override(v)
            out.append([(mine,), (mine, *(q.override(ends(q)[0]) for q in others)),
                        (mine, *(q.override(ends(q)[-1]) for q in others))])
    return out


def check_data(data: "SweepData") -> None:
    """The dataroot's split exists and has samples, the detections file exists (before any trial)."""
    from immmot.eval.nuscenes import split_sample_tokens

    if not Path(data.dataroot).is_dir():
        raise InputError(f"{data.dataroot}: dataroot not found (a folder holding {data.version}/)")
    if not Path(data.detections).is_file():
        raise InputError(f"{data.detections}: detections file not found")
    split_sample_tokens(data.dataroot, data.version, data.split)


# ----------------------------------------------------------------------------- one trial


@dataclass(frozen=True)
class SweepData:
    """Where a trial's inputs are: paths every worker (every Ray node) can read."""

    dataroot: str
    detections: str
    version: str = "v1.0-synth"
    split: str = "synth_train"

    def absolute(self) -> "SweepData":
        return dataclasses.replace(self, dataroot=os.path.abspath(self.dataroot),
                                   detections=os.path.abspath(self.detections))


@dataclass(frozen=True)
class Scored:
    """What :func:`track_and_score` measured: every metric overall and per class (NaN where a class has
    no ground truth), and the run's size and times."""

    overall: dict[str, float]
    per_class: dict[str, dict[str, float]]
    frames: int
    fps: float  # frames/s inside the tracker
    track_seconds: float  # tracking, reading the frames included
    eval_seconds: float
    seconds: float  # the whole call: config, detections, tracking, writing, evaluation


_DETECTIONS: dict[tuple[str, int, int], dict] = {}  # the detections file this process read, by (path, mtime, size)


def cached_detections(path: str | os.PathLike) -> dict:
    """The detections of ``path``, read once per process (the last file asked for is kept)."""
    from immmot.data.nuscenes.results import load_detections

    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"{p}: detections file not found") from None
    key = (str(p.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _DETECTIONS:
        _DETECTIONS.clear()
        _DETECTIONS[key] = load_detections(p)[0]
    return _DETECTIONS[key]


def _metrics_dict(m: Any) -> dict[str, float]:
    return {f.name: float(getattr(m, f.name)) for f in dataclasses.fields(m)}


def track_and_score(dataroot: str | os.PathLike, version: str, split: str, detections: str | os.PathLike,
                    config: str | os.PathLike | None, overrides: Sequence[str] = (),
                    out_dir: str | os.PathLike | None = None, *, devkit: bool = False, keep_results: bool = False,
                    meta: Mapping[str, Any] | None = None) -> Scored:
    """Track ``split`` with ``config`` + ``overrides`` and score it (the fast evaluation, or the devkit).

    The results file and the metrics go into ``out_dir`` (``results.json`` is removed after scoring
    unless ``keep_results``; the evaluation's ``metrics_summary.json`` stays); without ``out_dir`` a
    temporary folder is used and removed. Shared by the sweep's trials and ``immmot bench accuracy``."""
    from immmot.config.tree import load_tracker_config
    from immmot.data.nuscenes.reader import iter_frames
    from immmot.data.nuscenes.results import TrackingResults
    from immmot.run import run_tracker
    from immmot.warmup import warm_up

    t0 = time.perf_counter()
    cfg = load_tracker_config(config, list(overrides))
    dets = cached_detections(detections)
    warm_up([cfg], echo=None)  # numba's kernels loaded (or compiled) before the tracking is timed
    sink = TrackingResults(dict(meta) if meta is not None else
                           {"use_lidar": True, "config": str(config), "overrides": list(overrides)})
    stats = run_tracker(iter_frames(dataroot, version, split, dets), cfg, [sink])
    tmp = None
    if out_dir is None:
        tmp = out = Path(tempfile.mkdtemp(prefix="immmot-trial-"))
    else:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
    try:
        res = out / "results.json"
        sink.write(res, overwrite=True)
        if devkit:
            from immmot.eval.nuscenes import evaluate
        else:
            from immmot.eval.fast import evaluate
        summ = evaluate(res, dataroot, version, split, out)
        if not keep_results:
            res.unlink()  # tens of MB per run on a large split
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return Scored(overall=_metrics_dict(summ.overall), per_class={c: _metrics_dict(m) for c, m in summ.per_class.items()},
                  frames=stats.frames, fps=stats.fps_tracking, track_seconds=stats.seconds_total,
                  eval_seconds=summ.seconds, seconds=time.perf_counter() - t0)


@dataclass(frozen=True)
class TrialTask:
    """The unit of work of one trial: paths and override texts, nothing else."""

    number: int
    data: SweepData
    config: str
    fixed: tuple[str, ...]
    overrides: tuple[str, ...]  # the swept keys' values of this trial


def run_trial(task: TrialTask) -> dict:
    """Worker: one trial. Returns ``{"number", "scored"}``, or ``{"number", "error"}`` for an error a
    user can cause (a malformed input file), so that every backend reports it the same way."""
    try:
        d = task.data
        s = track_and_score(d.dataroot, d.version, d.split, d.detections, task.config,
                            [*task.fixed, *task.overrides])
    except ImmmotError as exc:
        return {"number": task.number, "error": str(exc)}
    except OSError as exc:
        if exc.filename is None:
            raise
        return {"number": task.number, "error": f"{exc.filename}: {exc.strerror}"}
    return {"number": task.number, "scored": dataclasses.asdict(s)}


# ----------------------------------------------------------------------------- backends


class Runner(Protocol):
    """Runs trials ``workers`` at a time and hands back each one's result as it finishes."""

    name: str
    workers: int

    def run(self, tasks: Sequence[TrialTask]) -> Iterator[dict]: ...

    def describe(self) -> str: ...

    def close(self, cancel: bool = False) -> None: ...


def _pool_worker_init() -> None:
    """A pool worker leaves Ctrl-C to the parent (which stops the pool) and ends on SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)


class PoolRunner:
    """A local process pool (:class:`concurrent.futures.ProcessPoolExecutor`)."""

    name = "pool"

    def __init__(self, workers: int) -> None:
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        self._pool = ProcessPoolExecutor(max_workers=workers, initializer=_pool_worker_init)
        self._futures: list = []

    def describe(self) -> str:
        return f"local process pool, {self.workers} worker(s)"

    def run(self, tasks: Sequence[TrialTask]) -> Iterator[dict]:
        from concurrent.futures import as_completed

        self._futures = [self._pool.submit(run_trial, t) for t in tasks]
        for f in as_completed(self._futures):
            yield f.result()
        self._futures = []

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for f in self._futures:
                f.cancel()
            for p in list(getattr(self._pool, "_processes", {}).values()):  # the running trials stop now
                p.terminate()
            self._pool.shutdown(wait=True, cancel_futures=True)
        else:
            self._pool.shutdown(wait=True)


def check_address(address: str, timeout: float = 5.0) -> None:
    """``HOST:PORT`` or ``ray://HOST:PORT`` answers on its port (Ray itself retries for minutes)."""
    import socket

    hostport = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        if address == "auto":  # Ray's own: the cluster this machine runs
            return
        raise InputError(f"--address {address!r}: expected HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise InputError(f"--address {address}: no Ray cluster answers there ({exc.strerror or exc})") from None


def ray_available() -> bool:
    return importlib.util.find_spec("ray") is not None


class RayRunner:
    """Trials as Ray tasks (one CPU each): on a Ray instance started here (``address`` None; shut down
    by :meth:`close`), on the one this process is already connected to, or on a cluster at ``address``."""

    name = "ray"

    def __init__(self, workers: int | None, address: str | None = None) -> None:
        import logging

        import ray

        self._ray = ray
        self._started = False
        self.where = "connected"
        if not ray.is_initialized():
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # offline by default; a user's setting wins
            previous = {s: signal.getsignal(s) for s in (signal.SIGTERM,)}  # ray.init replaces SIGTERM's handler
            try:
                if address is None:
                    ray.init(address="local", num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                             log_to_driver=False, logging_level=logging.WARNING)
                    self.where = "local"
                else:
                    check_address(address)
                    ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
                    self.where = address
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise InputError(f"--address {address}: cannot connect to a Ray cluster ({exc})" if address
                                 else f"cannot start a local Ray instance ({exc})") from None
            finally:
                for s, h in previous.items():
                    if h is not None:
                        signal.signal(s, h)
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers or max(cpus, 1)
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_trial)
        self._pending: list = []

    def describe(self) -> str:
        where = {"local": "a local Ray instance", "connected": "the connected Ray instance"}.get(
            self.where, f"the Ray cluster at {self.where}")
        return f"Ray ({where}), {self.workers} worker(s)"

    def run(self, tasks: Sequence[TrialTask]) -> Iterator[dict]:
        ray = self._ray
        self._pending = [self._remote.remote(t) for t in tasks]
        while self._pending:
            done, self._pending = ray.wait(self._pending, num_returns=1)
            for ref in done:
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # a bug in a trial: its own exception, raised here
                    raise exc.as_instanceof_cause() from None

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for ref in self._pending:
                try:
                    self._ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 - a task that finished meanwhile
                    pass
        self._pending = []
        if self._started:
            self._ray.shutdown()


def check_backend(backend: str | None, workers: int | None, address: str | None) -> None:
    """The backend options, before anything is read or started."""
    if backend is not None and backend not in BACKENDS:
        raise InputError(f"--backend {backend!r}: one of {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if address is not None and backend == "pool":
        raise InputError("--address is a Ray cluster's; it does not go with --backend pool")


def make_runner(backend: str | None, workers: int | None, address: str | None,
                warn: Callable[[str], None]) -> Runner:
    """The runner ``--backend`` names (default: Ray when it is installed, else the pool, said in one line)."""
    check_backend(backend, workers, address)
    if backend in (None, "ray") and not ray_available():
        if backend == "ray" or address is not None:
            raise InputError("--backend ray needs Ray: pip install 'immmot[scale]' (or ray)")
        warn("Ray is not installed (pip install 'immmot[scale]'): the trials run in a local process pool")
        backend = "pool"
    if backend == "pool":
        return PoolRunner(workers or os.cpu_count() or 1)
    return RayRunner(workers, address)


# ----------------------------------------------------------------------------- the sweep


@dataclass
class Sweep:
    """What ran and what came out (the content of ``sweep.json``)."""

    definition: dict
    config: str
    fixed: list[str]
    data: SweepData
    metric: Metric
    keys: list[str]
    trials: list[dict] = field(default_factory=list)
    backend: dict = field(default_factory=dict)
    seconds: float = 0.0
    date: str = ""

    def ranked(self) -> list[dict]:
        """Trials best first (NaN last; ties by trial number)."""
        return sorted(self.trials, key=lambda t: (self.metric.better_first(_nan(t.get("value"))), t["number"]))

    def best(self) -> dict | None:
        r = [t for t in self.ranked() if not math.isnan(_nan(t.get("value")))]
        return r[0] if r else None

    def to_json(self) -> dict:
        from immmot.eval.nuscenes import strict_json

        best = self.best()
        return strict_json({
            "command": "immmot sweep", "date": self.date, "definition": self.definition,
            "config": self.config, "fixed": self.fixed, "data": dataclasses.asdict(self.data),
            "metric": {"name": self.metric.name, "class": self.metric.cls, "label": self.metric.label,
                       "direction": self.metric.direction},
            "backend": self.backend, "keys": self.keys, "seconds": self.seconds, "trials": self.trials,
            "best": None if best is None else {"number": best["number"], "value": best["value"],
                                               "overrides": best["overrides"]},
        })


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


def _trial_record(task: TrialTask, result: dict, metric: Metric) -> dict:
    s = result["scored"]
    return {"number": task.number, "overrides": list(task.overrides), "params": params_of(task.overrides),
            "value": metric.value(s["overall"], s["per_class"]), "overall": s["overall"], "per_class": s["per_class"],
            "frames": s["frames"], "fps": s["fps"], "seconds": s["seconds"], "eval_seconds": s["eval_seconds"]}


def _fmt_value(v: float | None, name: str) -> str:
    v = _nan(v)
    if math.isnan(v):
        return "-"
    return f"{v:.4f}" if name in ("amota", "amotp", "mota", "recall") else f"{v:.0f}"


def _progress(rec: dict, done: int, total: int, metric: Metric) -> str:
    ov = " ".join(rec["overrides"]) or "(no overrides)"
    return (f"trial {rec['number']} [{done}/{total}]: {ov}  {metric.label} {_fmt_value(rec['value'], metric.name)}  "
            f"({rec['seconds']:.1f} s, {rec['fps']:.0f} frames/s)")


def _run_tasks(runner: Runner, tasks: list[TrialTask], sweep: Sweep, total: int, echo: Callable[[str], None]) -> None:
    by_number = {t.number: t for t in tasks}
    for result in runner.run(tasks):
        task = by_number[result["number"]]
        if "error" in result:
            ov = " ".join(task.overrides) or "no overrides"
            raise InputError(f"trial {task.number} ({ov}): {result['error']}")
        rec = _trial_record(task, result, sweep.metric)
        sweep.trials.append(rec)
        echo(_progress(rec, len(sweep.trials), total, sweep.metric))


def _run_grid(runner: Runner, points: list[tuple[str, ...]], sweep: Sweep, base: TrialTask,
              echo: Callable[[str], None]) -> None:
    tasks = [dataclasses.replace(base, number=i, overrides=p) for i, p in enumerate(points)]
    _run_tasks(runner, tasks, sweep, len(tasks), echo)
    sweep.trials.sort(key=lambda r: r["number"])


def _optuna() -> Any:
    try:
        import optuna
    except ImportError:
        raise InputError("--search needs Optuna: pip install 'immmot[scale]' (or optuna)") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def _distribution(optuna: Any, p: SearchParam) -> Any:
    d = optuna.distributions
    if p.kind == "choice":
        return d.CategoricalDistribution(list(p.choices))
    if p.kind == "int":
        return d.IntDistribution(int(p.low), int(p.high))  # type: ignore[arg-type]
    return d.FloatDistribution(float(p.low), float(p.high), log=p.kind == "log")  # type: ignore[arg-type]


def _run_search(runner: Runner, params: list[SearchParam], n_trials: int, seed: int, sampler: str, sweep: Sweep,
                base: TrialTask, config: Path, echo: Callable[[str], None]) -> None:
    """Ask/tell in batches of ``runner.workers`` trials; a sampled combination the config rejects (two
    keys in conflict) is told as failed, recorded with its reason and not run."""
    optuna = _optuna()
    from immmot.config.tree import load_tracker_config

    samplers = {"tpe": lambda: optuna.samplers.TPESampler(seed=seed),
                "random": lambda: optuna.samplers.RandomSampler(seed=seed)}
    study = optuna.create_study(direction="maximize" if sweep.metric.direction == "max" else "minimize",
                                sampler=samplers[sampler]())
    dists = {p.key: _distribution(optuna, p) for p in params}
    by_key = {p.key: p for p in params}
    asked = 0
    while asked < n_trials:
        batch = [study.ask(dists) for _ in range(min(runner.workers, n_trials - asked))]
        asked += len(batch)
        tasks, trials = [], {}
        for t in batch:
            overrides = tuple(by_key[k].override(t.params[k]) for k in dists)
            try:
                load_tracker_config(config, [*base.fixed, *overrides])
            except ConfigError as exc:
                study.tell(t, state=optuna.trial.TrialState.FAIL)
                sweep.trials.append({"number": t.number, "overrides": list(overrides), "params": params_of(overrides),
                                     "value": None, "error": str(exc)})
                echo(f"trial {t.number}: {' '.join(overrides)}  skipped: {exc}")
                continue
            tasks.append(dataclasses.replace(base, number=t.number, overrides=overrides))
            trials[t.number] = t
        n_before = len(sweep.trials)
        _run_tasks(runner, tasks, sweep, n_trials, echo)
        for rec in sweep.trials[n_before:]:
            v = _nan(rec["value"])
            if math.isnan(v):  # the objective's class has no ground truth in this split
                study.tell(trials[rec["number"]], state=optuna.trial.TrialState.FAIL)
            else:
                study.tell(trials[rec["number"]], v)
    sweep.trials.sort(key=lambda r: r["number"])


def run_sweep(out: str | os.PathLike, data: SweepData, *, config: str | os.PathLike, fixed: Sequence[str] = (),
              grid: Sequence[str] = (), search: Sequence[str] = (), trials: int | None = None, seed: int = 0,
              sampler: str = "tpe", metric: str = "amota", backend: str | None = None, address: str | None = None,
              workers: int | None = None, force: bool = False, echo: Callable[[str], None] = print,
              warn: Callable[[str], None] | None = None) -> Sweep:
    """Validate the sweep, run its trials, write ``out`` (sweep.json, sweep.md, plots, best.yaml)."""
    warn = warn or echo
    config = Path(os.path.abspath(config))
    fixed = list(fixed)
    if bool(grid) == bool(search):
        raise InputError("give either --grid KEY=v1,v2 ... or --search KEY=LO:HI ... (one of the two)")
    obj = parse_metric(metric)
    check_backend(backend, workers, address)
    if sampler not in SAMPLERS:
        raise InputError(f"--sampler {sampler!r}: one of {', '.join(SAMPLERS)}")
    if grid:
        if trials is not None:
            raise InputError("--trials is the number of --search trials; a --grid runs every point of the product")
        axes = parse_grid(grid)
        points = grid_points(axes)
        keys = [a.key for a in axes]
        check_overrides(config, fixed, keys, [[p] for p in points], "--grid")
        definition: dict = {"kind": "grid", "grid": {a.key: list(a.values) for a in axes}, "trials": len(points)}
    else:
        n_trials = 20 if trials is None else trials
        if n_trials < 1:
            raise InputError(f"--trials must be >= 1, got {n_trials}")
        params = parse_search(search)
        _optuna()  # installed? (one error line before anything runs)
        keys = [p.key for p in params]
        check_overrides(config, fixed, keys, search_candidates(params), "--search")
        definition = {"kind": "search", "sampler": sampler, "seed": seed, "trials": n_trials,
                      "search": {p.key: {"kind": p.kind, "low": p.low, "high": p.high, "choices": list(p.choices)}
                                 for p in params}}
    data = data.absolute()
    check_data(data)
    sweep = Sweep(definition=definition, config=str(config), fixed=fixed, data=data, metric=obj, keys=keys)
    t0 = time.perf_counter()
    out = Path(out)
    with AtomicFolder(out, overwrite=force, marker=MARKER, what="sweep outputs", maker="`immmot sweep`",
                      marker_text="made by immmot sweep; replaced by the next run with --force\n") as folder:
        runner = make_runner(backend, workers, address, warn)
        sweep.backend = {"name": runner.name, "address": address, "workers": runner.workers}
        total = definition["trials"]
        echo(f"sweep: {total} trial(s) of {', '.join(keys)}, {obj.label} {'maximised' if obj.direction == 'max' else 'minimised'}, "
             f"split {data.split} of {data.dataroot}; {runner.describe()}")
        base = TrialTask(0, data, str(config), tuple(fixed), ())
        finished = False
        try:
            if grid:
                _run_grid(runner, points, sweep, base, echo)
            else:
                _run_search(runner, params, n_trials, seed, sampler, sweep, base, config, echo)
            finished = True
        finally:
            runner.close(cancel=not finished)
        sweep.seconds = time.perf_counter() - t0
        sweep.date = datetime.now(timezone.utc).isoformat(timespec="seconds")
        write_outputs(sweep, folder.tmp, out, warn)
        folder.commit()
    echo(render_table(sweep))
    best = sweep.best()
    if best is not None:
        echo(f"best: trial {best['number']} ({' '.join(best['overrides'])}), {obj.label} "
             f"{_fmt_value(best['value'], obj.name)}; preset {out / 'best.yaml'}")
    echo(f"wrote {out}/sweep.json, sweep.md, plots and best.yaml in {sweep.seconds:.0f} s")
    return sweep


# ----------------------------------------------------------------------------- outputs


def render_table(sweep: Sweep) -> str:
    """One row per trial, best first: rank, trial, the swept keys' values, the metric overall and per class."""
    m = sweep.metric
    head = ["rank", "trial", *sweep.keys, f"{m.name} (overall)", *TRACKING_CLASSES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rank, t in enumerate(sweep.ranked(), 1):
        texts = dict(o.split("=", 1) for o in t["overrides"])
        params = params_of(t["overrides"])
        cells = [str(rank), str(t["number"]), *(_shown(texts.get(k, ""), params.get(k)) for k in sweep.keys)]
        if "error" in t:
            cells += ["skipped"] + [""] * len(TRACKING_CLASSES)
        else:
            cells += [_fmt_value(t["overall"].get(m.name), m.name)]
            cells += [_fmt_value(t["per_class"].get(c, {}).get(m.name), m.name) for c in TRACKING_CLASSES]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _shown(text: str, value: Any) -> str:
    """A swept value in the table: as written, a long float (a search's sample) to 6 digits."""
    return f"{value:.6g}" if isinstance(value, float) and len(text) > 8 else text


def _fmt_param(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if v is None:
        return "null"
    return str(v).lower() if isinstance(v, bool) else str(v)


def render_markdown(sweep: Sweep) -> str:
    d, m = sweep.data, sweep.metric
    lines = [f"# immmot sweep: {m.label} ({'maximised' if m.direction == 'max' else 'minimised'}), "
             f"{len(sweep.trials)} trials", "",
             f"Data: dataroot `{d.dataroot}`, version {d.version}, split {d.split}, detections `{d.detections}`.",
             f"Config: `{sweep.config}`" + (f" with {' '.join('`--set ' + s + '`' for s in sweep.fixed)}" if sweep.fixed
                                            else "") + "."]
    df = sweep.definition
    if df["kind"] == "grid":
        lines.append("Grid: " + "; ".join(f"`{k}` = {', '.join(v)}" for k, v in df["grid"].items()) + ".")
    else:
        lines.append(f"Search: {df['trials']} trials, sampler {df['sampler']} (seed {df['seed']}); "
                     + "; ".join(f"`{k}`: " + (("|".join(s["choices"])) if s["kind"] == "choice"
                                                 else f"{s['low']} to {s['high']} ({s['kind']})")
                                 for k, s in df["search"].items()) + ".")
    b = sweep.backend
    lines.append(f"Backend: {b.get('name')}" + (f" at {b['address']}" if b.get("address") else "")
                 + f", {b.get('workers')} worker(s); {sweep.seconds:.0f} s in all; {sweep.date}.")
    best = sweep.best()
    if best is not None:
        lines.append(f"Best: trial {best['number']} (`{' '.join(best['overrides'])}`), {m.label} "
                     f"{_fmt_value(best['value'], m.name)}; its preset: `best.yaml`.")
    lines += ["", render_table(sweep), ""]
    return "\n".join(lines)


def _derive_from(config: Path, out: Path) -> str:
    """How ``best.yaml`` in ``out`` names its base: a shipped preset by name, else a path relative to ``out``."""
    from immmot.config.presets import presets_dir

    shipped = presets_dir().resolve()
    c = config.resolve()
    if c.is_relative_to(shipped):
        return c.relative_to(shipped).as_posix()
    try:
        return Path(os.path.relpath(c, out.resolve())).as_posix()
    except ValueError:  # another drive
        return c.as_posix()


def best_preset(sweep: Sweep, best: dict, tmp: Path, out: Path) -> tuple[str, bool]:
    """The text of ``best.yaml`` and whether it derives from the base (else it is the full config).

    It is checked here, in the folder being built (a sibling of ``out``, so a relative ``from`` path
    resolves the same), to load to exactly the best trial's config."""
    import yaml

    from immmot.config.tree import load_tracker_config
    from immmot.config.yamlio import apply_overrides, to_mapping

    overrides = [*sweep.fixed, *best["overrides"]]
    want = load_tracker_config(sweep.config, overrides)
    d, m = sweep.data, sweep.metric
    header = [f"# immmot sweep: the best trial, number {best['number']}: {m.label} = {best['value']!r} "
              f"({'maximised' if m.direction == 'max' else 'minimised'})",
              f"# data: dataroot {d.dataroot}, version {d.version}, split {d.split}",
              f"# base: {sweep.config}; overrides: {' '.join(overrides) or 'none'}",
              f"# written {sweep.date} (UTC); track with: immmot track --config best.yaml ...", ""]
    body = {"derive": {"from": _derive_from(Path(sweep.config), out)}, **apply_overrides({}, overrides)}
    text = "\n".join(header) + yaml.safe_dump(body, sort_keys=False, default_flow_style=None)
    path = tmp / "best.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        if load_tracker_config(path) == want:
            return text, True
    except ConfigError:
        pass
    full = "\n".join(header[:-1] + ["# the full config (the base preset did not reproduce the trial as a derive)", ""])
    text = full + yaml.safe_dump(to_mapping(want), sort_keys=False, default_flow_style=None)
    return text, False


def write_outputs(sweep: Sweep, tmp: Path, out: Path, warn: Callable[[str], None]) -> None:
    """sweep.json, sweep.md, the plots and best.yaml into the folder being built."""
    (tmp / "sweep.json").write_text(json.dumps(sweep.to_json(), indent=1, allow_nan=False), encoding="utf-8")
    (tmp / "sweep.md").write_text(render_markdown(sweep), encoding="utf-8")
    _plots(sweep, tmp)
    best = sweep.best()
    if best is not None:
        text, derived = best_preset(sweep, best, tmp, out)
        (tmp / "best.yaml").write_text(text, encoding="utf-8")
        if not derived:
            warn(f"warning: {out / 'best.yaml'} is the full config (deriving from {sweep.config} did not reproduce "
                 "the best trial)")
    else:
        warn("warning: no trial has a value of the metric (its class has no ground truth?): no best.yaml")


def plot_name(metric: Metric, key: str) -> str:
    return f"{metric.name}_vs_{key}.png"


def _plots(sweep: Sweep, out: Path) -> None:
    """One PNG per swept key: the metric of every trial against the key's value, overall (left; the best
    trial in red) and per class (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = sweep.metric
    done = [t for t in sweep.trials if "error" not in t]
    best = sweep.best()
    for key in sweep.keys:
        xs_raw = [params_of(t["overrides"]).get(key) for t in done]
        ticks = None
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs_raw):
            xs = [float(v) for v in xs_raw]
        else:
            ticks = sorted({_fmt_param(v) for v in xs_raw})
            xs = [float(ticks.index(_fmt_param(v))) for v in xs_raw]
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
        ax0.scatter(xs, [_nan(t["overall"].get(m.name)) for t in done], s=36, color="black", label="trials")
        if best is not None and best in done:
            i = done.index(best)
            ax0.scatter([xs[i]], [_nan(best["overall"].get(m.name))], s=90, facecolor="none", edgecolor="red",
                        linewidth=2, label=f"best by {m.label} (trial {best['number']})")
        ax0.set_title(f"{m.name.upper()} overall", fontsize=10)
        ax0.legend(fontsize=8)
        for c in TRACKING_CLASSES:
            ys = [_nan(t["per_class"].get(c, {}).get(m.name)) for t in done]
            if not all(math.isnan(y) for y in ys):
                ax1.scatter(xs, ys, s=40 if c == m.cls else 18, alpha=0.95 if c == m.cls else 0.6, label=c)
        ax1.set_title(f"{m.name.upper()} per class", fontsize=10)
        ax1.legend(fontsize=7, ncol=2, loc="best")
        for ax in (ax0, ax1):
            ax.set_xlabel(key)
            ax.set_ylabel(m.name.upper())
            ax.grid(alpha=0.3)
            if ticks is not None:
                ax.set_xticks(range(len(ticks)), ticks)
                ax.set_xlim(-0.5, len(ticks) - 0.5)
        fig.suptitle(f"{m.name.upper()} against {key}: {len(done)} trials of the sweep", fontsize=11)
        fig.tight_layout()
        fig.savefig(out / plot_name(m, key), dpi=110)
        plt.close(fig)


__all__ = ["BACKENDS", "GridAxis", "MARKER", "METRIC_DIRECTIONS", "Metric", "PoolRunner", "RayRunner", "SAMPLERS",
           "Scored", "SearchParam", "Sweep", "SweepData", "TrialTask", "best_preset", "cached_detections",
           "check_address", "check_backend", "check_data", "check_overrides", "grid_points", "make_runner", "params_of", "parse_grid", "parse_metric",
           "parse_search", "ray_available", "render_markdown", "render_table", "run_sweep", "run_trial",
           "track_and_score"]

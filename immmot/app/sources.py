"""The sources of :mod:`immmot.app.pipeline`: what nuScenes, KITTI and Argoverse 2 each contribute.

Each source reads its inputs through its reader (:mod:`immmot.data`), validates them before
anything is tracked, and names its frames, its results writer, its frame rate and its
evaluation. Nothing here tracks, records or moves files: the pipeline does that, once.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Collection, Iterable, Iterator

from immmot.app.pipeline import Evaluation
from immmot.config.combine import combine_class_configs
from immmot.config.presets import TRACKER_PRESET, preset
from immmot.config.tree import TrackerConfig, load_tracker_config
from immmot.data.nuscenes.results import TrackingResults
from immmot.errors import InputError
from immmot.eval.nuscenes import METRICS_FILES
from immmot.frames import Frame

NUSCENES_META = {"use_lidar": True, "use_camera": False, "use_radar": False, "use_map": False, "use_external": False}
"""The submission flags of a LiDAR-only tracker (the nuScenes results format's ``meta``)."""
TRACKER_NAME = "immmot IMM-MOT"


# ----------------------------------------------------------------------------- nuScenes


class NuScenesSource:
    """A nuScenes dataroot (``version``, ``split``) and a detection-results JSON keyed by sample token."""

    name = None  # recordings are named after their file
    metrics = METRICS_FILES

    def __init__(self, dataroot: str | Path, version: str, split: str, detections: str | Path, *,
                 config_label: str, sweeps: int = 0) -> None:
        from immmot.data.nuscenes.reader import load_tables
        from immmot.data.nuscenes.results import load_detections
        from immmot.eval.nuscenes import split_sample_tokens
        from viewer._common import KEY_FRAME_HZ

        self.dataroot, self.version, self.split, self.sweeps = Path(dataroot), version, split, sweeps
        self.detections_path = Path(detections)
        self.frame_rate = KEY_FRAME_HZ
        self.config_label = config_label
        all_tokens = {r["token"] for r in load_tables(dataroot, version, ("sample",))["sample"]}
        self.dets, self.load_stats = load_detections(detections, valid_tokens=all_tokens)
        tokens = split_sample_tokens(dataroot, version, split)
        self.n_frames = len(tokens)
        self._missing = [t for t in tokens if t not in self.dets]

    def describe(self) -> list[str]:
        if not self._missing:
            return []
        return [f"warning: {self.detections_path}: {len(self._missing)} of {self.n_frames} samples of split "
                f"{self.split} have no detections (first: {self._missing[0]}); they are tracked as empty frames"]

    @functools.cached_property
    def _split(self):
        from immmot.data.nuscenes.reader import SplitFrames

        return SplitFrames(self.dataroot, self.version, self.split)

    def scene_sizes(self) -> list[tuple[str, int]]:
        return self._split.scene_sizes()

    def frames(self, load_points: bool, only: Collection[int] | None = None) -> Iterator[Frame]:
        from immmot.io.prefetch import prefetch

        # point clouds are read a few frames ahead on a thread (I/O and numpy release the GIL)
        return prefetch(self._split.frames(self.dets, load_points=load_points, sweeps=self.sweeps, only=only),
                        depth=4 if load_points else 0)

    def results_writer(self) -> TrackingResults:
        return TrackingResults({**NUSCENES_META, "tracker": TRACKER_NAME, "config": self.config_label})

    def metric_names(self) -> tuple[str, ...]:
        return self.metrics

    def evaluate(self, writer, results: Path, work: Path) -> Evaluation:
        from immmot.eval.nuscenes import evaluate, format_summary

        summary = evaluate(results, self.dataroot, self.version, self.split, work)
        return Evaluation({n: work / n for n in self.metrics}, [format_summary(summary)],
                          {"amota": summary.overall.amota, "summary": summary})

    def describe_results(self, writer: TrackingResults, out: Path) -> str:
        return f"wrote {out}"


# ----------------------------------------------------------------------------- KITTI


def kitti_config(classes: Iterable[str], config: Path | None = None, overrides: list[str] | None = None
                 ) -> TrackerConfig:
    """One TrackerConfig for a run over several KITTI classes: ``config`` for all, else each class's
    preset ``kitti_<class>.yaml`` (:func:`immmot.config.combine.combine_class_configs`)."""
    from immmot.data.kitti.reader import TRACKING_CLASS_OF

    paths = {c: Path(config) if config is not None else preset(f"kitti_{c.lower()}.yaml") for c in classes}
    return combine_class_configs({TRACKING_CLASS_OF[c]: (load_tracker_config(p, overrides), p)
                                  for c, p in paths.items()})


class KittiSource:
    """KITTI tracking: PointRCNN detection files, calibration and (for evaluation) labels; 10 Hz."""

    name = "kitti"

    def __init__(self, root: str | Path, *, calib: str | Path | None, labels: str | Path | None = None,
                 split: str = "val", seqs: list[str] | None = None, classes: list[str] | None = None,
                 evaluate: bool = False, image_size: tuple[int, int] | None = None) -> None:
        from immmot.data.kitti.calib import KITTI_IMAGE_SIZE
        from immmot.data.kitti.reader import FRAME_RATE, find_layout, load_sequence

        if calib is None:
            raise InputError("--kitti-calib is required: the result's image boxes are projections through P2")
        if evaluate and labels is None:
            raise InputError("--eval needs --kitti-labels (the folder of label_02/<seq>.txt files)")
        if not Path(calib).is_dir():
            raise InputError(f"{calib}: calibration folder not found")
        if labels is not None and not Path(labels).is_dir():
            raise InputError(f"{labels}: label folder not found")
        t0 = time.perf_counter()
        self.frame_rate = FRAME_RATE
        self.image_size = image_size or KITTI_IMAGE_SIZE
        self.layout = find_layout(root, split, seqs, classes)
        self.sequences = [load_sequence(self.layout, s, Path(calib), Path(labels) if labels is not None else None)
                          for s in self.layout.seqs]
        self.load_seconds = time.perf_counter() - t0
        self.n_frames = sum(s.n_frames for s in self.sequences)
        self.n_detections = sum(sum(s.n_detections.values()) for s in self.sequences)

    def describe(self) -> list[str]:
        return [f"loaded {self.n_detections} detections over {self.n_frames} frames of {len(self.sequences)} "
                f"sequences in {self.load_seconds:.2f} s"]

    def scene_sizes(self) -> list[tuple[str, int]]:
        return [(s.name, s.n_frames) for s in self.sequences]

    def frames(self, load_points: bool, only: Collection[int] | None = None) -> Iterator[Frame]:
        seqs = self.sequences if only is None else [self.sequences[i] for i in sorted(only)]
        return (fr for s in seqs for fr in s.frames())

    def results_writer(self):
        from immmot.data.kitti.results import KittiResults

        return KittiResults({s.name: s.P2 for s in self.sequences}, self.image_size)

    def metric_names(self) -> tuple[str, ...]:
        from immmot.eval.kitti import METRICS_FILE

        return (METRICS_FILE,)

    def evaluate(self, writer, results: Path, work: Path) -> Evaluation:
        """Both KITTI metric families (:mod:`immmot.eval.kitti`, the same code as ``immmot eval --kitti``) on
        the written results against the labels; ``kitti_metrics.json`` goes into the results folder."""
        from immmot.data.kitti.txt import read_kitti_tracking
        from immmot.eval.kitti import EVAL_CLASSES, METRICS_FILE, evaluate, metrics_text

        written = {s.name: read_kitti_tracking(results / f"{s.name}.txt", results=True, what="results")
                   for s in self.sequences}
        ev = evaluate(written, {s.name: s.labels for s in self.sequences},
                      classes=[c for c in EVAL_CLASSES if c in self.layout.classes],
                      n_frames={s.name: s.n_frames for s in self.sequences})
        path = work / METRICS_FILE
        path.write_text(metrics_text(ev), encoding="utf-8")
        figures = {c: {"sAMOTA": ev.headline(c).samota, "AMOTA": ev.headline(c).amota, "MOTA": ev.headline(c).best.mota,
                       "HOTA": ev.hota[c]["HOTA"]} for c in ev.classes}
        return Evaluation({METRICS_FILE: path}, ev.tables(), {"metrics": ev.as_json(), "figures": figures},
                          into_results=True)

    def describe_results(self, writer, out: Path) -> str:
        return (f"wrote {out}/ ({len(self.layout.seqs)} sequences: {writer.written} boxes of "
                f"{', '.join(self.layout.classes)}; {writer.hidden} reported boxes outside the image left out)")


# ----------------------------------------------------------------------------- Argoverse 2


class Av2Source:
    """One Argoverse 2 sensor log; detections from a file keyed by timestamp or simulated from its ground truth."""

    metrics = METRICS_FILES

    def __init__(self, log_dir: str | os.PathLike, *, detections: str | os.PathLike | None = None,
                 simulate: bool = False, seed: int = 0, config_label: str) -> None:
        from immmot.data.av2.log import FRAME_RATE, read_log

        if (detections is None) == (not simulate):
            raise InputError("--av2-log needs exactly one of --detections FILE or --simulate-detections"
                             + (" (got both)" if simulate else ""))
        self.frame_rate = FRAME_RATE
        self.av2 = read_log(log_dir)
        self.name = self.av2.log_id
        self.n_frames = len(self.av2)
        self.config_label = config_label
        self._lines = [self.av2.summary()]
        if simulate:
            from immmot.synth.log_detections import simulate_detections

            t1 = time.perf_counter()
            self.dets = simulate_detections(self.av2, seed)
            self._lines.append(f"simulated {sum(len(d) for d in self.dets.values())} detections on "
                               f"{len(self.dets)} frames (seed {seed}) in {time.perf_counter() - t1:.2f} s")
            self.detections_label = f"simulated (seed {seed})"
        else:
            from immmot.data.av2.detections import load_log_detections

            self.dets, stats, missing = load_log_detections(detections, self.av2)
            self._lines.append(stats.summary())
            if missing:
                self._lines.append(f"warning: {detections}: {missing} of {len(self.av2)} annotated frames have no "
                                   "detections; they are tracked as empty frames")
            self.detections_label = str(detections)

    def describe(self) -> list[str]:
        return list(self._lines)

    def scene_sizes(self) -> list[tuple[str, int]]:
        return [(self.av2.log_id, len(self.av2))]

    def frames(self, load_points: bool, only: Collection[int] | None = None) -> Iterator[Frame]:
        from immmot.data.av2.log import iter_frames

        if only is not None and 0 not in only:
            return iter(())
        return iter_frames(self.av2, self.dets, load_points=load_points)

    def results_writer(self) -> TrackingResults:
        return TrackingResults({**NUSCENES_META, "tracker": TRACKER_NAME, "config": self.config_label,
                                "source": f"av2 log {self.av2.log_id}", "keys": "timestamp_ns", "frame": "city",
                                "detections": self.detections_label})

    def metric_names(self) -> tuple[str, ...]:
        return self.metrics

    def evaluate(self, writer, results: Path, work: Path) -> Evaluation:
        from immmot.eval.av2 import evaluate_log
        from immmot.eval.nuscenes import format_summary

        summary, notes = evaluate_log(self.av2, writer.results, work)
        tid = "-" if notes["tid_s"] is None else f"{notes['tid_s']:.2f} s"
        lgd = "-" if notes["lgd_s"] is None else f"{notes['lgd_s']:.2f} s"
        text = [format_summary(summary),
                f"evaluated with the nuScenes devkit on the log converted to a one-scene nuScenes dataroot "
                f"({len(self.av2)} samples at {1 / notes['frame_period_s']:.1f} Hz; class ranges 40/50 m and "
                f"num_lidar_pts > 0 (= AV2 num_interior_pts) filters apply) in "
                f"{notes['conversion_seconds'] + notes['devkit_seconds']:.1f} s; TID {tid}, LGD {lgd} "
                f"(the devkit's values rescaled from its 0.5 s frame period)"]
        figures = {"amota": summary.overall.amota, "mota": summary.overall.mota, "ids": summary.overall.ids,
                   "recall": summary.overall.recall, "tid_s": notes["tid_s"], "lgd_s": notes["lgd_s"]}
        return Evaluation({n: work / n for n in self.metrics}, text, figures)

    def describe_results(self, writer: TrackingResults, out: Path) -> str:
        return f"wrote {out} (keyed by timestamp_ns, city frame)"


# ----------------------------------------------------------------------------- from the command line


@dataclass(frozen=True)
class SourceOptions:
    """The source options of ``immmot track`` and ``immmot fit``: exactly one of ``dataroot``,
    ``av2_log``, ``kitti_detections``, and what goes with it."""

    dataroot: Path | None = None
    detections: Path | None = None
    version: str = "v1.0-synth"
    split: str = "synth_val"
    config: Path | None = None
    overrides: tuple[str, ...] = ()
    sweeps: int = 0
    av2_log: Path | None = None
    simulate_detections: bool = False
    seed: int = 0
    kitti_detections: Path | None = None
    kitti_calib: Path | None = None
    kitti_labels: Path | None = None
    kitti_classes: tuple[str, ...] | None = None
    seqs: tuple[str, ...] | None = None

    def check(self) -> None:
        """Exactly one source (one error line otherwise), before anything is read."""
        given = [n for n, v in (("--dataroot", self.dataroot), ("--av2-log", self.av2_log),
                                ("--kitti-detections", self.kitti_detections)) if v is not None]
        if len(given) != 1:
            raise InputError("give exactly one source: --dataroot, --av2-log or --kitti-detections"
                             + (f" (got {', '.join(given)})" if given else ""))

    @property
    def is_kitti(self) -> bool:
        return self.kitti_detections is not None


def open_source(o: SourceOptions, *, evaluate: bool = False, labels_required: bool = False
                ) -> tuple[NuScenesSource | KittiSource | Av2Source, TrackerConfig, Path | None]:
    """The source, its tracker config (the preset for its kind unless ``config``, then the overrides) and the
    config file it came from (None for KITTI's per-class presets combined). ``labels_required``: a KITTI
    source must have its labels (a fit learns from them)."""
    o.check()
    overrides = list(o.overrides)
    if o.av2_log is not None:
        config = o.config or preset("av2.yaml")
        cfg = load_tracker_config(config, overrides)
        return (Av2Source(o.av2_log, detections=o.detections, simulate=o.simulate_detections, seed=o.seed,
                          config_label=str(config)), cfg, config)
    if o.kitti_detections is not None:
        if labels_required and o.kitti_labels is None:
            raise InputError("--kitti-labels is required: the ground truth is what the fit learns from")
        source = KittiSource(o.kitti_detections, calib=o.kitti_calib, labels=o.kitti_labels, split=o.split,
                             seqs=list(o.seqs) if o.seqs else None,
                             classes=list(o.kitti_classes) if o.kitti_classes else None, evaluate=evaluate)
        cfg = kitti_config(source.layout.classes, o.config, overrides)
        one = o.config or (preset(f"kitti_{source.layout.classes[0].lower()}.yaml")
                           if len(source.layout.classes) == 1 else None)
        return source, cfg, one
    if o.detections is None:
        raise InputError("--detections is required with --dataroot")
    config = o.config or preset(TRACKER_PRESET)
    cfg = load_tracker_config(config, overrides)
    return (NuScenesSource(o.dataroot, o.version, o.split, o.detections, config_label=str(config), sweeps=o.sweeps),
            cfg, config)

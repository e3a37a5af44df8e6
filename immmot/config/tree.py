"""The tracker's configuration: one frozen dataclass tree, loaded from configs/*.yaml.

Layout (every section optional; what is left out keeps the defaults: the paper's and its official code's)::

    preprocess:   DBSE, score filter, NMS            (immmot.stages.preprocess.PreprocessConfig)
    motion:
      mode:        imm | single                      single = one model per class (the Poly-MOT baseline)
      force_model: null | CV | CA | CTRV | CTRA      every class tracked with this one model
      classes:     {car: {imm: {...}, single_model: CTRA, noise: {...}, measurement: {...},
                          models: {CV: {noise: {...}, measurement: {...}}, ...}}, ...}
    association:  per-class metrics and thresholds   (immmot.stages.association.AssociationConfig)
    lifecycle:
      override:    null | dw | count | confidence    one lifecycle kind for every class
      classes:     {car: {kind: dw, dw: {...}, count: {...}, ...}, ...}
    output:       post_nms, post_nms_iou
    stream:       max_gap_s                          the longest gap between two frames of a scene

Per-class sections are laid over that class's own defaults, so ``--set
lifecycle.classes.car.dw.active=0.5`` changes one number and nothing else. The defaults are the
tables of :mod:`immmot.config.defaults` (per class) and the dataclasses' field defaults.

A preset may start from another one, carried to its frame rate::

    derive: {from: imm_mot_nuscenes.yaml, frame_rate: [2.0, 10.0]}

``from`` is a path relative to the file or a shipped preset's name; the base is loaded, rescaled
(:func:`immmot.config.rescale.rescale_frame_rate`), and the file's other sections are laid over it
as its deviations; ``--set`` overrides apply last.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal, Mapping, Optional

from immmot.stages.association import AssociationConfig
from immmot.classes import TRACKING_CLASSES
from immmot.config import defaults as _defaults
from immmot.config.presets import preset
from immmot.config.rescale import rescale_frame_rate
from immmot.config.yamlio import bad, build_overridden, check_range, from_mapping, read_yaml, to_mapping
from immmot.errors import ConfigError
from immmot.filter.imm import IMMConfig, default_imm_config
from immmot.stages.lifecycle import LifecycleConfig, default_lifecycle_config
from immmot.filter.motion import MeasurementNoise, MotionNoise, default_measurement_noise, default_motion_noise
from immmot.stages.preprocess import PreprocessConfig
from immmot.state import MODEL_NAMES

ModelName = Literal["CV", "CA", "CTRV", "CTRA"]


SHARED_NOISE_KEYS: frozenset[str] = frozenset({"q_size", "std_w", "std_l", "std_h", "velocity"})
"""Noise keys one class's models cannot differ in: the box size is one filter per track, shared by every
model (:mod:`immmot.filter.compact`), and whether the detector measures velocity is the class's."""


@dataclass(frozen=True, kw_only=True)
class ModelNoise:
    """One motion model's deviations from its class's noise: keys of :class:`MotionNoise` (process noise
    Q and the priors of P0) and of :class:`MeasurementNoise` (R, and the measured part of P0), except
    :data:`SHARED_NOISE_KEYS`. What is not given is the class's value.

    ``models: {CV: {noise: {q_acc: 100.0}, measurement: {std_xy: 0.03}}}`` gives CV its own Q (through
    ``q_acc``), R and P0 (position and velocity variances come from R, ``std_*`` priors from noise),
    as trackers with one filter tuning per model (the official IMM-MOT code) have."""

    noise: dict[str, float] = field(default_factory=lambda: MappingProxyType({}))
    measurement: dict[str, float] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        for section, cls in (("noise", MotionNoise), ("measurement", MeasurementNoise)):
            names = {f.name for f in fields(cls)} - SHARED_NOISE_KEYS
            for k, v in getattr(self, section).items():
                if k in SHARED_NOISE_KEYS:
                    raise bad(f"{section}.{k}", "is shared by every model of a class (set it on the class: "
                                                "the box size is one filter per track)")
                if k not in names:
                    raise bad(f"{section}.{k}", f"unknown key (valid keys here: {', '.join(sorted(names))})")
                check_range(f"{section}.{k}", v, lo=0.0, lo_open=True)


@dataclass(frozen=True, kw_only=True)
class ClassMotion:
    """Motion settings of one class: the IMM, and the noise of its models (``models``: per-model deviations)."""

    imm: IMMConfig = field(default_factory=IMMConfig)
    single_model: ModelName = "CTRA"
    noise: MotionNoise = field(default_factory=MotionNoise)
    measurement: MeasurementNoise = field(default_factory=MeasurementNoise)
    models: dict[str, ModelNoise] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        for m in self.models:
            if m not in MODEL_NAMES:
                raise bad(f"models.{m}", f"unknown motion model; expected one of {', '.join(MODEL_NAMES)}")

    def model_noise(self, model: str) -> tuple[MotionNoise, MeasurementNoise]:
        """The noise of one model: the class's, with the model's deviations laid over it."""
        dev = self.models.get(model)
        if dev is None:
            return self.noise, self.measurement
        return replace(self.noise, **dev.noise), replace(self.measurement, **dev.measurement)


def default_class_motion(name: str) -> ClassMotion:
    return ClassMotion(imm=default_imm_config(name), single_model=_defaults.SINGLE_MODEL[name],  # type: ignore[arg-type]
                       noise=default_motion_noise(name), measurement=default_measurement_noise(name))


def _per_class(factory) -> Mapping[str, Any]:
    return MappingProxyType({c: factory(c) for c in TRACKING_CLASSES})


@dataclass(frozen=True, kw_only=True)
class MotionConfig:
    mode: Literal["imm", "single"] = "imm"
    force_model: Optional[ModelName] = None
    classes: dict[str, ClassMotion] = field(default_factory=lambda: _per_class(default_class_motion))

    def __post_init__(self) -> None:
        _check_all_classes("classes", self.classes)

    def imm_for(self, name: str) -> IMMConfig:
        """The IMM configuration a class is tracked with (single-model modes give a 1-model IMM)."""
        c = self.classes[name]
        model = self.force_model or (c.single_model if self.mode == "single" else None)
        if model is None:
            return c.imm
        return IMMConfig(models=(model,), markov=((1.0,),), initial=(1.0,), mu_floor=0.0)


@dataclass(frozen=True, kw_only=True)
class LifecycleSection:
    override: Optional[Literal["dw", "count", "confidence"]] = None
    classes: dict[str, LifecycleConfig] = field(default_factory=lambda: _per_class(default_lifecycle_config))

    def __post_init__(self) -> None:
        _check_all_classes("classes", self.classes)

    def effective(self) -> dict[str, LifecycleConfig]:
        """Per-class lifecycle configs with ``override`` applied."""
        import dataclasses

        if self.override is None:
            return dict(self.classes)
        return {c: dataclasses.replace(cfg, kind=self.override) for c, cfg in self.classes.items()}


@dataclass(frozen=True, kw_only=True)
class OutputSection:
    post_nms: bool = False
    post_nms_iou: float = 0.08

    def __post_init__(self) -> None:
        check_range("post_nms_iou", self.post_nms_iou, 0.0, 1.0)


MAX_GAP_S = 2.5
"""Default ``stream.max_gap_s``: five nuScenes key-frame periods (0.5 s each). A detector or a
recording may drop a frame or two; a longer silence is not a stream to predict across: the
prediction grows with ``dt`` (positions with v dt, covariances with q dt^3), so after a gap of
minutes every track would be far off, and its gates too wide to mean anything."""


@dataclass(frozen=True, kw_only=True)
class StreamSection:
    """How far apart in time two consecutive frames of a scene may be.

    ``max_gap_s``: a frame later than this (seconds) after the previous one of its scene ends every
    track of the scene, with a warning naming the frame, and the scene goes on from that frame as if
    it had just started (no prediction across the gap; track ids keep counting). None: no limit.
    A time in seconds, so a preset derived for another frame rate keeps it (sources at 10 Hz set
    their own five frame periods, 0.5 s)."""

    max_gap_s: Optional[float] = MAX_GAP_S

    def __post_init__(self) -> None:
        if self.max_gap_s is not None:
            check_range("max_gap_s", self.max_gap_s, lo=0.0, lo_open=True)


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    lifecycle: LifecycleSection = field(default_factory=LifecycleSection)
    output: OutputSection = field(default_factory=OutputSection)
    stream: StreamSection = field(default_factory=StreamSection)


def _check_all_classes(key: str, mapping: Mapping[str, Any]) -> None:
    missing = [c for c in TRACKING_CLASSES if c not in mapping]
    unknown = [c for c in mapping if c not in TRACKING_CLASSES]
    if unknown:
        raise bad(f"{key}.{unknown[0]}", f"unknown class; expected one of {', '.join(TRACKING_CLASSES)}")
    if missing:
        raise bad(key, f"missing classes {missing}")


def _merge(base: Any, over: Any) -> Any:
    """Deep merge of plain mappings: ``over`` wins, sub-mappings merge recursively."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = _merge(base[k], v) if k in base else v
        return out
    return copy.deepcopy(over)


def _lay_over_class_defaults(data: dict[str, Any], section: str, factory) -> None:
    sec = data.get(section)
    if sec is None:
        return
    if not isinstance(sec, dict):
        raise ConfigError(f"{section}: expected a mapping, got {type(sec).__name__}")
    classes = sec.get("classes")
    if classes is None:
        return
    if not isinstance(classes, dict):
        raise ConfigError(f"{section}.classes: expected a mapping, got {type(classes).__name__}")
    for name in classes:
        if name not in TRACKING_CLASSES:
            raise ConfigError(f"{section}.classes.{name}: unknown class; expected one of {', '.join(TRACKING_CLASSES)}")
    sec["classes"] = {c: _merge(to_mapping(factory(c)), classes.get(c) or {}) for c in TRACKING_CLASSES}


def tracker_config_from_mapping(data: Mapping[str, Any]) -> TrackerConfig:
    """Validated :class:`TrackerConfig` from a plain mapping (per-class sections over class defaults)."""
    d = copy.deepcopy(dict(data))
    _lay_over_class_defaults(d, "motion", default_class_motion)
    _lay_over_class_defaults(d, "lifecycle", default_lifecycle_config)
    return from_mapping(TrackerConfig, d)


_DERIVE_KEYS = ("from", "frame_rate")


def _derive_base(path: Path, spec: Any) -> tuple[Path, tuple[float, float] | None]:
    """The base file and the ``[from_hz, to_hz]`` of a ``derive`` section (errors name ``path`` and the key)."""
    if not isinstance(spec, dict):
        raise ConfigError(f"{path}: derive: expected a mapping {{from: PRESET, frame_rate: [FROM_HZ, TO_HZ]}}, "
                          f"got {type(spec).__name__}")
    unknown = [k for k in spec if k not in _DERIVE_KEYS]
    if unknown:
        raise ConfigError(f"{path}: derive.{unknown[0]}: unknown key (valid keys here: {', '.join(_DERIVE_KEYS)})")
    name = spec.get("from")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{path}: derive.from: expected a preset name or a path relative to this file, got {name!r}")
    base = path.parent / name
    if not base.is_file():
        base = preset(name)
        if not base.is_file():
            raise ConfigError(f"{path}: derive.from: {name!r} is neither a file next to this one nor a shipped preset")
    rates = spec.get("frame_rate")
    if rates is None:
        return base, None
    if (not isinstance(rates, list) or len(rates) != 2
            or not all(isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r) and r > 0
                       for r in rates)):
        raise ConfigError(f"{path}: derive.frame_rate: expected [FROM_HZ, TO_HZ], two frame rates > 0, got {rates!r}")
    return base, (float(rates[0]), float(rates[1]))


def _preset_mapping(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """The mapping of one preset file, its ``derive`` base (loaded, rescaled) under the file's own keys."""
    data = read_yaml(path)
    if "derive" not in data:
        return data
    base_path, rates = _derive_base(path, data.pop("derive"))
    if base_path.resolve() in chain:
        cycle = " -> ".join(str(p) for p in (*chain, base_path.resolve()))
        raise ConfigError(f"{path}: derive.from: presets derive from each other in a cycle ({cycle})")
    try:
        base = _build(base_path, _preset_mapping(base_path, (*chain, base_path.resolve())))
    except ConfigError as exc:
        raise ConfigError(f"{path}: derive.from: {exc}") from None
    if rates is not None:
        try:
            base = rescale_frame_rate(base, *rates)
        except ConfigError as exc:
            raise ConfigError(f"{path}: derive.frame_rate: {exc}") from None
    return _merge(to_mapping(base), data)


def _build(path: Path | None, data: Mapping[str, Any]) -> TrackerConfig:
    try:
        return tracker_config_from_mapping(data)
    except ConfigError as exc:
        if path is not None:
            raise ConfigError(f"{path}: {exc}") from None
        raise


def load_tracker_config(path: str | Path | None = None, overrides: list[str] | None = None) -> TrackerConfig:
    """Load a tracker config YAML (None: all defaults = the paper's full method) plus ``--set`` overrides.

    A file with a top-level ``derive: {from: BASE, frame_rate: [FROM_HZ, TO_HZ]}`` starts from BASE
    (a shipped preset name, or a path relative to the file), rescaled by
    :func:`immmot.config.rescale.rescale_frame_rate` when ``frame_rate`` is given, and lays its other
    keys over it; ``overrides`` apply last. An error names its cause: the ``--set`` argument whose value
    fails, the file, or (inside a base) the base's file."""
    p = Path(path) if path is not None else None
    data = _preset_mapping(p, (p.resolve(),)) if p is not None else {}
    return build_overridden(tracker_config_from_mapping, data, overrides, p)  # errors name a --set or the file


__all__ = ["TrackerConfig", "MotionConfig", "ClassMotion", "ModelNoise", "LifecycleSection", "OutputSection", "StreamSection",
           "load_tracker_config", "tracker_config_from_mapping", "MODEL_NAMES"]

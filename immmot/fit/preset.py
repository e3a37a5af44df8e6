"""``immmot fit``: a tracker preset whose noise is estimated from labelled data instead of set by hand.

Per class, in the manner of the probabilistic trackers that won the nuScenes tracking challenge
(covariances from training-data statistics):

1. **R** from the detections' residuals against the ground truth (:mod:`immmot.fit.measurement`);
2. **Q of every model** of the class's IMM by one-step predictive likelihood on the ground-truth
   trajectories measured with that R (:func:`immmot.fit.process.fit_model_noise`), written as the
   model's deviations (``motion.classes.<c>.models.<M>.noise``);
3. **the Markov matrix and initial probabilities** of a multi-model IMM by the IMM's likelihood on
   the same trajectories (:func:`immmot.fit.process.fit_transitions`).

The models of each class's IMM, its floor, the association, lifecycle and everything else are the
base preset's. A class with too few matched detections keeps the base's R; one with too few
predicted steps keeps its Q and Markov matrix (the header says which). The preset derives from
the base (``derive: {from: BASE}``) and holds only what was fitted; its header records the data
(dataroot or log, version, split), the base, the date and the counts each estimate rests on.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import yaml

from immmot.classes import TRACKING_CLASSES
from immmot.config.tree import TrackerConfig
from immmot.fit.measurement import MeasurementFit, fit_measurement
from immmot.fit.process import MIN_STEPS, ModelFit, TransitionFit, fit_model_noise, fit_transitions, measurements
from immmot.fit.tracks import read_frames
from immmot.frames import Frame
from immmot.state import MODEL_NAMES

MAX_TRACKS = 4000
"""Trajectories per class the likelihood searches run on (the first ones, in scene order)."""


@dataclass
class ClassFit:
    """What was fitted for one class (None: kept the base's)."""

    measurement: MeasurementFit
    models: dict[str, ModelFit] = field(default_factory=dict)
    transitions: TransitionFit | None = None
    tracks: int = 0
    steps: int = 0


@dataclass
class FitResult:
    classes: dict[str, ClassFit]
    base: TrackerConfig
    frames: int
    scenes: int

    def overrides(self) -> list[str]:
        """The fit as ``--set`` overrides over the base (for runs that lay it over other configs)."""
        out = []
        for path, v in _flatten(self.mapping()):
            out.append(f"{path}={yaml.safe_dump(v, default_flow_style=True).strip()}")
        return out

    def mapping(self) -> dict:
        """The fitted keys as a config mapping (``motion.classes.<c>...``)."""
        classes: dict[str, dict] = {}
        for c, f in self.classes.items():
            d: dict = {}
            if not f.measurement.kept:
                d["measurement"] = {k: _r(getattr(f.measurement.noise, k)) for k in
                                    ("std_xy", "std_z", "std_w", "std_l", "std_h", "std_vxy", "std_theta")}
            if f.models:
                d["models"] = {m: {"noise": {k: _r(v) for k, v in mf.psds.items()}} for m, mf in f.models.items()}
            if f.transitions is not None and f.transitions.imm is not self.base.motion.classes[c].imm:
                d["imm"] = {"markov": [_stochastic(row, i) for i, row in enumerate(f.transitions.imm.markov)],
                            "initial": _stochastic(f.transitions.imm.initial)}
            if d:
                classes[c] = d
        return {"motion": {"classes": classes}} if classes else {}


def _r(v: float) -> float:
    """Four significant digits: what an estimate from a few thousand samples supports."""
    return float(f"{v:.4g}")


def _stochastic(p, keep: int | None = None) -> list[float]:
    """A probability vector rounded by :func:`_r`, entry ``keep`` (default: the largest) set to one minus the
    others, so that the written vector still sums to 1 (the config checks it)."""
    p = list(p)
    k = max(range(len(p)), key=lambda i: p[i]) if keep is None else keep
    out = [_r(v) for v in p]
    out[k] = round(1.0 - sum(v for i, v in enumerate(out) if i != k), 12)
    return out


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    out = []
    for k, v in d.items():
        p = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out += _flatten(v, p)
        else:
            out.append((p, v))
    return out


def fit(frames: Iterable[Frame], base: TrackerConfig, *, seed: int = 0, classes: Iterable[str] | None = None,
        all_models: bool = False, max_tracks: int = MAX_TRACKS,
        echo: Callable[[str], None] = lambda s: None) -> FitResult:
    """Fit R, per-model Q and the IMM's transitions of every class (``classes``: these only) on labelled frames.

    ``all_models``: Q of all four models of every class, also those its IMM does not use (for runs that
    track a class with another model, as the single-model comparisons do)."""
    frames = list(frames)
    tracks, res = read_frames(frames, base.preprocess.score_thresholds())
    echo(f"read {len(frames)} frames of {tracks.scenes} scenes: {len(tracks.label)} ground-truth tracks, "
         f"{sum(len(r) for r in res.r.values())} matched detections")
    wanted = list(classes) if classes is not None else list(TRACKING_CLASSES)
    out: dict[str, ClassFit] = {}
    for c in wanted:
        lab = TRACKING_CLASSES.index(c)
        cm = base.motion.classes[c]
        mfit = fit_measurement(res.r[lab], cm.measurement)
        tr = tracks.of_class(lab, max_tracks)
        cf = ClassFit(mfit, tracks=len(tr.label), steps=tr.steps)
        out[c] = cf
        imm = base.motion.imm_for(c)
        if tr.steps < MIN_STEPS:
            echo(f"{c}: R from {mfit.matches} matches{' (too few: kept)' if mfit.kept else ''}; "
                 f"{tr.steps} predicted steps: Q and transitions kept")
            continue
        z = measurements(tr, mfit.noise, seed)
        for m in (MODEL_NAMES if all_models else imm.models):
            base_noise = cm.model_noise(m)[0]
            cf.models[m] = fit_model_noise(tr, z, m, base_noise, mfit.noise)
        if len(imm.models) > 1:
            noises = [cf.models[m].noise if m in cf.models else cm.model_noise(m)[0] for m in MODEL_NAMES]
            cf.transitions = fit_transitions(tr, z, noises, mfit.noise, imm)
        echo(f"{c}: R from {mfit.matches} matches{' (too few: kept)' if mfit.kept else ''}; Q of "
             f"{', '.join(cf.models)} on {len(tr.label)} tracks, {tr.steps} steps"
             + (f"; p_stay {cf.transitions.p_stay:.3f}" if cf.transitions is not None else ""))
    return FitResult(out, base, len(frames), tracks.scenes)


def render_preset(result: FitResult, derive_from: str, provenance: dict[str, str]) -> str:
    """The preset's text: a provenance header, ``derive: {from: ...}``, the fitted keys."""
    lines = ["# Tracker noise fitted by `immmot fit` (immmot/fit/): R per class from detection residuals against the",
             "# ground truth, Q per motion model and the IMM's transitions by one-step predictive likelihood on the",
             "# ground-truth trajectories; everything else is the base preset's.",
             "#"]
    lines += [f"# {k}: {v}" for k, v in provenance.items()]
    lines.append(f"# frames: {result.frames} in {result.scenes} scenes")
    for c, f in result.classes.items():
        kept = []
        if f.measurement.kept:
            kept.append(f"R kept ({f.measurement.matches} matched detections)")
        if not f.models:
            kept.append(f"Q and transitions kept ({f.steps} predicted steps)")
        lines.append(f"# {c}: {f.measurement.matches} matched detections, {f.tracks} tracks, {f.steps} steps"
                     + (f"; {'; '.join(kept)}" if kept else ""))
    lines.append("")
    lines.append(yaml.safe_dump({"derive": {"from": derive_from}}, default_flow_style=None, sort_keys=False).strip())
    body = result.mapping()
    if body:
        lines.append(yaml.safe_dump(body, default_flow_style=None, sort_keys=False, width=110).rstrip())
    return "\n".join(lines) + "\n"


def provenance(data: str, version: str | None, split: str | None, base: str) -> dict[str, str]:
    d = {"data": data}
    if version:
        d["version"] = version
    if split:
        d["split"] = split
    d["base"] = base
    d["date"] = _dt.date.today().isoformat()
    return d


def derive_reference(base: Path, out: Path) -> str:
    """How the written preset names its base: a shipped preset by name, another file relative to it."""
    from immmot.config.presets import presets_dir

    base = Path(base).resolve()
    try:
        if base.parent == Path(presets_dir()).resolve():
            return base.name
    except OSError:
        pass
    return os.path.relpath(base, Path(out).resolve().parent)


__all__ = ["fit", "FitResult", "ClassFit", "render_preset", "provenance", "derive_reference"]

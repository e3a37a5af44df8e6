"""A tracker config carried from one frame rate to another (``derive: {frame_rate: [from, to]}`` in a preset).

The paper's parameters are per nuScenes key frame (2 Hz); a source at another rate (Argoverse 2 and
KITTI at 10 Hz) sees ``k = to_hz / from_hz`` frames where nuScenes sees one. :func:`rescale_frame_rate`
rescales what the tracker counts in frames or applies per step, so that it means the same span of time.
"""

from __future__ import annotations

import dataclasses
import math
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import fractional_matrix_power

from immmot.errors import ConfigError

if TYPE_CHECKING:  # the config tree imports this module (``derive``)
    from immmot.config.tree import TrackerConfig
    from immmot.filter.imm import IMMConfig
    from immmot.stages.lifecycle import LifecycleConfig

_STOCHASTIC_TOL = 1e-9  # |row sum - 1| and the most negative entry tolerated in a rescaled Markov matrix


def scale_count(n: int, k: float) -> int:
    """A count of frames at ``k`` times the rate: ``n k`` rounded to the nearest integer (halves up), at least 1."""
    return max(1, math.floor(n * k + 0.5))


def markov_power(markov: tuple[tuple[float, ...], ...], power: float, where: str) -> tuple[tuple[float, ...], ...]:
    """The principal matrix power ``PI^power`` of a Markov matrix, checked to be row-stochastic.

    ``PI`` holds per-step transition probabilities; ``PI^(1/k)`` is the matrix of a step ``k`` times
    shorter (``(PI^(1/k))^k = PI``). A root of a stochastic matrix need not be stochastic (negative
    eigenvalues give complex roots, strong switching gives negative entries): then a ConfigError
    naming ``where``."""
    P = np.asarray(markov, dtype=np.float64)
    if power == round(power) and power >= 1:
        R = np.linalg.matrix_power(P, int(round(power)))
    else:
        R = np.asarray(fractional_matrix_power(P, power))
    if np.iscomplexobj(R):
        if np.abs(R.imag).max() > _STOCHASTIC_TOL:
            raise ConfigError(f"{where}: PI^{power:g} is complex (PI has a negative eigenvalue): "
                              f"no per-step Markov matrix at this frame rate")
        R = R.real
    if R.min() < -_STOCHASTIC_TOL:
        i, j = np.unravel_index(np.argmin(R), R.shape)
        raise ConfigError(f"{where}: PI^{power:g} has a negative entry [{i}][{j}] = {R[i, j]:.3g}: "
                          f"no per-step Markov matrix at this frame rate")
    R = np.clip(R, 0.0, 1.0)
    sums = R.sum(axis=1)
    if np.abs(sums - 1.0).max() > _STOCHASTIC_TOL:
        raise ConfigError(f"{where}: rows of PI^{power:g} sum to {sums.tolist()}, not 1")
    return tuple(tuple(float(v) for v in row) for row in R)


def _rescale_imm(imm: IMMConfig, k: float, where: str) -> IMMConfig:
    return dataclasses.replace(imm, markov=markov_power(imm.markov, 1.0 / k, where))


def _rescale_lifecycle(c: LifecycleConfig, k: float) -> LifecycleConfig:
    dw, conf = c.dw, c.confidence
    # subtract: k steps of c - d' remove d = k d';  multiply: k steps of c d' keep c d = c d'^k
    decay = conf.decay / k if conf.decay_mode == "subtract" else conf.decay ** (1.0 / k)
    return dataclasses.replace(
        c,
        dw=dataclasses.replace(dw, window=None if dw.window is None else scale_count(dw.window, k),
                               time_scale=dw.time_scale * k,
                               max_age=None if dw.max_age is None else scale_count(dw.max_age, k)),
        count=dataclasses.replace(c.count, max_age=scale_count(c.count.max_age, k)),
        confidence=dataclasses.replace(conf, max_age=scale_count(conf.max_age, k), decay=decay),
    )


def rescale_frame_rate(cfg: TrackerConfig, from_hz: float, to_hz: float) -> TrackerConfig:
    """``cfg``, made for frames at ``from_hz``, with what it counts in frames or applies per step carried
    to ``to_hz`` (``k = to_hz / from_hz`` frames per original frame) so that it means the same time.

    Rescaled:

    * IMM Markov matrices (per-step transition probabilities): ``PI' = PI^(1/k)``, the principal matrix
      power, so a model switch is as likely per second (a ConfigError naming the class when that
      power is not a stochastic matrix).
    * Frame counts, ``n' = round(n k)`` (halves up, at least 1): ``count.max_age``, ``confidence.max_age``,
      ``dw.max_age`` (how long a lost track is kept for re-association: an occlusion lasts a time, not a
      number of frames) and the DW ``window`` (the same horizon).
    * ``dw.time_scale`` x k: the damping function ``f`` is evaluated at lags in the original frames
      (``tau`` is in those units and stays).
    * ``confidence.decay`` per step: ``d / k`` (``subtract``) or ``d^(1/k)`` (``multiply``).

    Unchanged:

    * ``output.punish_num`` (an unmatched ACTIVE track is still reported for that many frames) and
      ``count.score_decay`` (its reported score decays by that factor per unmatched frame). They bridge
      an isolated missed detection in the output, and detector misses are per-frame events; x k would
      report every track born from clutter for ``1 + k punish_num`` frames instead of ``1 + punish_num``.
    * The output policy (``output.coast_frames``, ``coast_score_decay``, ``report_first_frames``,
      ``report_score``), for the reason ``punish_num`` stays: frames of missed detections and a
      scene's first frames are counted in frames of the source a preset was chosen on.
    * ``min_hits`` (associated detections before a track is ACTIVE): evidence counted in detections.
    * Per-detection quantities: score filters, DBSE, NMS, association metrics and thresholds,
      measurement noise. The process noise is a continuous-time PSD, integrated over each step's
      ``dt``, hence already rate-independent; the IMM initial probabilities and floor are not rates.
    * ``stream.max_gap_s``: in seconds already (a preset at another rate sets its own, a few of its
      frame periods).
    """
    for name, hz in (("from_hz", from_hz), ("to_hz", to_hz)):
        if not (math.isfinite(hz) and hz > 0):
            raise ConfigError(f"frame_rate: {name} must be a positive number of frames per second, got {hz!r}")
    k = to_hz / from_hz
    if k == 1.0:
        return cfg
    motion = cfg.motion
    classes = MappingProxyType({
        name: dataclasses.replace(c, imm=_rescale_imm(c.imm, k, f"motion.classes.{name}.imm.markov"))
        for name, c in motion.classes.items()
    })
    lifecycle = MappingProxyType({name: _rescale_lifecycle(c, k) for name, c in cfg.lifecycle.classes.items()})
    return dataclasses.replace(
        cfg,
        motion=dataclasses.replace(motion, classes=classes),
        lifecycle=dataclasses.replace(cfg.lifecycle, classes=lifecycle),
    )


__all__ = ["rescale_frame_rate", "markov_power", "scale_count"]

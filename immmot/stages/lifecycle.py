"""Track lifecycle: Damping Window (IMM-MOT), count-based (Poly-MOT) and confidence-based (CBMOT).

One :class:`LifecycleManager` owns the lifecycle arrays of every track of every class
(struct-of-arrays, one row per track, rows aligned with the tracker's own arrays). Each
class picks its manager kind and parameters through a :class:`LifecycleConfig`; the
per-class parameters are broadcast to tracks by their label, so one frame is one
vectorised :meth:`LifecycleManager.step` over all tracks.

Per frame the tracker calls, in this order::

    events = lm.step(associated, det_scores)   # existing tracks advance to the new frame
    born   = lm.birth(labels, det_scores)      # tracks started from this frame's unmatched detections
    report = lm.output_rule(), lm.output_score # what is written out for this frame (reported, coasted, early)
    keep   = lm.compress()                     # drop DEAD rows; apply ``keep`` to the tracker's arrays

Statuses: TENTATIVE (kept, not reported), ACTIVE (reported by the output rule), DEAD
(removed by the next :meth:`~LifecycleManager.compress`). Counters per track: ``hits``
(associated frames, birth included), ``age`` (frames since birth; 0 at birth),
``time_since_update`` (frames since the last association), ``streak`` (consecutive hits).

Damping Window (IMM-MOT, eq. 4 and 9), at frame ``t`` of a track born at frame 0::

    s(t) = sum_i w_i f(i - t) / sum_i f(i - t),   w_i = 1 if associated at frame i else 0,

with ``i`` over the last ``window`` frames of the track (``t - window < i <= t``, both sums),
so a track younger than the window uses all its frames. ``f`` counts in the paper's frames
(nuScenes key frames, 2 Hz); ``dw.time_scale`` = k evaluates ``f((i - t) / k)`` so that a source
at k times the rate damps over the same time (a window of k x 50 frames keeps the same horizon). The damping function ``f`` is:

* ``atan_official``: ``f(x) = (atan(x) / 1.7 + 1) / 2`` (the official code). It meets eq. 5
  (f > 0), eq. 7 (increasing) and eq. 8 (f(0) = 1/2) but *not* eq. 6: ``f -> (1 - pi/3.4)/2
  ~= 0.038`` as ``x -> -inf``; the window is what makes old frames count for nothing.
* ``exp``: ``f(x) = exp(x / tau)``; meets eq. 5-8. ``s`` is then an exponentially weighted
  average, ``s(t) = (a N(t-1) + w_t) / (a D(t-1) + 1)`` with ``a = exp(-1/tau)``;
  with ``window: null`` that O(1) recursion is used and the memory is unbounded.

The windowed history is a ring ``(T, W)`` of 0/1 floats indexed by the manager's frame
counter (all tracks share the rotation), so all numerators are one row-wise product of the
ring with each track's class weight row rotated to the current column (no per-track loop);
denominators are cumulative sums of ``f(-(0..W-1))`` read at ``min(age, W-1)``. Any track
length works; ``W`` is the longest window among DW classes.

DW transitions (every frame, every live track; ``a``/``b`` the class's active/tentative)::

    s <  b                       -> DEAD
    b <= s < a                   -> TENTATIVE  (DEMOTED if it was ACTIVE)
    s >= a and hits >= min_hits  -> ACTIVE     (CONFIRMED the first time, PROMOTED after a demotion)

The official code uses ``s > a`` to promote and leaves ``s == b`` unchanged; the two rules
differ only on exact ties. A DW track is born ACTIVE when ``min_hits <= 1`` (official
setting) and TENTATIVE otherwise. ``dw.max_age`` (frames without association, off by
default as in the official code) is a safety net only: with a finite window and
``tentative > 0`` a track that stays unmatched for ``window`` frames has ``s = 0`` and dies.

Count-based (Poly-MOT's LifeManagement): ACTIVE once ``hits >= min_hits``; a TENTATIVE
track dies on its first unmatched frame; any track dies when ``time_since_update >=
max_age`` (Poly-MOT's ``>=``, so ``max_age = 15`` survives 14 unmatched frames and dies on
the 15th). No demotion.

Confidence-based, after Benbarka, Schroeder and Zell, "Score refinement for
confidence-based 3D multi-object tracking" (IROS 2021, CBMOT). Every frame the track
confidence ``c`` first decays (CBMOT's score decay), then an associated track fuses it
with the detection score ``d`` (CBMOT's score update functions)::

    c' = clip(c - decay, 0, 1)     (decay_mode "subtract", CBMOT)   or   c' = c * decay  ("multiply")
    associated:  c = 1 - (1 - c')(1 - d)                        "multiplication" (CBMOT's default)
                 c = 1 - (1-c')(1-d) / ((1-c') + (1-d))          "parallel_addition"
                 c = max(c', d)                                  "max"
                 c = d                                           "replace" (Poly-MOT's CB scores)
    unmatched:   c = c'

with ``c = d`` at birth (detection scores in [0, 1], as DBSE's ``min(1, .)`` leaves them).
``c < death`` or ``time_since_update >= max_age`` -> DEAD;
``death <= c < active`` -> TENTATIVE; ``c >= active`` and ``hits >= min_hits`` -> ACTIVE.

Output rule (official tracker): a track is reported when ACTIVE and ``time_since_update <=
punish_num`` (associated this frame, or unmatched for at most ``punish_num`` frames).
Reported score (``output.score``): ``last_det`` (the last associated detection score: what
the official code reports for DW and count classes), ``track`` (the DW score / the
confidence), ``track_times_det``, or ``auto`` = ``track`` for confidence-based classes
(CBMOT reports the refined score) and ``last_det`` otherwise. Count-based tracks also
multiply the reported score by ``count.score_decay ** time_since_update`` (the official
``decay_rate`` applied to unmatched, punished boxes).

Output policy (per class, off by default; :class:`OutputConfig`), the rule AB3DMOT's KITTI
tracker runs: **coasting** reports a track that was ACTIVE at its last association for up to
``coast_frames`` unmatched frames (its box is the prediction), **early reporting** reports every
track with a detection this frame during the scene's first ``report_first_frames`` frames, or
whose detection scores at least ``report_score``; every unmatched reported box's score is also
multiplied by ``coast_score_decay ** time_since_update``. :meth:`LifecycleManager.output_rule`
says which reported rows are coasted (unmatched, by either rule) and which early.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Literal, Mapping

import numpy as np

from immmot import backend
from immmot.classes import CLASS_INDEX, TRACKING_CLASSES
from immmot.config import defaults as _defaults
from immmot.config.yamlio import bad, check_range, from_mapping, to_mapping
from immmot.errors import ConfigError

# ----------------------------------------------------------------------------- constants

TENTATIVE, ACTIVE, DEAD = np.int8(0), np.int8(1), np.int8(2)
STATUS_NAMES: tuple[str, ...] = ("tentative", "active", "dead")

BORN, CONFIRMED, DEMOTED, PROMOTED, DIED = (np.int8(k) for k in range(5))
EVENT_NAMES: tuple[str, ...] = ("born", "confirmed", "demoted", "promoted", "died")

LifecycleKind = Literal["dw", "count", "confidence"]
DampingName = Literal["atan_official", "exp"]
OutputScoreRule = Literal["auto", "last_det", "track", "track_times_det"]

_KIND_CODE = {"dw": 0, "count": 1, "confidence": 2}
_K_DW, _K_COUNT, _K_CONF = 0, 1, 2
_NO_MAX_AGE = np.iinfo(np.int64).max
_OUT_LAST, _OUT_TRACK, _OUT_TIMES = 0, 1, 2
_FUSION_CODE = {"multiplication": 0, "parallel_addition": 1, "max": 2, "replace": 3}
# reasons for DIED
_D_SCORE, _D_AGE, _D_TENTATIVE = 0, 1, 2


# ----------------------------------------------------------------------------- damping functions


def damping_function(name: DampingName, tau: float = 5.0) -> Callable[[np.ndarray], np.ndarray]:
    """The damping function ``f`` of eq. 4, vectorised over lags ``x <= 0``."""
    if name == "atan_official":
        return lambda x: (np.arctan(np.asarray(x, dtype=np.float64)) / 1.7 + 1.0) / 2.0  # official f
    if name == "exp":
        return lambda x: np.exp(np.asarray(x, dtype=np.float64) / tau)  # f(x) = exp(x / tau)
    raise ValueError(f"unknown damping function {name!r}")


def damping_weights(name: DampingName, window: int, tau: float = 5.0, time_scale: float = 1.0) -> np.ndarray:
    """``f(-(0..window-1) / time_scale)``: the weight of lag 0 (the current frame) first; ``time_scale``
    frames per unit of f's argument (1: the paper's, one unit per frame)."""
    return damping_function(name, tau)(-np.arange(window, dtype=np.float64) / time_scale)


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True, kw_only=True)
class DWConfig:
    """Damping Window parameters (IMM-MOT eq. 4-9)."""

    function: DampingName = "atan_official"
    window: int | None = 50  # frames (lags 0..window-1); None = unbounded, "exp" only (O(1) recursion)
    tau: float = 5.0  # "exp" only: f(x) = exp(x / tau), in units of f's argument (frames at time_scale 1)
    # frames per unit of f's argument: eq. 4 evaluates f((i - t) / time_scale). 1 = the paper (nuScenes key
    # frames, 2 Hz); 5 at 10 Hz keeps the damping's time span (a once-seen track dies after the same seconds)
    time_scale: float = 1.0
    active: float = 0.3  # s >= active -> ACTIVE
    tentative: float = 0.05  # tentative <= s < active -> TENTATIVE; s < tentative -> DEAD
    min_hits: int = 1  # 1 = born ACTIVE (official)
    max_age: int | None = None  # safety: DEAD when time_since_update >= max_age; None = off (official)

    def __post_init__(self) -> None:
        if self.window is not None:
            check_range("window", self.window, lo=1)
        elif self.function != "exp":
            raise bad("window", "window: null (unbounded) needs function 'exp' (the atan weights do not decay to 0)")
        check_range("tau", self.tau, lo=0.0, lo_open=True)
        check_range("time_scale", self.time_scale, lo=0.0, lo_open=True)
        check_range("active", self.active, 0.0, 1.0)
        check_range("tentative", self.tentative, 0.0, 1.0)
        if self.active < self.tentative:
            raise bad("active", f"active ({self.active}) must be >= tentative ({self.tentative})")
        check_range("min_hits", self.min_hits, lo=1)
        if self.max_age is not None:
            check_range("max_age", self.max_age, lo=1)


@dataclass(frozen=True, kw_only=True)
class CountConfig:
    """Count-based parameters (Poly-MOT)."""

    min_hits: int = 1  # hits (associated frames, birth included) to become ACTIVE
    max_age: int = 10  # DEAD when time_since_update >= max_age
    score_decay: float = 1.0  # reported score of an unmatched track: last_det * score_decay ** tsu

    def __post_init__(self) -> None:
        check_range("min_hits", self.min_hits, lo=1)
        check_range("max_age", self.max_age, lo=1)
        check_range("score_decay", self.score_decay, 0.0, 1.0)


@dataclass(frozen=True, kw_only=True)
class ConfidenceConfig:
    """Confidence-based parameters (CBMOT, Benbarka et al. 2021)."""

    decay_mode: Literal["subtract", "multiply"] = "subtract"
    decay: float = 0.2  # subtracted per frame ("subtract") or the factor kept per frame ("multiply")
    fusion: Literal["multiplication", "parallel_addition", "max", "replace"] = "multiplication"
    active: float = 0.05  # c >= active -> ACTIVE
    death: float = 0.05  # c < death -> DEAD
    min_hits: int = 1
    max_age: int = 6  # DEAD when time_since_update >= max_age (CBMOT's default 6)

    def __post_init__(self) -> None:
        check_range("decay", self.decay, 0.0, 1.0)
        if self.decay_mode == "multiply" and self.decay == 0.0:
            raise bad("decay", "decay_mode 'multiply' keeps decay * score per frame; decay must be > 0")
        check_range("active", self.active, 0.0, 1.0)
        check_range("death", self.death, 0.0, 1.0)
        if self.active < self.death:
            raise bad("active", f"active ({self.active}) must be >= death ({self.death})")
        check_range("min_hits", self.min_hits, lo=1)
        check_range("max_age", self.max_age, lo=1)


@dataclass(frozen=True, kw_only=True)
class OutputConfig:
    """Which tracks of the class are reported, and with which score (the output rule).

    With ``u`` a track's ``time_since_update`` (0 when associated or born this frame), a live
    (not DEAD) track is reported when any of these holds:

    * **ordinary** (the official tracker): ACTIVE and ``u <= punish_num``;
    * **coasted**: ``1 <= u <= coast_frames`` and the track was ACTIVE at its last association
      (it was reported then and has found no detection since): reported for up to ``coast_frames``
      consecutive unmatched frames with its box, which is the prediction, whatever its status has
      become since (a DW score may demote it meanwhile; a track that dies stops being reported);
    * **early**: ``u = 0`` (a detection this frame, its birth included; TENTATIVE tracks too) and
      either the frame is one of the first ``report_first_frames`` of the scene (1-based
      ``n <= report_first_frames``; a scene starts again after a time gap) or the detection's score
      (the one the lifecycle sees, after DBSE) is ``>= report_score``.

    The defaults (``coast_frames: 0``, ``report_first_frames: 0``, ``report_score: null``) leave
    the ordinary rule alone. AB3DMOT's KITTI rule (reported while ``u < max_age`` once it has
    ``min_hits`` hits, and every track in the first ``min_hits`` frames) corresponds to
    ``coast_frames = max_age - 1`` and ``report_first_frames = min_hits``; it also reports tracks
    that are unmatched in those first frames, which the early rule here does not.

    Reported score of a track unmatched for ``u`` frames, ``base`` the ``score`` rule's value::

        reported = base * count.score_decay ** u * coast_score_decay ** u

    (``count.score_decay`` for count-based classes only, 1 otherwise). ``coast_score_decay`` applies
    to every reported unmatched box, the ``punish_num`` ones included; 1 (the default) leaves the
    score as it is.
    """

    punish_num: int = 0  # unmatched ACTIVE tracks are reported while time_since_update <= punish_num
    score: OutputScoreRule = "auto"
    # a track ACTIVE at its last association is reported for up to coast_frames unmatched frames; 0 = off
    coast_frames: int = 0
    coast_score_decay: float = 1.0  # reported score x coast_score_decay ** time_since_update, in [0, 1]
    report_first_frames: int = 0  # every track with a detection is reported in the scene's first N frames
    report_score: float | None = None  # ... and whenever its detection score >= report_score; None = off

    def __post_init__(self) -> None:
        check_range("punish_num", self.punish_num, lo=0)
        check_range("coast_frames", self.coast_frames, lo=0)
        check_range("coast_score_decay", self.coast_score_decay, 0.0, 1.0)
        check_range("report_first_frames", self.report_first_frames, lo=0)
        if self.report_score is not None:
            check_range("report_score", self.report_score, 0.0, 1.0)


@dataclass(frozen=True, kw_only=True)
class LifecycleConfig:
    """Lifecycle of one class: the manager ``kind`` and the parameters of every kind."""

    kind: LifecycleKind = "dw"
    dw: DWConfig = field(default_factory=DWConfig)
    count: CountConfig = field(default_factory=CountConfig)
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)
    output: OutputConfig = field(default_factory=OutputConfig)

    def __post_init__(self) -> None:
        if self.kind == "count" and self.output.score in ("track", "track_times_det"):
            raise bad("output.score", f"count-based tracks have no track score; use 'last_det' or 'auto', "
                                      f"got {self.output.score!r}")

    def resolved_output_score(self) -> Literal["last_det", "track", "track_times_det"]:
        """The output score rule with ``auto`` resolved for this kind."""
        if self.output.score != "auto":
            return self.output.score
        return "track" if self.kind == "confidence" else "last_det"


def default_lifecycle_config(class_name: str) -> LifecycleConfig:
    """The paper's / official lifecycle of ``class_name`` (the tables of :mod:`immmot.config.defaults`)."""
    if class_name not in CLASS_INDEX:
        raise ConfigError(f"lifecycle: unknown class {class_name!r}; expected one of {', '.join(TRACKING_CLASSES)}")
    active, tentative = _defaults.DW_THRESHOLDS[class_name]
    return LifecycleConfig(
        kind=_defaults.LIFECYCLE_KIND[class_name],  # type: ignore[arg-type]
        dw=DWConfig(active=active, tentative=tentative),
        count=CountConfig(max_age=_defaults.COUNT_MAX_AGE[class_name],
                          score_decay=_defaults.COUNT_SCORE_DECAY[class_name]),
        output=OutputConfig(punish_num=_defaults.PUNISH_NUM[class_name]),
    )


def default_lifecycle_configs() -> dict[str, LifecycleConfig]:
    """:func:`default_lifecycle_config` for every tracking class."""
    return {name: default_lifecycle_config(name) for name in TRACKING_CLASSES}


def lifecycle_config_from_mapping(class_name: str, data: Mapping, path: str = "") -> LifecycleConfig:
    """``data`` (parsed YAML, partial) laid over the class's defaults; errors name ``path``-prefixed keys."""
    base = to_mapping(default_lifecycle_config(class_name))
    for key, value in data.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    return from_mapping(LifecycleConfig, base, path)


# ----------------------------------------------------------------------------- events


class LifecycleEvents:
    """Lifecycle events of one call: track ``rows`` (before compress), ``kinds`` and human ``reasons``.

    The reason texts are formatted on first access (a frame has tens of events and most frames'
    texts are never read: only the viewer shows them); ``reasons`` may be given as a tuple or as a
    function that returns it."""

    __slots__ = ("rows", "kinds", "_reasons")

    def __init__(self, rows: np.ndarray, kinds: np.ndarray,
                 reasons: tuple[str, ...] | Callable[[], tuple[str, ...]]) -> None:
        self.rows = rows  # (E,) intp, sorted
        self.kinds = kinds  # (E,) int8, one of BORN, CONFIRMED, DEMOTED, PROMOTED, DIED
        self._reasons = reasons

    @property
    def reasons(self) -> tuple[str, ...]:
        if callable(self._reasons):
            self._reasons = tuple(self._reasons())
        return self._reasons

    def __len__(self) -> int:
        return len(self.rows)

    def __repr__(self) -> str:
        return f"LifecycleEvents(rows={self.rows!r}, kinds={self.kinds!r})"

    @property
    def names(self) -> tuple[str, ...]:
        """Event kind names (``EVENT_NAMES``) per event."""
        return tuple(EVENT_NAMES[k] for k in self.kinds)

    def rows_of(self, kind: int) -> np.ndarray:
        """Rows with an event of ``kind``."""
        return self.rows[self.kinds == kind]

    @staticmethod
    def empty() -> LifecycleEvents:
        return LifecycleEvents(np.zeros(0, np.intp), np.zeros(0, np.int8), ())


# ----------------------------------------------------------------------------- state


def _ro(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


@dataclass(slots=True)
class LifecycleState:
    """Per-track lifecycle arrays (T rows). Arrays are replaced, never written in place, except
    the private DW ring ``hist``; so read-only views handed out earlier stay valid snapshots."""

    label: np.ndarray  # (T,) int64 class index
    status: np.ndarray  # (T,) int8
    confirmed: np.ndarray  # (T,) bool, has been ACTIVE at least once
    hits: np.ndarray  # (T,) int64 associated frames (birth included)
    age: np.ndarray  # (T,) int64 frames since birth
    time_since_update: np.ndarray  # (T,) int64
    streak: np.ndarray  # (T,) int64 consecutive associated frames up to now
    score: np.ndarray  # (T,) float64 DW score / confidence / nan (count)
    last_det: np.ndarray  # (T,) float64 last associated detection score
    hist: np.ndarray  # (T, W) float64 DW ring of w_i, column = frame counter % W
    exp_num: np.ndarray  # (T,) float64 unbounded-exp numerator  sum a^lag w
    exp_den: np.ndarray  # (T,) float64 unbounded-exp denominator sum a^lag
    active_at_hit: np.ndarray  # (T,) bool, ACTIVE at the last association (birth included): may coast

    @staticmethod
    def empty(width: int) -> LifecycleState:
        i, f, b = np.zeros(0, np.int64), np.zeros(0, np.float64), np.zeros(0, bool)
        return LifecycleState(i, np.zeros(0, np.int8), b, i, i, i, i, f, f, np.zeros((0, width)), f, f, b)

    def __len__(self) -> int:
        return len(self.status)

    def append(self, other: LifecycleState) -> LifecycleState:
        """Rows of ``self`` then rows of ``other`` (births)."""
        return LifecycleState(*(np.concatenate([getattr(self, n), getattr(other, n)]) for n in self.__slots__))

    def compress(self, keep: np.ndarray) -> LifecycleState:
        """Only the rows where ``keep`` is true."""
        return LifecycleState(*(getattr(self, n)[keep] for n in self.__slots__))


# ----------------------------------------------------------------------------- manager


class LifecycleManager:
    """Lifecycle of all tracks of all classes; per-class parameters broadcast by label."""

    def __init__(self, cfg_by_class: Mapping[str, LifecycleConfig] | None = None, *,
                 use_numba: bool | None = None) -> None:
        """``use_numba``: the compiled :meth:`step` (None: :data:`immmot.backend.USE_NUMBA`); the numpy step is the
        reference."""
        self._use_numba = backend.use_numba(use_numba)
        cfg_by_class = dict(cfg_by_class or {})
        unknown = [k for k in cfg_by_class if k not in CLASS_INDEX]
        if unknown:
            raise ConfigError(f"lifecycle.{unknown[0]}: unknown class; expected one of {', '.join(TRACKING_CLASSES)}")
        self.configs: dict[str, LifecycleConfig] = {
            name: cfg_by_class.get(name) or default_lifecycle_config(name) for name in TRACKING_CLASSES
        }
        cfgs = [self.configs[name] for name in TRACKING_CLASSES]
        C = len(cfgs)
        self._kind = np.array([_KIND_CODE[c.kind] for c in cfgs], np.int8)

        # thresholds: (hi, lo) = (active, tentative) for DW, (active, death) for confidence
        def per_kind(dw: Callable, count: Callable, conf: Callable) -> list:
            return [dw(c) if c.kind == "dw" else count(c) if c.kind == "count" else conf(c) for c in cfgs]

        self._hi = np.array(per_kind(lambda c: c.dw.active, lambda c: np.nan, lambda c: c.confidence.active))
        self._lo = np.array(per_kind(lambda c: c.dw.tentative, lambda c: np.nan, lambda c: c.confidence.death))
        self._min_hits = np.array(per_kind(lambda c: c.dw.min_hits, lambda c: c.count.min_hits,
                                           lambda c: c.confidence.min_hits), np.int64)
        self._max_age = np.array(per_kind(lambda c: _NO_MAX_AGE if c.dw.max_age is None else c.dw.max_age,
                                          lambda c: c.count.max_age, lambda c: c.confidence.max_age), np.int64)
        self._punish = np.array([c.output.punish_num for c in cfgs], np.int64)
        self._coast = np.array([c.output.coast_frames for c in cfgs], np.int64)
        self._coast_decay = np.array([c.output.coast_score_decay for c in cfgs])
        self._first = np.array([c.output.report_first_frames for c in cfgs], np.int64)
        self._report_score = np.array([np.inf if c.output.report_score is None else c.output.report_score
                                       for c in cfgs])
        self._any_coast = bool(self._coast.any())
        self._any_early = bool(self._first.any() or np.isfinite(self._report_score).any())
        self._any_coast_decay = bool(np.any(self._coast_decay != 1.0))
        self._frames = 0  # step() calls so far: the scene's frame number (1-based) once the first frame is stepped
        rule = {"last_det": _OUT_LAST, "track": _OUT_TRACK, "track_times_det": _OUT_TIMES}
        self._out_rule = np.array([rule[c.resolved_output_score()] for c in cfgs], np.int8)
        self._out_decay = np.array([c.count.score_decay if c.kind == "count" else 1.0 for c in cfgs])
        # confidence
        self._c_sub = np.array([c.confidence.decay_mode == "subtract" for c in cfgs])
        self._c_decay = np.array([c.confidence.decay for c in cfgs])
        self._c_fusion = np.array([_FUSION_CODE[c.confidence.fusion] for c in cfgs], np.int8)
        # DW: ring width = the longest finite window among DW classes (>= 1 so the ring is well defined)
        self._unbounded = np.array([c.kind == "dw" and c.dw.window is None for c in cfgs])
        self._exp_a = np.array([math.exp(-1.0 / (c.dw.tau * c.dw.time_scale)) for c in cfgs])  # a = f(-1/ts)/f(0)
        windows = [c.dw.window for c in cfgs if c.kind == "dw" and c.dw.window is not None]
        self._W = max(windows, default=1)
        self._wts = np.zeros((C, self._W))  # wts[k, lag] = f_k(-lag) for lag < window_k, else 0
        for k, c in enumerate(cfgs):
            if c.kind == "dw" and c.dw.window is not None:
                self._wts[k, : c.dw.window] = damping_weights(c.dw.function, c.dw.window, c.dw.tau, c.dw.time_scale)
        self._cum = np.cumsum(self._wts, axis=1)  # denominator of eq. 4 for a track of age j: cum[k, min(j, W-1)]
        self._lags = np.arange(self._W)
        # which kinds occur at all: a frame skips the arithmetic of kinds no class uses
        self._any_dw = bool(np.any(self._kind == _K_DW))
        self._any_conf = bool(np.any(self._kind == _K_CONF))
        self._any_count = bool(np.any(self._kind == _K_COUNT))
        self._any_unbounded = bool(self._unbounded.any())
        # rot[col][k, c] = f_k(-lag(c)), lag(c) = (col - c) mod W: the class weights rotated to ring column col
        self._rots = np.stack([self._wts[:, (col - self._lags) % self._W] for col in range(self._W)])
        self._col = 0  # ring column of the current frame
        self._s = LifecycleState.empty(self._W)
        # the per-class parameters as Python values, for the event texts
        self._kind_l, self._hi_l, self._lo_l = self._kind.tolist(), self._hi.tolist(), self._lo.tolist()
        self._min_hits_l, self._max_age_l = self._min_hits.tolist(), self._max_age.tolist()

    # ------------------------------------------------------------------ read-only views

    def __len__(self) -> int:
        return len(self._s)

    @property
    def label(self) -> np.ndarray:
        return _ro(self._s.label)

    @property
    def status(self) -> np.ndarray:
        return _ro(self._s.status)

    @property
    def score(self) -> np.ndarray:
        """DW score (dw), confidence (confidence) or nan (count)."""
        return _ro(self._s.score)

    @property
    def hits(self) -> np.ndarray:
        return _ro(self._s.hits)

    @property
    def age(self) -> np.ndarray:
        return _ro(self._s.age)

    @property
    def time_since_update(self) -> np.ndarray:
        return _ro(self._s.time_since_update)

    @property
    def streak(self) -> np.ndarray:
        return _ro(self._s.streak)

    @property
    def last_det_score(self) -> np.ndarray:
        return _ro(self._s.last_det)

    @property
    def frame_number(self) -> int:
        """The current frame's number in the scene, 1-based (frames stepped so far; 1 before the first step)."""
        return max(self._frames, 1)

    def _ordinary(self) -> np.ndarray:
        s = self._s
        return (s.status == ACTIVE) & (s.time_since_update <= self._punish[s.label])

    def _coasting(self) -> np.ndarray:
        s = self._s
        if not self._any_coast:
            return np.zeros(len(s), bool)
        tsu = s.time_since_update
        return (s.status != DEAD) & s.active_at_hit & (tsu >= 1) & (tsu <= self._coast[s.label])

    def _early(self) -> np.ndarray:
        s = self._s
        if not self._any_early:
            return np.zeros(len(s), bool)
        lab = s.label
        first = self.frame_number <= self._first[lab]
        with np.errstate(invalid="ignore"):
            scored = s.last_det >= self._report_score[lab]
        return (s.status != DEAD) & (s.time_since_update == 0) & (first | scored)

    def output_rule(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(reported, coasted, early)`` per track, in one pass (:attr:`output_mask`, :attr:`output_coasted`,
        :attr:`output_early`)."""
        ordinary, coasting, early = self._ordinary(), self._coasting(), self._early()
        reported = ordinary | coasting | early
        return reported, reported & (self._s.time_since_update >= 1), early & ~ordinary & ~coasting

    @property
    def output_mask(self) -> np.ndarray:
        """Tracks reported this frame (:class:`OutputConfig`): ACTIVE and ``time_since_update <= punish_num``,
        or coasting (``1 <= time_since_update <= coast_frames`` after an association while ACTIVE), or early
        (a detection this frame, in the scene's first ``report_first_frames`` frames or scoring
        ``>= report_score``)."""
        return self.output_rule()[0]

    @property
    def output_coasted(self) -> np.ndarray:
        """Reported tracks without a detection this frame (``time_since_update >= 1``, by ``punish_num`` or
        ``coast_frames``): their box is the prediction."""
        return self.output_rule()[1]

    @property
    def output_early(self) -> np.ndarray:
        """Tracks reported by the early rule only (``report_first_frames`` / ``report_score``), not otherwise."""
        return self.output_rule()[2]

    @property
    def output_score(self) -> np.ndarray:
        """Reported score per track, ``base * count.score_decay ** u * coast_score_decay ** u`` with ``u`` the
        frames since the last association (:class:`OutputConfig`); meaningful where ``output_mask``."""
        s = self._s
        rule = self._out_rule[s.label]
        base = np.where(rule == _OUT_LAST, s.last_det, np.where(rule == _OUT_TRACK, s.score, s.score * s.last_det))
        out = base * self._out_decay[s.label] ** s.time_since_update  # count: Poly-MOT decay_rate ** tsu
        if self._any_coast_decay:
            out = out * self._coast_decay[s.label] ** s.time_since_update
        return out

    @property
    def state(self) -> LifecycleState:
        """The current arrays (do not write into them)."""
        return self._s

    # ------------------------------------------------------------------ births and deaths

    def birth(self, labels: np.ndarray, det_scores: np.ndarray) -> LifecycleEvents:
        """Append ``K`` tracks born from this frame's detections; returns their BORN events."""
        labels = np.asarray(labels)
        det = np.asarray(det_scores, dtype=np.float64)
        if labels.ndim != 1 or det.shape != labels.shape:
            raise ValueError(f"birth: labels {labels.shape} and det_scores {det.shape} must be equal 1-D shapes")
        if labels.size and (not np.issubdtype(labels.dtype, np.integer) or labels.min() < 0
                            or labels.max() >= len(TRACKING_CLASSES)):
            raise ValueError(f"birth: labels must be class indices 0..{len(TRACKING_CLASSES) - 1}")
        if not np.all(np.isfinite(det)):
            raise ValueError("birth: det_scores must be finite")
        K, T = len(labels), len(self._s)
        labels = labels.astype(np.int64)
        kind = self._kind[labels]
        score = np.where(kind == _K_DW, 1.0, np.where(kind == _K_CONF, det, np.nan))  # s(0) = 1: w_0 = 1
        score_ok = np.where(kind == _K_COUNT, True, score >= self._hi[labels])  # count has no score
        active = (self._min_hits[labels] <= 1) & score_ok
        status = np.where(active, ACTIVE, TENTATIVE).astype(np.int8)
        hist = np.zeros((K, self._W))
        hist[:, self._col] = 1.0
        ones, zeros = np.ones(K, np.int64), np.zeros(K, np.int64)
        new = LifecycleState(labels, status, active.copy(), ones, zeros, zeros, ones, score, det.copy(), hist,
                             np.ones(K), np.ones(K), active.copy())
        self._s = self._s.append(new)

        def reasons() -> tuple[str, ...]:
            return tuple(f"born {STATUS_NAMES[st]}: det score {d:.3f}" for st, d in zip(status.tolist(), det.tolist()))

        return LifecycleEvents(np.arange(T, T + K, dtype=np.intp), np.full(K, BORN, np.int8), reasons)

    def compress(self) -> np.ndarray:
        """Drop DEAD rows; returns the ``keep`` mask (apply it to the tracker's own track arrays)."""
        keep = self._s.status != DEAD
        if not keep.all():
            self._s = self._s.compress(keep)
        return keep

    # ------------------------------------------------------------------ one frame

    def step(self, associated: np.ndarray, det_scores: np.ndarray) -> LifecycleEvents:
        """Advance every track by one frame; ``det_scores`` is read where ``associated``."""
        s = self._s
        T = len(s)
        assoc = np.asarray(associated)
        det = np.asarray(det_scores, dtype=np.float64)
        if assoc.shape != (T,) or det.shape != (T,):
            raise ValueError(f"step: associated {assoc.shape} and det_scores {det.shape} must both be ({T},)")
        if assoc.dtype != bool:
            raise ValueError(f"step: associated must be a bool array, got {assoc.dtype}")
        alive = s.status != DEAD
        if np.any(assoc & ~alive):
            raise ValueError(f"step: rows {np.flatnonzero(assoc & ~alive).tolist()} are DEAD but associated")
        if not np.all(np.isfinite(det[assoc])):
            raise ValueError("step: det_scores must be finite where associated")
        self._frames += 1
        if self._use_numba:
            return self._step_compiled(assoc, det)
        lab = s.label
        kind = self._kind[lab]

        # counters
        age = s.age + alive
        hits = s.hits + assoc
        tsu = np.where(assoc, 0, s.time_since_update + alive)
        streak = np.where(assoc, s.streak + 1, np.where(alive, 0, s.streak))
        last_det = np.where(assoc, det, s.last_det)

        # DW, eq. 4 over the ring: the current frame goes to the next column
        self._col = (self._col + 1) % self._W
        w = assoc.astype(np.float64)
        s.hist[:, self._col] = w
        rot = self._rots[self._col]  # rot[k, c] = f_k(-lag(c)), lag(c) = (col-c) mod W
        if self._any_dw:
            # sum_i w_i f(i - t): each ring row against its class's rotated weights. A row-wise einsum, not
            # BLAS: a (T, W) x (W, C) gemm computes C columns to keep one, and BLAS threads contend.
            num = np.einsum("tw,tw->t", s.hist, rot[lab])
            den = self._cum[lab, np.minimum(age, self._W - 1)]  # sum_i f(i - t)
        a = self._exp_a[lab]
        exp_num = a * s.exp_num + w  # unbounded exp: N(t) = a N(t-1) + w_t
        exp_den = a * s.exp_den + 1.0  #               D(t) = a D(t-1) + 1
        with np.errstate(invalid="ignore", divide="ignore"):
            if not self._any_dw:
                dw = np.full(T, np.nan)  # unused: no DW class
            elif self._any_unbounded:
                dw = np.where(self._unbounded[lab], exp_num / exp_den, num / den)
            else:
                dw = num / den

        # confidence (CBMOT): decay, then fuse associated tracks with the detection
        if self._any_conf:
            c = s.score
            pred = np.clip(np.where(self._c_sub[lab], c - self._c_decay[lab], c * self._c_decay[lab]), 0.0, 1.0)
            fusion = self._c_fusion[lab]
            u, v = 1.0 - pred, 1.0 - det
            with np.errstate(invalid="ignore", divide="ignore"):
                par = np.where(u + v > 0, 1.0 - u * v / (u + v), 1.0)
            fused = np.select([fusion == 0, fusion == 1, fusion == 2], [1.0 - u * v, par, np.maximum(pred, det)], det)
            conf = np.where(assoc, np.clip(fused, 0.0, 1.0), pred)
            score = np.where(alive, np.where(kind == _K_DW, dw, np.where(kind == _K_CONF, conf, np.nan)), s.score)
        elif self._any_count:
            score = np.where(alive, np.where(kind == _K_DW, dw, np.nan), s.score)
        else:
            score = np.where(alive, dw, s.score)

        # transitions
        old = s.status
        hi, lo = self._hi[lab], self._lo[lab]
        aged = tsu >= self._max_age[lab]
        hits_ok = hits >= self._min_hits[lab]
        scored = kind != _K_COUNT
        low = scored & (score < lo)
        tent_miss = (kind == _K_COUNT) & (old == TENTATIVE) & ~assoc
        die = alive & (low | aged | tent_miss)
        up = hits_ok & np.where(scored, score >= hi, True)  # count: ACTIVE once hits >= min_hits, never demoted
        status = np.where(die, DEAD, np.where(alive, np.where(up, ACTIVE, TENTATIVE), old)).astype(np.int8)

        confirmed_before = s.confirmed
        ev_rows = [
            np.flatnonzero(alive & (status == ACTIVE) & ~confirmed_before),
            np.flatnonzero(alive & (old == ACTIVE) & (status == TENTATIVE)),
            np.flatnonzero(alive & (old == TENTATIVE) & (status == ACTIVE) & confirmed_before),
            np.flatnonzero(die),
        ]
        self._s = LifecycleState(lab, status, confirmed_before | (status == ACTIVE), hits, age, tsu, streak, score,
                                 last_det, s.hist, exp_num, exp_den, np.where(assoc, status == ACTIVE, s.active_at_hit))
        cause = np.where(low, _D_SCORE, np.where(aged, _D_AGE, _D_TENTATIVE))
        return self._events_of(ev_rows, cause)

    def _step_compiled(self, assoc: np.ndarray, det: np.ndarray) -> LifecycleEvents:
        """:meth:`step` (after its checks) in one compiled pass over the tracks (:func:`_k_step`): the same
        arithmetic per track; results equal the numpy step's (DW sums to rounding)."""
        s = self._s
        T = len(s)
        self._col = (self._col + 1) % self._W
        out_i = np.empty((5, T), np.int64)  # hits, age, tsu, streak, event kind (0: none)
        out_f = np.empty((4, T))  # score, last_det, exp_num, exp_den
        status = np.empty(T, np.int8)
        confirmed = np.empty(T, np.bool_)
        cause = np.empty(T, np.int8)
        _step_kernel()(s.label, s.status, s.confirmed, s.hits, s.age, s.time_since_update, s.streak, s.score,
                       s.last_det, s.hist, s.exp_num, s.exp_den, np.ascontiguousarray(assoc, np.bool_), det,
                       self._col, self._kind, self._hi, self._lo, self._min_hits, self._max_age, self._c_sub,
                       self._c_decay, self._c_fusion, self._unbounded, self._exp_a, self._rots[self._col], self._cum,
                       status, confirmed, out_i, out_f, cause)
        hits, age, tsu, streak, kind = out_i
        self._s = LifecycleState(s.label, status, confirmed, hits, age, tsu, streak, out_f[0], out_f[1], s.hist,
                                 out_f[2], out_f[3], np.where(assoc, status == ACTIVE, s.active_at_hit))
        rows = np.flatnonzero(kind)  # at most one event per track and frame (the kinds exclude each other)
        return self._events(rows, kind[rows].astype(np.int8), cause)

    def _events_of(self, ev_rows: list[np.ndarray], cause: np.ndarray) -> LifecycleEvents:
        """:meth:`_events` from the rows of each kind (CONFIRMED, DEMOTED, PROMOTED, DIED), ordered by row."""
        kinds_list = [CONFIRMED, DEMOTED, PROMOTED, DIED]
        rows = np.concatenate(ev_rows).astype(np.intp)
        kinds = np.concatenate([np.full(len(r), k, np.int8) for r, k in zip(ev_rows, kinds_list)])
        order = np.lexsort((kinds, rows))
        return self._events(rows[order], kinds[order], cause)

    def _events(self, rows: np.ndarray, kinds: np.ndarray, cause: np.ndarray) -> LifecycleEvents:
        """Events (rows ascending) with reasons; strings are built for event rows only, on first access."""
        if rows.size == 0:
            return LifecycleEvents.empty()
        s = self._s  # its arrays are replaced, never written, by later frames: safe to read later

        def reasons() -> tuple[str, ...]:
            cols = (rows.tolist(), kinds.tolist(), cause[rows].tolist(), s.label[rows].tolist(), s.score[rows].tolist(),
                    s.hits[rows].tolist(), s.time_since_update[rows].tolist())
            return tuple(self._reason_text(*v) for v in zip(*cols))

        return LifecycleEvents(rows, kinds, reasons)

    def _reason_text(self, r: int, k: int, cause: int, lab: int, sc: float, hits: int, tsu: int) -> str:
        """:meth:`_reason` from plain values (the event row's label, score, hits, time since update)."""
        kind = self._kind_l[lab]
        name = "DW" if kind == _K_DW else "confidence"
        hi, lo, mh = self._hi_l[lab], self._lo_l[lab], self._min_hits_l[lab]
        if k == DIED:
            if cause == _D_SCORE:
                return f"died: {name} {sc:.3f} < {'tentative' if kind == _K_DW else 'death'} {lo:.3f}"
            if cause == _D_AGE:
                return f"died: {tsu} frames unmatched >= max_age {self._max_age_l[lab]}"
            return f"died: unmatched while tentative (hits {hits} < min_hits {mh})"
        if k == DEMOTED:
            return f"demoted: {name} {sc:.3f} < active {hi:.3f}"
        if kind == _K_COUNT:
            return f"confirmed: hits {hits} >= min_hits {mh}"
        verb = "confirmed" if k == CONFIRMED else "promoted"
        return f"{verb}: {name} {sc:.3f} >= active {hi:.3f}, hits {hits} >= min_hits {mh}"

    def _reason(self, r: int, k: int, cause: int) -> str:
        s = self._s
        lab = int(s.label[r])
        return self._reason_text(r, k, cause, lab, float(s.score[r]), int(s.hits[r]), int(s.time_since_update[r]))


# ----------------------------------------------------------------------------- compiled step

_STEP_KERNEL: Callable | None = None


def _step_kernel() -> Callable:
    """:func:`_k_step`, compiled (or loaded from numba's on-disk cache) on first use."""
    global _STEP_KERNEL
    if _STEP_KERNEL is None:
        _STEP_KERNEL = backend.njit(_k_step)
    return _STEP_KERNEL


def _k_step(label, status, confirmed, hits, age, tsu, streak, score, last_det, hist, exp_num, exp_den, assoc, det,
            col, kind_c, hi_c, lo_c, min_hits_c, max_age_c, c_sub, c_decay, c_fusion, unbounded_c, exp_a_c, rot,
            cum, status_o, confirmed_o, out_i, out_f, cause_o):  # pragma: no cover - compiled
    """One frame of :meth:`LifecycleManager.step` per track, the numpy step's formulas in the same order:
    counters, the DW ring column ``col`` (written in place), eq. 4 (windowed: ``sum_c hist rot / cum``;
    unbounded exp: the recursion), the confidence decay and fusion, the transitions and their event
    (``out_i[4]``: the kind code, 0 for none), the death cause."""
    T = label.shape[0]
    W = hist.shape[1]
    for t in range(T):
        k = label[t]
        kind = kind_c[k]
        alive = status[t] != 2  # DEAD
        a_t = assoc[t]
        w = 1.0 if a_t else 0.0
        h = hits[t] + (1 if a_t else 0)
        g = age[t] + (1 if alive else 0)
        u_t = 0 if a_t else tsu[t] + (1 if alive else 0)
        out_i[0, t] = h
        out_i[1, t] = g
        out_i[2, t] = u_t
        out_i[3, t] = streak[t] + 1 if a_t else (0 if alive else streak[t])
        out_f[1, t] = det[t] if a_t else last_det[t]
        hist[t, col] = w
        a = exp_a_c[k]
        en = a * exp_num[t] + w
        ed = a * exp_den[t] + 1.0
        out_f[2, t] = en
        out_f[3, t] = ed
        if not alive:
            sc = score[t]
        elif kind == 0:  # DW
            if unbounded_c[k]:
                sc = en / ed
            else:
                num = 0.0
                for c in range(W):
                    num += hist[t, c] * rot[k, c]
                sc = num / cum[k, min(g, W - 1)]
        elif kind == 2:  # confidence
            c0 = score[t]
            pred = c0 - c_decay[k] if c_sub[k] else c0 * c_decay[k]
            pred = min(max(pred, 0.0), 1.0)
            if a_t:
                d = det[t]
                u = 1.0 - pred
                v = 1.0 - d
                fz = c_fusion[k]
                if fz == 0:
                    fused = 1.0 - u * v
                elif fz == 1:
                    fused = 1.0 - u * v / (u + v) if u + v > 0 else 1.0
                elif fz == 2:
                    fused = max(pred, d)
                else:
                    fused = d
                sc = min(max(fused, 0.0), 1.0)
            else:
                sc = pred
        else:  # count: no score
            sc = np.nan
        out_f[0, t] = sc
        old = status[t]
        scored = kind != 1
        low = scored and sc < lo_c[k]
        aged = u_t >= max_age_c[k]
        tent_miss = kind == 1 and old == 0 and not a_t
        die = alive and (low or aged or tent_miss)
        up = h >= min_hits_c[k] and (sc >= hi_c[k] if scored else True)
        if die:
            st = 2
        elif alive:
            st = 1 if up else 0
        else:
            st = old
        status_o[t] = st
        conf_before = confirmed[t]
        confirmed_o[t] = conf_before or st == 1
        ev = 0  # the event kind code (BORN = 0 never happens here): at most one, the conditions exclude each other
        if die:
            ev = 4  # DIED
        elif alive and st == 1 and not conf_before:
            ev = 1  # CONFIRMED
        elif alive and old == 1 and st == 0:
            ev = 2  # DEMOTED
        elif alive and old == 0 and st == 1 and conf_before:
            ev = 3  # PROMOTED
        out_i[4, t] = ev
        cause_o[t] = 0 if low else (1 if aged else 2)

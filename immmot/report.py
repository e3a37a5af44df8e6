"""FrameReport: the immutable record of one tracker step, consumed by every sink.

The viewer, the results writer and the benchmarks read only this; they never reach
into the tracker. All arrays are read-only snapshots (the tracker builds new arrays
each frame rather than writing into old ones).

Row conventions:

* ``det_*``: every raw detection of the frame, in input order (N rows).
* ``pred_*``: tracks alive at the start of the frame, after prediction (T rows).
* ``track_*``: tracks alive at the end of the frame, after update, births and
  deaths (T' rows). Dead tracks are gone; their last state is in ``died_*``.
* ``died_*``: tracks that died this frame; after a time gap (``time_gap``) the tracks
  the gap ended come first, with their state at the frame before the gap.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from immmot.frames import Frame

# detection drop reasons (preprocess.reason)
DET_KEPT, DET_SCORE_FILTER, DET_NMS, DET_INVALID = 0, 1, 2, 3
DET_REASON_NAMES: tuple[str, ...] = ("kept", "score_filter", "nms", "invalid")
"""Why each raw detection was kept or dropped (values equal immmot.stages.preprocess's KEPT / SCORE_FILTER / NMS)."""


@dataclass(frozen=True, slots=True)
class TimeGap:
    """A frame that follows the previous frame of its scene after more than ``stream.max_gap_s``.

    The tracker ends every track before such a frame (each with a "died" event whose reason is
    :meth:`death_reason`, its last state in ``died_*``) and tracks the frame as the first of its
    scene: nothing is predicted across the gap, track ids keep counting. The core only records it;
    the application prints :meth:`warning`."""

    scene: str
    index: int  # the frame after the gap
    token: str
    previous_index: int  # the frame before it
    gap_s: float  # seconds between the two
    limit_s: float  # stream.max_gap_s
    ended: int  # tracks ended by the gap

    def death_reason(self) -> str:
        """The reason text of the deaths the gap caused."""
        return (f"died: time gap of {self.gap_s:.3f} s before frame {self.index} > stream.max_gap_s "
                f"{self.limit_s:g} s (nothing is predicted across it)")

    def warning(self) -> str:
        """One line for the user."""
        return (f"warning: scene {self.scene}: frame {self.index} (token {self.token}) comes {self.gap_s:.3f} s "
                f"after frame {self.previous_index}, more than stream.max_gap_s = {self.limit_s:g} s: "
                f"{self.ended} tracks ended there and the scene starts again from that frame")


@dataclass(frozen=True, slots=True)
class StageMatches:
    """Matches of one association stage: ``pairs[:, 0]`` rows of ``pred_*``, ``pairs[:, 1]`` rows of ``det_*``.

    The costs of every pair the stage compared are kept sparse (``compared``, ``compared_cost``);
    :attr:`cost_matrix` builds the dense ``(T, N)`` matrix on access."""

    pairs: np.ndarray  # (K, 2) int64
    cost: np.ndarray  # (K,)
    compared: np.ndarray  # (P, 2) int64: (pred row, raw detection row) of every pair the stage compared
    compared_cost: np.ndarray  # (P,)
    shape: tuple[int, int]  # (T, N)

    @property
    def cost_matrix(self) -> np.ndarray:
        """(T, N) float: the cost of every compared pair, inf elsewhere (columns = raw detection rows)."""
        full = np.full(self.shape, np.inf)
        full[self.compared[:, 0], self.compared[:, 1]] = self.compared_cost
        return full


class Events:
    """Lifecycle events of the frame (one row per event): ``track_id (E,)``, ``kind`` ("born",
    "confirmed", "demoted", "promoted", "died") and ``reason`` texts. Kinds and texts may be given
    as functions, called on first access (most frames' are never read); a pickled or compared
    Events has them formatted."""

    __slots__ = ("track_id", "_kind", "_reason")

    def __init__(self, track_id: np.ndarray, kind: tuple[str, ...] | Callable[[], tuple[str, ...]],
                 reason: tuple[str, ...] | Callable[[], tuple[str, ...]]) -> None:
        self.track_id = track_id
        self._kind = kind
        self._reason = reason

    @property
    def kind(self) -> tuple[str, ...]:
        if callable(self._kind):
            self._kind = tuple(self._kind())
        return self._kind

    @property
    def reason(self) -> tuple[str, ...]:
        if callable(self._reason):
            self._reason = tuple(self._reason())
        return self._reason

    def __len__(self) -> int:
        return len(self.track_id)

    def __reduce__(self):
        return (Events, (self.track_id, self.kind, self.reason))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Events):
            return NotImplemented
        return (np.array_equal(self.track_id, other.track_id) and self.kind == other.kind
                and self.reason == other.reason)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Events(track_id={self.track_id!r}, kind={self.kind!r})"


@dataclass(frozen=True, slots=True)
class FrameReport:
    """Everything one ``Tracker.step`` decided, for sinks (viewer, results, benchmarks)."""

    frame: Frame
    model_names: tuple[str, ...]
    # -- preprocessing (N raw detections)
    det_score_raw: np.ndarray  # (N,)
    det_score: np.ndarray  # (N,) after DBSE (== raw when DBSE is off for the class)
    det_reason: np.ndarray  # (N,) int8: DET_KEPT / DET_SCORE_FILTER / DET_NMS / DET_INVALID
    # -- prediction (T tracks alive before the update)
    pred_id: np.ndarray  # (T,)
    pred_label: np.ndarray  # (T,)
    pred_box: np.ndarray  # (T, 7) fused prediction
    pred_model_box: np.ndarray  # (T, M, 7) per-model predictions
    pred_velocity: np.ndarray  # (T, 2) fused
    mu_prior: np.ndarray  # (T, M) predicted model probabilities c_bar
    model_mask: np.ndarray  # (T, M) bool: models enabled for the track's class
    # -- association
    stage1: StageMatches
    stage2: StageMatches
    # -- update (rows of pred_*)
    matched_det: np.ndarray  # (T,) raw detection row matched to each predicted track, -1 if none
    match_stage: np.ndarray  # (T,) 1 or 2, 0 if unmatched
    loglik: np.ndarray  # (T, M) per-model log-likelihood of the matched detection (nan if unmatched)
    mu_post: np.ndarray  # (T, M) model probabilities after the update (== mu_prior when unmatched)
    # -- tracks after the frame (T' rows)
    track_id: np.ndarray  # (T',)
    track_label: np.ndarray
    track_box: np.ndarray  # (T', 7) fused posterior
    track_velocity: np.ndarray  # (T', 2)
    track_mu: np.ndarray  # (T', M)
    track_status: np.ndarray  # (T',) int8 lifecycle status
    track_score: np.ndarray  # (T',) lifecycle score (DW score / confidence; nan for count-based)
    track_output: np.ndarray  # (T',) bool: reported in the results this frame
    track_output_score: np.ndarray  # (T',)
    track_output_coasted: np.ndarray  # (T',) bool: reported without a detection this frame (the box is the prediction)
    track_output_early: np.ndarray  # (T',) bool: reported by the early rule only (report_first_frames / report_score)
    track_age: np.ndarray  # (T',) frames since birth
    track_time_since_update: np.ndarray  # (T',)
    track_det: np.ndarray  # (T',) raw detection row that updated (or created) the track this frame, -1 if none
    status_names: tuple[str, ...]
    # -- tracks that died this frame (their last state)
    died_id: np.ndarray
    died_label: np.ndarray
    died_box: np.ndarray
    events: Events
    timings_ms: dict[str, float] = field(default_factory=dict)
    thresholds: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Per class (active, tentative) lifecycle score thresholds, for plotting (DW / confidence classes)."""
    time_gap: TimeGap | None = None
    """Set when this frame came after a gap longer than ``stream.max_gap_s``: every track of the scene
    ended before it (their deaths are in ``died_*`` and ``events``) and the frame was tracked as the
    scene's first (``pred_*`` empty)."""

    @property
    def n_live(self) -> int:
        return len(self.track_id)

    def outputs(self) -> np.ndarray:
        """Rows of ``track_*`` reported in the results this frame (coasted and early rows included: the
        results writers report all of them, with ``track_output_score``)."""
        return np.flatnonzero(self.track_output)

"""Running the tracker over a stream of frames, feeding sinks.

A sink is anything with ``on_frame(report)`` and ``close()`` (the Rerun logger of
``viewer/`` is one). The core never knows which sinks are attached.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Iterable, Protocol

from immmot.config.tree import TrackerConfig
from immmot.frames import Frame
from immmot.report import FrameReport
from immmot.tracker import Tracker


class Sink(Protocol):
    def on_frame(self, report: FrameReport) -> None: ...

    def close(self) -> None: ...


class Progress:
    """A one-line progress display on stderr (only on a terminal)."""

    def __init__(self, total_frames: int | None, enabled: bool | None = None) -> None:
        self.total = total_frames
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.frames = 0
        self.scenes = 0
        self._scene: str | None = None
        self._last = 0.0
        self.t0 = time.perf_counter()

    def update(self, frame: Frame) -> None:
        self.advance(1, frame.scene)

    def advance(self, frames: int, scene: str, *, new_scene: bool | None = None) -> None:
        """``frames`` more frames tracked, the last of them of ``scene`` (a new scene when it differs from
        the previous call's, unless ``new_scene`` says; scene-parallel runs say)."""
        self.frames += frames
        if new_scene if new_scene is not None else scene != self._scene:
            self.scenes += 1
        self._scene = scene
        now = time.perf_counter()
        if self.enabled and (now - self._last > 0.2 or self.frames == self.total):
            self._last = now
            tot = f"/{self.total}" if self.total else ""
            sys.stderr.write(f"\r  frames {self.frames}{tot}  scenes {self.scenes}  ({self._scene})\033[K")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


@dataclass
class RunStats:
    frames: int = 0
    scenes: int = 0
    seconds_total: float = 0.0
    seconds_tracking: float = 0.0  # inside Tracker.step only
    seconds_sinks: float = 0.0
    stage_ms: dict[str, float] = field(default_factory=dict)
    first_id: int = 0  # the id of the run's first track
    next_id: int = 0  # the id the next track would have got: next_id - first_id tracks were born

    def add(self, other: RunStats) -> None:
        """Counts and times of ``other`` (a run over other scenes) added to these; ids and wall time left alone."""
        self.frames += other.frames
        self.scenes += other.scenes
        self.seconds_tracking += other.seconds_tracking
        self.seconds_sinks += other.seconds_sinks
        for k, v in other.stage_ms.items():
            self.stage_ms[k] = self.stage_ms.get(k, 0.0) + v

    @property
    def fps(self) -> float:
        return self.frames / self.seconds_total if self.seconds_total > 0 else float("nan")

    @property
    def fps_tracking(self) -> float:
        return self.frames / self.seconds_tracking if self.seconds_tracking > 0 else float("nan")


def run_tracker(frames: Iterable[Frame], cfg: TrackerConfig, sinks: list[Sink], *,
                progress: Progress | None = None, first_id: int = 0) -> RunStats:
    """Track every frame, hand each report to every sink; sinks are closed even on errors.
    ``first_id``: the id of the first track born (:class:`immmot.tracker.Tracker`)."""
    tracker = Tracker(cfg, first_id=first_id)
    st = RunStats(first_id=first_id, next_id=first_id)
    scenes: set[str] = set()
    t0 = time.perf_counter()
    try:
        for frame in frames:
            a = time.perf_counter()
            report = tracker.step(frame)
            b = time.perf_counter()
            for s in sinks:
                s.on_frame(report)
            st.seconds_sinks += time.perf_counter() - b
            st.seconds_tracking += b - a
            st.frames += 1
            scenes.add(frame.scene)
            for k, v in report.timings_ms.items():
                st.stage_ms[k] = st.stage_ms.get(k, 0.0) + v
            if progress is not None:
                progress.update(frame)
    finally:
        st.next_id = tracker.next_id
        for s in sinks:
            s.close()
        if progress is not None:
            progress.close()
    st.scenes = len(scenes)
    st.seconds_total = time.perf_counter() - t0
    return st

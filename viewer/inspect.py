"""From an error in a recording to its cause: ``immmot inspect`` and ``immmot explain``.

A recording's error index (the ``errors`` entity, see :mod:`viewer.entities`) lists every
id switch, false-positive run, missed-object run and death of a track that had matched
ground truth, each with its frame, tracks, ground-truth token and place. This module reads
that index, the per-track series and stories back from a ``.rrd`` (and from its per-track
file ``<name>.tracks.rrd`` when the recording was written in two: one recording id, which
every viewer given both files merges), picks the frame of interest (:func:`select`) and
builds an *inspector blueprint* for it::

    +---------------------+---------------------------------+---------------------------------+
    |                     | track before (an id switch)     | track after / the track         |
    |  3D world, the eye  |  IMM probabilities | DW score   |  IMM probabilities | DW score   |
    |  25 m from the      |  detection score | log-lik.     |  detection score | log-lik.     |
    |  event, 20 m up     |  story                          |  story                          |
    +---------------------+---------------------------------+---------------------------------+
    |  errors and events (text log)                                                           |
    +-----------------------------------------------------------------------------------------+

Every per-track view names exactly one entity of its track (``+ $origin``); a series one
track of a pair lacks keeps its place, titled "(not recorded)". The time series show
``WINDOW`` frames either side of the time cursor, their y range leaving room above the data
for the legend (top left), so that the legend covers no data point.

The time cursor: a blueprint has none, and the 0.41 web viewer ignores ``#when=`` for a
recording loaded over HTTP, so the time panel plays a loop of the one-frame selection
[N, N + 1] fast enough that every step overshoots it: the cursor runs to N and stays there
until the user pauses (:func:`_time_panel`). A native viewer is driven directly instead
(:func:`drive_viewer`: ``ViewerClient.open`` recording and blueprint, then ``set_time``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

from immmot.errors import InputError
from viewer import entities as E
from viewer._common import KEY_FRAME_HZ, recording_files

WINDOW = 20  # frames shown either side of the time cursor in the time series (as in the default layout)
EYE_DISTANCE_M = 25.0  # horizontal distance of the 3D eye from the event
EYE_HEIGHT_M = 20.0  # height of the 3D eye above the event
PLOT_PX = 190.0  # height of a plot's data area in a 1000-pixel-high page (three rows of plots), measured
LEGEND_ROW_PX, LEGEND_PAD_PX = 23.0, 18.0  # the legend's height per series and its margins, measured

# the per-track series of the inspector, in order: (entity leaf, title, unit-range series)
TRACK_SERIES: tuple[tuple[str, str, bool], ...] = (
    ("imm", "IMM probabilities", True),
    ("dw", "DW score, thresholds", True),
    ("det_score", "detection score", True),
    ("loglik", "log-likelihood", False),
    ("gt", "distance to GT (m)", False),  # not in the documented tree: shown when a recording has it
)


# ----------------------------------------------------------------------------- reading a recording


@dataclass(frozen=True)
class ErrorEvent:
    """One row of the error index (fields of :data:`viewer.entities.ERROR_FIELDS`)."""

    frame: int
    kind: str
    track: int
    other_track: int
    gt: str
    last_frame: int
    x: float
    y: float
    scene: str
    text: str = ""
    level: str = ""

    def involves(self, track: int) -> bool:
        """The event's track, or for an id switch also the track the object had before."""
        return track >= 0 and (self.track == track or (self.kind == "idsw" and self.other_track == track))

    @property
    def frames(self) -> str:
        return f"frame {self.frame}" if self.last_frame <= self.frame else f"frames {self.frame}-{self.last_frame}"


@dataclass
class Series:
    """A per-track entity's temporal rows: frames and their scalar values (one list per row)."""

    frames: list[int] = field(default_factory=list)
    values: list[list[float]] = field(default_factory=list)

    def value_range(self) -> tuple[float, float] | None:
        vals = [v for row in self.values for v in row if v is not None and math.isfinite(v)]
        return (min(vals), max(vals)) if vals else None


@dataclass
class RecordingIndex:
    """What ``inspect`` and ``explain`` need from one recording, read in one pass."""

    path: Path
    application_id: str
    has_error_index: bool
    errors: list[ErrorEvent]
    track_paths: dict[int, str]  # track id -> its entity path under tracks/ (as written)
    series: dict[str, Series]  # entity path (no leading '/') -> rows
    stories: dict[int, str]
    ego: dict[int, tuple[float, float, float]]  # frame -> ego translation (global frame)
    frame_rate: float = KEY_FRAME_HZ  # frames per second of the source (from the ``time`` timeline)
    files: tuple[Path, ...] = ()  # the recording, then its per-track file if it has one

    @property
    def series_files(self) -> tuple[Path, ...]:
        """The files beside the recording that hold part of it (the per-track series and stories)."""
        return self.files[1:]

    def tracks(self) -> list[int]:
        """Every track the recording knows: with per-track entities, or named by an error event."""
        ids = set(self.track_paths) | {e.track for e in self.errors if e.track >= 0}
        ids |= {e.other_track for e in self.errors if e.other_track >= 0}
        return sorted(ids)

    def path_of(self, track: int, leaf: str) -> str:
        return f"{self.track_paths.get(track, E.track_path(track))}/{leaf}"

    def track_frames(self, track: int) -> tuple[int, int] | None:
        """First and last frame of the track's series (None: it has none)."""
        frames = [f for leaf, _, _ in TRACK_SERIES for f in self.series.get(self.path_of(track, leaf), Series()).frames]
        return (min(frames), max(frames)) if frames else None

    def events_of(self, track: int) -> list[ErrorEvent]:
        return [e for e in self.errors if e.involves(track)]


def _field(batch: Any, name: str) -> str | None:
    """The column of a record batch holding component ``name`` (AnyValues: the bare name)."""
    for col in batch.schema.names:
        if col == name or (col.endswith(":" + name) and not col.startswith("TextLog:")):
            return col
    return None


def _or(v: Any, default: Any) -> Any:
    return default if v is None else v


def _first(v: Any) -> Any:
    return (v[0] if v else None) if isinstance(v, list) else v


def _column(batch: Any, name: str) -> list[Any]:
    col = _field(batch, name)
    return [_first(v) for v in batch.column(col).to_pylist()] if col else [None] * batch.num_rows


def _check_path(path: str | Path) -> Path:
    from viewer.app import check_rerun_file

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: a folder; give one recording (.rrd) of it (one per scene)")
    return check_rerun_file(p)


def read_index(path: str | Path) -> RecordingIndex:
    """Read the error index, every per-track entity and the ego path of a recording (and of its
    per-track file, when it has one)."""
    from rerun.chunk import RrdReader

    p = _check_path(path)
    files = recording_files(p)
    chunks: list[Any] = []
    app_id = ""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # files without a footer warn "legacy format"
        for f in files:
            try:
                reader = RrdReader(f)
                recs = reader.recordings()
                if not recs:
                    raise InputError(f"{f}: holds no recording")
                app_id = app_id or recs[0].application_id
                chunks += reader.stream(store=recs[0]).filter(
                    content=["/" + E.ERRORS, f"/{E.TRACKS}/**", "/" + E.EGO]).to_chunks()
            except InputError:
                raise
            except Exception as exc:  # noqa: BLE001 - the reader's errors are not typed
                raise InputError(f"{f}: not a readable recording ({exc})") from None
    errors: list[tuple[int, int, ErrorEvent]] = []
    track_paths: dict[int, str] = {}
    series: dict[str, Series] = {}
    stories: dict[int, str] = {}
    ego: dict[int, tuple[float, float, float]] = {}
    times: dict[int, Any] = {}
    has_errors = False
    for n, c in enumerate(chunks):
        entity = c.entity_path.strip("/")
        b = c.to_record_batch()
        frames = b.column(E.TIMELINE_FRAME).to_pylist() if E.TIMELINE_FRAME in b.schema.names else None
        if entity == E.ERRORS:
            has_errors = True
            if frames is None:
                continue
            cols = {f: _column(b, f) for f in E.ERROR_FIELDS}
            texts, levels = _column(b, "TextLog:text"), _column(b, "TextLog:level")
            for i, fr in enumerate(frames):
                row = {f: cols[f][i] for f in E.ERROR_FIELDS}
                ev = ErrorEvent(frame=int(fr), kind=str(_or(row["kind"], "")), track=int(_or(row["track"], -1)),
                                other_track=int(_or(row["other_track"], -1)), gt=str(_or(row["gt"], "")),
                                last_frame=int(_or(row["last_frame"], fr)), x=float(_or(row["x"], math.nan)),
                                y=float(_or(row["y"], math.nan)), scene=str(_or(row["scene"], "")),
                                text=str(_or(texts[i], "")), level=str(_or(levels[i], "")))
                errors.append((ev.frame, n * 1_000_000 + i, ev))
        elif entity == E.EGO:
            col = _field(b, "Transform3D:translation")
            if frames is not None and E.TIMELINE_TIME in b.schema.names:
                times.update(zip(frames, b.column(E.TIMELINE_TIME).to_pylist()))
            if frames is not None and col:
                for fr, t in zip(frames, b.column(col).to_pylist()):
                    t = _first(t) if t and isinstance(t[0], list) else t
                    if t:
                        ego[int(fr)] = (float(t[0]), float(t[1]), float(t[2]))
        else:
            tid = E.track_id_of(entity)
            if tid is None:
                continue
            parts = entity.split("/")
            track_paths.setdefault(tid, "/".join(parts[:2]))
            if entity.endswith("/story"):
                text = _column(b, "TextDocument:text")
                if text and text[-1]:
                    stories[tid] = str(text[-1])
            elif frames is not None:
                col = _field(b, "Scalars:scalars")
                if col:
                    s = series.setdefault(entity, Series())
                    for fr, v in zip(frames, b.column(col).to_pylist()):
                        s.frames.append(int(fr))
                        s.values.append(list(v) if v is not None else [])
    for s in series.values():  # chunks may arrive in any order
        order = sorted(range(len(s.frames)), key=s.frames.__getitem__)
        s.frames = [s.frames[i] for i in order]
        s.values = [s.values[i] for i in order]
    return RecordingIndex(path=p, application_id=app_id, has_error_index=has_errors,
                          errors=[e for _, _, e in sorted(errors, key=lambda t: (t[0], t[1]))],
                          track_paths=track_paths, series=series, stories=stories, ego=ego,
                          frame_rate=_frame_rate(times), files=files)


def _frame_rate(times: dict[int, Any]) -> float:
    """Frames per second from the ``time`` of consecutive frames (median; KEY_FRAME_HZ if unknown)."""
    steps = []
    for f in sorted(times):
        a, b = times.get(f), times.get(f + 1)
        if a is not None and b is not None:
            dt = (b - a).total_seconds() if hasattr(b - a, "total_seconds") else float(b - a) * 1e-9
            if dt > 0:
                steps.append(dt)
    if not steps:
        return KEY_FRAME_HZ
    steps.sort()
    return round(1.0 / steps[len(steps) // 2], 3)


# ----------------------------------------------------------------------------- choosing what to show


@dataclass(frozen=True)
class Target:
    """What the inspector shows: a frame, the track(s), the event (if any) and where to look."""

    frame: int
    track: int | None  # None: an event without a track (a missed object)
    other_track: int | None  # an id switch: the track the object had before
    event: ErrorEvent | None
    look_at: tuple[float, float] | None  # global x, y
    ordinal: int = 0  # 0-based position among the matching events
    matching: int = 0  # how many events matched the request
    unplotted: tuple[int, ...] = ()  # tracks named by the event that have no per-track entities

    @property
    def tracks(self) -> tuple[int, ...]:
        """The tracks whose series are shown, left to right (an id switch: before, after)."""
        return tuple(t for t in (self.other_track, self.track) if t is not None and t not in self.unplotted)


def id_ranges(ids: Iterable[int], max_runs: int = 6) -> str:
    """``1-12, 15, 17-40`` (or ``1 to 340 with gaps`` when that gets long)."""
    s = sorted(set(ids))
    if not s:
        return "none"
    runs: list[list[int]] = []
    for i in s:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    if len(runs) > max_runs:
        return f"{s[0]} to {s[-1]} with gaps"
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def _counts(events: Sequence[ErrorEvent]) -> str:
    n: dict[str, int] = {}
    for e in events:
        n[e.kind] = n.get(e.kind, 0) + 1
    return ", ".join(f"{k} {n[k]}" for k in (*E.ERROR_KINDS, *sorted(set(n) - set(E.ERROR_KINDS))) if k in n)


def select(index: RecordingIndex, *, track: int | None = None, kind: str | None = None,
           nth: int | None = None) -> Target:
    """The frame of interest (see ``immmot inspect --help``); InputError names what was asked.

    ``kind``: the events of that kind (of ``track`` if given: an id switch counts for both of
    its tracks); no ``kind``: every error event (of ``track`` if given). ``nth`` (0-based,
    default 0) picks among them in frame order. ``track`` alone, without error events: the
    track's first frame.
    """
    rec = index.path
    if kind is not None and kind not in E.ERROR_KINDS:
        raise InputError(f"{rec}: --event {kind}: not an event kind (kinds: {', '.join(E.ERROR_KINDS)})")
    if nth is not None and nth < 0:
        raise InputError(f"{rec}: --next {nth}: must be 0 or more (0 is the first event)")
    if track is not None and track not in index.tracks():
        known = index.tracks()
        raise InputError(f"{rec}: no track {track} (the recording has {len(known)} tracks: {id_ranges(known)})")
    if (kind is not None or nth is not None or track is None) and not index.has_error_index:
        raise InputError(f"{rec}: holds no error index (`{E.ERRORS}`: recorded without ground truth, "
                         f"or by an older immmot)")
    events = index.errors if track is None else index.events_of(track)
    if kind is not None:
        events = [e for e in events if e.kind == kind]
    of = f" of track {track}" if track is not None else ""
    what = f"{kind} event" if kind else "error event"
    if track is not None and not events and kind is None and nth is None:  # no errors: its first frame
        span = index.track_frames(track)
        first = span[0] if span else 0
        return Target(frame=first, track=track, other_track=None, event=None,
                      look_at=_track_position(index, track, first),
                      unplotted=() if track in index.track_paths else (track,))
    if not events:
        have = _counts(index.events_of(track) if track is not None else index.errors) or "no events"
        if kind == "fn" and track is not None:
            raise InputError(f"{rec}: no fn event of track {track}: a missed object has no track "
                             f"(drop --track; track {track}'s events: {have})")
        where = f"track {track}'s events" if track is not None else "the error index holds"
        raise InputError(f"{rec}: no {what}{of} ({where}: {have})")
    k = 0 if nth is None else nth
    if k >= len(events):
        raise InputError(f"{rec}: --next {k}: there {'is' if len(events) == 1 else 'are'} {len(events)} "
                         f"{what}{'' if len(events) == 1 else 's'}{of} (--next 0 to {len(events) - 1})")
    ev = events[k]
    shown = ev.track if ev.track >= 0 else None
    if track is not None and ev.kind != "idsw":
        shown = track
    other = ev.other_track if ev.kind == "idsw" and ev.other_track >= 0 and ev.other_track != shown else None
    look = (ev.x, ev.y) if math.isfinite(ev.x) and math.isfinite(ev.y) else None
    if look is None and shown is not None:
        look = _track_position(index, shown, ev.frame)
    unplotted = tuple(t for t in (other, shown) if t is not None and t not in index.track_paths)
    return Target(frame=ev.frame, track=shown, other_track=other, event=ev, look_at=look, ordinal=k,
                  matching=len(events), unplotted=unplotted)


def _track_position(index: RecordingIndex, track: int, frame: int) -> tuple[float, float] | None:
    """Where a track was at a frame: read from the 3D track boxes (labelled by id)."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            chunks = RrdReader(index.path).stream().filter(
                content=["/" + E.TRACKS_3D, "/" + E.TRACKS_UNREPORTED], is_static=False).to_chunks()
        except Exception:  # noqa: BLE001 - then the eye falls back to the ego
            chunks = []
    best: tuple[int, tuple[float, float]] | None = None
    for c in chunks:
        b = c.to_record_batch()
        cc, lc = _field(b, "Boxes3D:centers"), _field(b, "Boxes3D:labels")
        if E.TIMELINE_FRAME not in b.schema.names or not cc or not lc:
            continue
        for fr, centers, labels in zip(b.column(E.TIMELINE_FRAME).to_pylist(), b.column(cc).to_pylist(),
                                       b.column(lc).to_pylist()):
            for ctr, lab in zip(centers or [], labels or []):
                if lab and lab.split()[0] == str(track) and (best is None or abs(fr - frame) < abs(best[0] - frame)):
                    best = (int(fr), (float(ctr[0]), float(ctr[1])))
    if best is not None:
        return best[1]
    if index.ego:
        f = min(index.ego, key=lambda g: abs(g - frame))
        return index.ego[f][:2]
    return None


def describe(target: Target) -> str:
    """One line: what the inspector shows."""
    ev, t = target.event, target.track
    missing = (f" (track{'s' if len(target.unplotted) > 1 else ''} "
               f"{' and '.join(map(str, target.unplotted))}: no plots in the recording)" if target.unplotted else "")
    if ev is None:
        return f"track {t} has no error events; showing its first frame {target.frame}{missing}"
    gt = ev.gt[:8]
    if ev.kind == "idsw":
        what = (f"id switch at frame {ev.frame}: ground truth {gt} was track {ev.other_track}, is now track "
                f"{ev.track}")
    elif ev.kind == "fp":
        what = f"false positive at {ev.frames}: track {ev.track} matched no ground truth"
    elif ev.kind == "fn":
        what = f"missed object at {ev.frames}: ground truth {gt} matched no reported track"
    elif ev.kind == "death":
        what = f"death at frame {ev.frame}: track {ev.track}, which had matched ground truth {gt}, died"
    else:
        what = f"{ev.kind} at {ev.frames}: track {ev.track}"
    if ev.scene:
        what += f" (scene {ev.scene})"
    shown = target.tracks
    if len(shown) == 2:
        showing = f"showing track {shown[1]}, and track {shown[0]} beside it"
    elif shown:
        showing = f"showing track {shown[0]}"
    else:
        showing = f"showing frame {target.frame} at the {'object' if ev.kind == 'fn' else 'place'}"
    showing += missing
    if target.matching > 1:
        last = target.ordinal == target.matching - 1
        showing += (f" [--next {target.ordinal} of 0-{target.matching - 1}"
                    + ("]" if last else f"; --next {target.ordinal + 1} for the next]"))
    return f"{what}; {showing}"


# ----------------------------------------------------------------------------- the blueprint


def _y_range(index: RecordingIndex, entity: str, unit: bool) -> tuple[float, float] | None:
    """A y range holding the data in its lower part and the legend (top left) above it.

    The legend is ``LEGEND_PAD_PX + LEGEND_ROW_PX`` per series tall; in a plot of
    ``PLOT_PX`` the data keep below it. None: no data to size the range on.
    """
    s = index.series.get(entity, Series())
    r = s.value_range()
    if r is None and not unit:
        return None
    lo, hi = (0.0, 1.0) if unit else (min(r[0], 0.0) if r[0] >= 0.0 else r[0], r[1])
    if unit and r is not None:
        lo, hi = min(lo, r[0]), max(hi, r[1])
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    rows = max((len(v) for v in s.values), default=1)
    share = min((LEGEND_PAD_PX + LEGEND_ROW_PX * rows) / PLOT_PX, 0.8)  # of the plot's height, from the top
    data = 1.04 * span  # the data and a small margin below them
    return (lo - 0.04 * span, hi + data * share / (1.0 - share))


def _series_view(index: RecordingIndex, track: int, leaf: str, title: str, unit: bool, rrb: Any, rr: Any) -> Any:
    entity = index.path_of(track, leaf)
    yr = _y_range(index, entity, unit)
    from viewer.blueprint import cursor_window

    window = cursor_window(WINDOW, link="Independent")
    missing = "" if entity in index.series else " (not recorded)"
    return rrb.TimeSeriesView(
        origin="/" + entity, contents=["+ $origin"], name=f"{track}: {title}{missing}", axis_x=window,
        axis_y=rrb.ScalarAxis(range=yr, zoom_lock=False) if yr else None,
        plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True))


def shown_series(index: RecordingIndex, tracks: Sequence[int]) -> list[tuple[str, str, bool]]:
    """The series of :data:`TRACK_SERIES` that any of ``tracks`` has (the same rows for each, side by side)."""
    return [s for s in TRACK_SERIES if any(index.path_of(t, s[0]) in index.series for t in tracks)]


def _track_block(index: RecordingIndex, track: int, series: Sequence[tuple[str, str, bool]], rrb: Any,
                 rr: Any) -> Any:
    """One track's series and its story, two views a row."""
    views = [_series_view(index, track, leaf, title, unit, rrb, rr) for leaf, title, unit in series]
    views.append(rrb.TextDocumentView(origin="/" + index.path_of(track, "story"), contents=["+ $origin"],
                                      name=f"{track}: story"))
    rows = [rrb.Horizontal(*views[i:i + 2]) for i in range(0, len(views), 2)]
    return rrb.Vertical(*rows, name=f"track {track}")


def eye_position(look_at: tuple[float, float], z: float,
                 from_xy: tuple[float, float] | None) -> tuple[float, float, float]:
    """The 3D eye: EYE_DISTANCE_M from ``look_at`` on the side of ``from_xy`` (the ego), EYE_HEIGHT_M up."""
    dx, dy = (from_xy[0] - look_at[0], from_xy[1] - look_at[1]) if from_xy else (-1.0, 0.0)
    n = math.hypot(dx, dy)
    dx, dy = (dx / n, dy / n) if n > 1.0 else (-1.0, 0.0)
    return (look_at[0] + EYE_DISTANCE_M * dx, look_at[1] + EYE_DISTANCE_M * dy, z + EYE_HEIGHT_M)


def inspector_blueprint(index: RecordingIndex, target: Target) -> Any:
    """The inspector layout of the module docstring for ``target`` (an ``rrb.Blueprint``)."""
    import rerun as rr
    import rerun.blueprint as rrb

    eye = None
    if target.look_at is not None:
        ego = index.ego[min(index.ego, key=lambda g: abs(g - target.frame))] if index.ego else None
        z = ego[2] if ego else 0.0
        eye = rrb.EyeControls3D(kind="Orbital", position=eye_position(target.look_at, z, ego[:2] if ego else None),
                                look_target=(target.look_at[0], target.look_at[1], z), eye_up=(0.0, 0.0, 1.0))
    else:
        eye = rrb.EyeControls3D(tracking_entity="/" + E.EGO)
    from viewer.blueprint import HIDDEN_BY_DEFAULT

    world = rrb.Spatial3DView(origin="/" + E.WORLD, name="3D world (global frame)", eye_controls=eye,
                              overrides={"/" + p: rrb.EntityBehavior(visible=False) for p in HIDDEN_BY_DEFAULT})
    series = shown_series(index, target.tracks)
    columns = [_track_block(index, t, series, rrb, rr) for t in target.tracks]
    right = columns[0] if len(columns) == 1 else rrb.Horizontal(*columns, name="before | after")
    logs = rrb.TextLogView(origin="/", contents=[f"+ /{E.ERRORS}", f"+ /{E.EVENTS}"], name="errors and events")
    top = rrb.Horizontal(world, right, column_shares=[1.0, 1.4 * len(columns)]) if columns else world
    return rrb.Blueprint(
        rrb.Vertical(top, logs, row_shares=[4.0, 1.0]),
        _time_panel(index, target, rrb),
        collapse_panels=True,
        auto_layout=False, auto_views=False,
    )


def pin_speed(frame: int, fps: float) -> float:
    """Playback speed that carries the cursor from frame 0 past ``frame`` + 1 within one viewer step (<= 0.1 s)."""
    return float(max(10, math.ceil((frame + 2) / (0.1 * max(fps, 1e-3)))))


def _time_panel(index: RecordingIndex, target: Target, rrb: Any) -> Any:
    """The time panel on ``frame``, its cursor held at the target frame N.

    The web viewer (0.41) ignores a ``#when=`` fragment for recordings loaded over HTTP, and a
    blueprint has no time cursor; what it has is a loop: playing, looping the selection
    [N, N + 1], each step of the cursor past N + 1 goes back to N, so the cursor runs to N
    and stays there (a zero-length selection would be dropped by the viewer's time panel).
    The speed makes the run from frame 0 take one step. Pausing (Space) leaves it at N.
    """
    from rerun.blueprint.components import AbsoluteTimeRange

    n = int(target.frame)
    return rrb.TimePanel(timeline=E.TIMELINE_FRAME, fps=index.frame_rate, state="collapsed",
                         play_state="playing", loop_mode="selection", time_selection=AbsoluteTimeRange(n, n + 1),
                         playback_speed=pin_speed(n, index.frame_rate))


def save_blueprint(index: RecordingIndex, target: Target, path: str | Path) -> Path:
    """Write the inspector blueprint of ``target`` to ``path`` (a ``.rbl``) for the recording's application."""
    p = Path(path)
    if p.suffix != ".rbl":
        raise InputError(f"{p}: a blueprint file must end in .rbl")
    p.parent.mkdir(parents=True, exist_ok=True)
    inspector_blueprint(index, target).save(index.application_id, str(p))
    return p


# ----------------------------------------------------------------------------- showing it


class ViewerLike(Protocol):
    """What :func:`drive_viewer` needs of :class:`rerun.experimental.ViewerClient`."""

    def open(self, urls: str | Sequence[str], *, navigate: bool = True) -> Any: ...

    def set_time(self, timeline: str | None = None, *, sequence: int | None = None,
                 play_state: Any = None, recording: Any = None) -> None: ...

    def get_state(self) -> Any: ...


def drive_viewer(client: ViewerLike, recording: Path | Sequence[Path], blueprint: Path, frame: int, *,
                 wait_s: float = 60.0) -> bool:
    """A native viewer: open the recording (its files) and the blueprint, then put the time cursor on ``frame``.

    Returns whether the viewer reported everything loaded (within ``wait_s``).
    """
    import time

    files = [recording] if isinstance(recording, (str, Path)) else list(recording)
    res = client.open([str(Path(f).resolve()) for f in files] + [str(Path(blueprint).resolve())])
    stores = list(getattr(res, "store_ids", None) or [])
    deadline = time.monotonic() + wait_s
    state = res
    while getattr(state, "loading", None) and time.monotonic() < deadline:
        time.sleep(0.5)
        state = client.get_state()
    client.set_time(E.TIMELINE_FRAME, sequence=int(frame), play_state="paused",
                    recording=stores[0] if stores else None)
    return not getattr(state, "loading", None)


def show(index: RecordingIndex, target: Target, *, web: bool = False, connect: str | None = None,
         web_port: int = 9090, data_port: int = 9091, open_browser: bool = True,
         out: Callable[[str], None] = print, client_factory: Callable[..., ViewerLike] | None = None) -> int:
    """Open the recording with the inspector blueprint at the target's frame; returns an exit code.

    ``connect``: a running native viewer; ``web`` (or no display): the web viewer on localhost,
    served until Ctrl-C; else a native viewer spawned for it. ``client_factory(url | None)``
    replaces :class:`rerun.experimental.ViewerClient` (``connect`` / ``spawn``).
    """
    import shutil
    import tempfile

    from viewer.app import has_display, recordings_of, rerun_binary, serve_web

    tmp = Path(tempfile.mkdtemp(prefix="immmot-inspect-"))
    keep = False
    try:
        label = "-".join(map(str, target.tracks)) or f"frame{target.frame}"
        rbl = save_blueprint(index, target, tmp / f"{index.path.stem}-inspect-{label}.rbl")
        if connect is None and (web or not has_display()):
            served = {f.resolve() for f in recordings_of(index.path)}
            extra = [f for f in index.series_files if f.resolve() not in served] + [rbl]
            return serve_web(index.path, web_port=web_port, data_port=data_port, open_browser=open_browser,
                             out=out, extra_files=extra, when=(E.TIMELINE_FRAME, target.frame))
        if client_factory is None:
            from rerun.experimental import ViewerClient

            def client_factory(url: str | None) -> ViewerLike:
                return ViewerClient.connect(url) if url else ViewerClient.spawn(executable_path=rerun_binary())
        if connect is not None:
            from viewer.logger import check_listening, grpc_url

            url = grpc_url(connect)
            check_listening(url)
            client = client_factory(url)
            where = f"the viewer at {url}"
        else:
            client = client_factory(None)
            where = "a new viewer"
        keep = not drive_viewer(client, index.files or (index.path,), rbl, target.frame)
        out(f"opened {index.path} with the inspector blueprint in {where}, frame {target.frame}")
        return 0
    finally:
        if not keep:  # a viewer still loading it needs the file
            shutil.rmtree(tmp, ignore_errors=True)


# ----------------------------------------------------------------------------- explain


def explain(index: RecordingIndex, track: int) -> str:
    """A track's life story and its error events, as plain text."""
    story = index.stories.get(track)
    if story is None:
        have = sorted(index.stories)
        has = (f"stories for {len(have)} tracks: {id_ranges(have)}" if have
               else "no track stories (recorded by an older immmot?)")
        raise InputError(f"{index.path}: no story for track {track}; the recording has {has}")
    from viewer.story import markdown_to_text

    lines = [markdown_to_text(story).rstrip(), ""]
    events = index.events_of(track)
    lines.append(f"error events of track {track}: " + ("none" if not events else str(len(events))))
    for e in events:
        detail = e.text or describe(Target(frame=e.frame, track=e.track, other_track=None, event=e, look_at=None))
        lines.append(f"  {e.frames:>14}  {e.kind:<5}  {detail}")
    if events:
        lines.append(f"inspect one: immmot inspect {index.path} --track {track} --event {events[0].kind}")
    return "\n".join(lines)

"""The default blueprint sent with every recording (the layout the viewer opens with).

::

    +-----------------------------------+----------------------------------+
    |                                   | focus tabs: "model switching" /  |
    |   3D view, chase camera behind    |  "died": IMM model probabilities |
    |   and above the ego, following it |  + DW score & detection scores   |
    |                                   +----------------------------------+
    +-----------------------------------+ per-frame tabs: detections,      |
    |  errors first | events            |  tracks, timing ms, ground truth |
    +-----------------------------------+----------------------------------+

What a first look needs is on; what is noise for a first look is recorded but hidden
(:data:`HIDDEN_BY_DEFAULT`, one click on its eye icon in the blueprint panel shows it).
The 3D view's origin is the ego, so the camera (:data:`CHASE_EYE`, :data:`CHASE_TARGET`,
metres in the ego frame: x forward, z up) follows the ego. The focus plots show one track
of the scene under the cursor (``focus/<kind>/...``, one segment per scene, broken at every
scene start) over a window of :data:`CURSOR_WINDOW` frames either side of the cursor; the
legend is off (the series colours are named in each view's title). The time panel plays at
the source's own frame rate. To plot any track: ``immmot inspect RECORDING --track ID``.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from immmot.state import MODEL_NAMES
from viewer import entities as E
from viewer._common import KEY_FRAME_HZ
from viewer import style as S

CHASE_EYE = (-40.0, 0.0, 50.0)  # camera, ego frame (m): 40 m behind, 50 m above
CHASE_TARGET = (20.0, 0.0, 0.0)  # looking at the road 20 m ahead of the ego
CURSOR_WINDOW = 20  # frames either side of the cursor in the time-series views
LOG_LEVELS_SHOWN = ("INFO", "WARN", "ERROR", "CRITICAL")  # the events view hides DEBUG (routine births, 1-2-hit deaths)

HIDDEN_BY_DEFAULT: tuple[str, ...] = (
    E.PREDICTIONS,  # fused and per-model predictions
    E.DET_FILTERED,
    E.DET_SUPPRESSED,
    E.TRACKS_UNREPORTED,
    E.association(2),
)


def _unit_axis() -> rrb.ScalarAxis:
    return rrb.ScalarAxis(range=(0.0, 1.0))


def cursor_window(frames: int = CURSOR_WINDOW, *, link: str | None = None) -> rrb.TimeAxis:
    """A time axis showing ``frames`` frames either side of the time cursor (``link``: rrb.TimeAxis's)."""
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seq=-frames),
                                                 end=rrb.TimeRangeBoundary.cursor_relative(seq=frames)), link=link)


def series_view(origin: str, name: str, *, contents: str | list[str] = "$origin/**",
                unit: bool = False) -> rrb.TimeSeriesView:
    """A time-series view over a cursor window, legend off (the title names the colours)."""
    return rrb.TimeSeriesView(origin=origin, contents=contents, name=name, axis_x=cursor_window(),
                              axis_y=_unit_axis() if unit else None, plot_legend=rrb.PlotLegend(visible=False))


def model_key(model_names: tuple[str, ...] = MODEL_NAMES) -> str:
    """'CV blue, CA dark green, ...': the colour key written into view titles."""
    return S.colour_key(model_names, S.model_colors(model_names))


DW_KEY = (S.colour_key(("score", "active threshold", "tentative threshold"), S.DW_SERIES_RGB) + "; detection "
          + S.colour_key(("raw", "DBSE"), S.DET_SCORE_RGB))


def stats_view(origin: str, title: str, names: tuple[str, ...]) -> rrb.TimeSeriesView:
    """A per-frame series view, legend off, colours named in the title."""
    return rrb.TimeSeriesView(origin=origin, name=f"{title} ({S.colour_key(names, S.stats_colours(len(names)))})",
                              plot_legend=rrb.PlotLegend(visible=False))


def _focus_tab(kind: str, title: str, model_names: tuple[str, ...]) -> rrb.Vertical:
    return rrb.Vertical(
        series_view(E.focus(kind, "imm"), f"{title}: IMM model probabilities ({model_key(model_names)})", unit=True),
        series_view(f"{E.FOCUS}/{kind}", f"{title}: DW score and detection scores ({DW_KEY})",
                    contents=["+ $origin/dw", "+ $origin/det_score"], unit=True),
        name=title,
    )


def world_view(name: str = "3D: reported tracks, kept detections, ground truth (camera follows the ego)"
               ) -> rrb.Spatial3DView:
    """The 3D view: ego-centred chase camera, noisy layers hidden."""
    return rrb.Spatial3DView(
        origin="/" + E.EGO, contents=["/" + E.WORLD + "/**"], name=name,
        eye_controls=rrb.EyeControls3D(position=CHASE_EYE, look_target=CHASE_TARGET, eye_up=(0.0, 0.0, 1.0)),
        overrides={"/" + p: rrb.EntityBehavior(visible=False) for p in HIDDEN_BY_DEFAULT},
    )


def log_views() -> rrb.Tabs:
    """Errors first (the error index), then the lifecycle events without the DEBUG routine."""
    return rrb.Tabs(
        rrb.TextLogView(origin="/" + E.ERRORS, name="errors: id switches, FP runs, FN runs, deaths"),
        rrb.TextLogView(origin="/" + E.EVENTS, name="events",
                        rows=rrb.TextLogRows(filter_by_log_level=list(LOG_LEVELS_SHOWN))),
        name="errors and events",
    )


def default_blueprint(model_names: tuple[str, ...] = MODEL_NAMES, *, ground_truth: bool = True,
                      frame_rate: float = KEY_FRAME_HZ) -> rrb.Blueprint:
    """The layout described in the module docstring."""
    stats = [
        stats_view(E.STATS_DETECTIONS, "detections per preprocessing step", E.STATS_DETECTIONS_SERIES),
        stats_view(E.STATS_TRACKS, "tracks by status", E.STATS_TRACKS_SERIES),
        stats_view(E.STATS_TIMING, "time per stage, ms", E.STATS_TIMING_SERIES),
    ]
    if ground_truth:
        stats.insert(0, stats_view(E.STATS_GT, "vs ground truth", E.STATS_GT_SERIES))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world_view(), log_views(), row_shares=[3.0, 1.2]),
            rrb.Vertical(
                rrb.Tabs(
                    _focus_tab("switching", "model switching", model_names),
                    _focus_tab("died", "died", model_names),
                    rrb.TextDocumentView(origin=E.FOCUS_ABOUT, name="this scene: why these tracks"),
                    rrb.TextDocumentView(origin=E.SCENES, name="scenes"),
                    name="tracks in focus",
                ),
                rrb.Tabs(*stats, name="per frame"),
                row_shares=[3.0, 2.0],
            ),
            column_shares=[3.0, 2.0],
        ),
        rrb.TimePanel(timeline=E.TIMELINE_FRAME, fps=float(frame_rate)),
        collapse_panels=False,
    )

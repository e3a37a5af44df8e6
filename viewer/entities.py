"""Entity paths and timelines of an immmot recording: the stable, documented tree.

Tests, the default blueprint and users' own queries depend on these names; change
them only together with the README's "Recording layout" section.

One recording holds a whole run (every scene of it, one after the other)::

    world                              static: ViewCoordinates RIGHT_HAND_Z_UP, AnnotationContext (class id -> name, colour)
    world/ego                          Transform3D per frame (global_T_ego); static axes
    world/ego/body                     static Boxes3D: the ego car, in the ego frame
    world/lidar                        Points3D, global frame: above-ground points, voxel-decimated, one colour
                                       (``points="full"``: every point here, coloured by height above the ego)
    world/lidar/ground                 Points3D: ground points, on a coarser voxel grid, one colour (``points="voxel"``)
    world/detections/kept              Boxes3D kept by preprocessing, class colours, label "raw -> DBSE"
    world/detections/filtered          Boxes3D removed by the score filter, label "raw -> DBSE"   (hidden by default)
    world/detections/suppressed        Boxes3D removed by NMS, label "raw -> DBSE"                (hidden by default)
    world/predictions/fused            Boxes3D: the IMM fused prediction of every track alive before the update (hidden)
    world/predictions/{CV,CA,CTRV,CTRA}  Boxes3D: per-model predictions ("ghost boxes", model colours; hidden)
    world/tracks                       Boxes3D: the tracks reported this frame; label "<id>" shown, class colours
    world/tracks/unreported            Boxes3D: live tracks not reported this frame (tentative, coasting) that are
                                       confirmed or matched to 2 detections; label "<id>" (hidden by default)
    world/tracks/trails                LineStrips3D: the last N centres of every reported track
    world/tracks/velocity              Arrows3D: velocity x 1 s from the centre of every reported track
    world/associations/stage1          LineStrips3D: fused prediction -> matched raw detection, stage 1
    world/associations/stage2          LineStrips3D: the same for stage 2 (hidden by default)
    world/gt                           Boxes3D: ground truth (with LiDAR points), coloured TP / FN / IDSW
    world/gt/false_positives           Boxes3D: reported tracks no ground truth box matched (FP)
    tracks/<id>/imm                    Scalars, one series per model: IMM model probabilities after the update
    tracks/<id>/dw                     Scalars: lifecycle (DW) score, active threshold, tentative threshold
    tracks/<id>/det_score              Scalars (points): raw and DBSE score of the detection that updated the track
    tracks/<id>/loglik                 Scalars (points), one per model: log-likelihood of the matched detection
    tracks/<id>/story                  TextDocument at the scene's first frame: the track's life story (viewer.story)
    focus/<kind>/{imm,dw,det_score}    copies of the series of one track per scene and kind (switching, died), one
                                       segment per scene, never joined across scenes
    focus/about                        TextDocument at each scene's first frame: the scene, its frames, the tracks in focus and why
    stats/detections                   Scalars: raw, valid, after score filter, after NMS
    stats/tracks                       Scalars: live tentative, live active, reported, born, died
    stats/timing_ms                    Scalars: per-stage tracker time and the viewer's own logging time, ms
    stats/gt                           Scalars: TP, FP, FN, IDSW of the frame (when ground truth is present)
    errors                             TextLog (WARN / ERROR) + ERROR_FIELDS: the index of error events, one row each
    events                             TextLog (INFO / WARN): confirmed, promoted, demoted, deaths of tracks with
                                       >= 3 hits (with the reason), scene start
    events/routine                     TextLog (DEBUG): births, and deaths of tracks with fewer than 3 hits
    scene_start                        TextLog at each scene's first frame (a mark on the timeline)
    scenes                             static TextDocument: the scenes of the run and where they are on the timelines

The ``tracks/<id>/...`` entities are written to a file of their own beside the recording
(``run.rrd`` -> ``run.tracks.rrd``, :func:`viewer._common.series_file`) with the same
application and recording id: a viewer given both files merges them into one recording, and
the default view, which shows none of them, loads without them (each one-track entity is a
chunk of its own, and the viewer's loading cost is per chunk). ``immmot inspect`` loads both.

``<id>`` is the track id written with at least six digits (``tracks/000017``), so that the
streams panel sorts tracks by number; :func:`track_path` makes it.

Error index (``errors``): one row per error event at the frame where it starts, with the
TextLog's text and level and the fields of :data:`ERROR_FIELDS` as AnyValues components:
``kind`` (``idsw`` an id switch, ``fp`` a run of frames in which a reported track matched no
ground truth, ``fn`` a run of frames in which a ground-truth object with LiDAR points matched
no reported track, ``death`` the death of a track that had matched ground truth), ``track``
(the track, -1 for ``fn``), ``other_track`` (``idsw``: the track the object had before; else
-1), ``gt`` (the ground-truth instance token, "" for ``fp``), ``last_frame`` (the last frame of
the run; the event's own frame for ``idsw`` and ``death``), ``x``, ``y`` (where it happened:
the box centre at the first frame, global frame) and ``scene``.

Timelines: ``frame`` (sequence: the key frames of the whole run numbered 0, 1, 2, ...,
scenes one after the other) and ``time`` (timestamp: the sample's own time). Per-track
series (``tracks/{id}/...``) are on ``frame`` only. A scene is a range of ``frame``: the
event log marks every scene start and ``scenes`` lists the ranges.
"""

from __future__ import annotations

from immmot.state import MODEL_NAMES

# ---------------------------------------------------------------- timelines
TIMELINE_FRAME = "frame"
TIMELINE_TIME = "time"

# ---------------------------------------------------------------- 3D world
WORLD = "world"
EGO = "world/ego"
EGO_BODY = "world/ego/body"
LIDAR = "world/lidar"
LIDAR_GROUND = "world/lidar/ground"
DETECTIONS = "world/detections"
DET_KEPT = "world/detections/kept"
DET_FILTERED = "world/detections/filtered"
DET_SUPPRESSED = "world/detections/suppressed"
PREDICTIONS = "world/predictions"
PRED_FUSED = "world/predictions/fused"
TRACKS_3D = "world/tracks"
TRACKS_UNREPORTED = "world/tracks/unreported"
TRAILS = "world/tracks/trails"
VELOCITY = "world/tracks/velocity"
ASSOCIATIONS = "world/associations"
GT = "world/gt"
GT_FP = "world/gt/false_positives"

# ---------------------------------------------------------------- series, logs
TRACKS = "tracks"
FOCUS = "focus"
FOCUS_ABOUT = "focus/about"
FOCUS_KINDS: tuple[str, ...] = ("switching", "died")
ERRORS = "errors"
ROUTINE = "events/routine"
SCENE_START = "scene_start"
ERROR_KINDS: tuple[str, ...] = ("idsw", "fp", "fn", "death")
ERROR_FIELDS: tuple[str, ...] = ("kind", "track", "other_track", "gt", "last_frame", "x", "y", "scene")
TRACK_ID_DIGITS = 6
STATS_DETECTIONS = "stats/detections"
STATS_TRACKS = "stats/tracks"
STATS_TIMING = "stats/timing_ms"
STATS_GT = "stats/gt"
EVENTS = "events"
SCENES = "scenes"

# series names (one Scalars column each, in this order)
DW_SERIES: tuple[str, ...] = ("DW score", "active threshold", "tentative threshold")
DET_SCORE_SERIES: tuple[str, ...] = ("det score raw", "det score DBSE")
STATS_DETECTIONS_SERIES: tuple[str, ...] = ("raw", "valid", "after score filter", "after NMS")
STATS_TRACKS_SERIES: tuple[str, ...] = ("tentative", "active", "reported", "born", "died")
TIMING_STAGES: tuple[str, ...] = ("preprocess", "predict", "associate", "update", "lifecycle", "report", "total")
STATS_TIMING_SERIES: tuple[str, ...] = (*TIMING_STAGES, "viewer")
STATS_GT_SERIES: tuple[str, ...] = ("TP", "FP", "FN", "IDSW")


def pred_model(model: str) -> str:
    """``world/predictions/<model>``: the ghost boxes of one IMM model."""
    return f"{PREDICTIONS}/{model}"


def association(stage: int) -> str:
    """``world/associations/stage<k>``."""
    return f"{ASSOCIATIONS}/stage{stage}"


def track_path(track_id: int) -> str:
    """``tracks/<id>`` with the id zero-padded to TRACK_ID_DIGITS digits (numeric order in the streams panel)."""
    return f"{TRACKS}/{int(track_id):0{TRACK_ID_DIGITS}d}"


def track_imm(track_id: int) -> str:
    return f"{track_path(track_id)}/imm"


def track_dw(track_id: int) -> str:
    return f"{track_path(track_id)}/dw"


def track_det_score(track_id: int) -> str:
    return f"{track_path(track_id)}/det_score"


def track_loglik(track_id: int) -> str:
    return f"{track_path(track_id)}/loglik"


def track_story(track_id: int) -> str:
    return f"{track_path(track_id)}/story"


def track_id_of(path: str) -> int | None:
    """The track id of an entity path under ``tracks/`` (None for any other path)."""
    parts = path.strip("/").split("/")
    if len(parts) >= 2 and parts[0] == TRACKS and parts[1].isdigit():
        return int(parts[1])
    return None


def focus(kind: str, series: str) -> str:
    """``focus/<kind>/<series>`` with kind in FOCUS_KINDS and series in imm / dw / det_score."""
    return f"{FOCUS}/{kind}/{series}"


def world_entities(model_names: tuple[str, ...] = MODEL_NAMES, *, points: bool | str = True,
                   ghosts: bool = True) -> tuple[str, ...]:
    """Every per-frame 3D entity a recording holds (for tests and docs)."""
    out = [EGO]
    if points:
        out += [LIDAR, LIDAR_GROUND] if points == "voxel" or points is True else [LIDAR]
    out += [DET_KEPT, DET_FILTERED, DET_SUPPRESSED, PRED_FUSED]
    if ghosts:
        out += [pred_model(m) for m in model_names]
    out += [TRACKS_3D, TRACKS_UNREPORTED, TRAILS, VELOCITY, association(1), association(2), GT, GT_FP]
    return tuple(out)


STATS_ENTITIES: tuple[str, ...] = (STATS_DETECTIONS, STATS_TRACKS, STATS_TIMING, STATS_GT)

"""``immmot inspect`` and ``immmot explain``: the frame and event chosen from a recording's error
index, the inspector blueprint, the story printed, the error lines, and the page in a real browser.

Two kinds of recording: one written here to the documented tree of :mod:`viewer.entities`
with an error index whose every row is chosen (exact expectations, every error line), and
one made by :class:`viewer.logger.RerunSink` on a 10-second synthetic scene (the real
index read back, the selection rules on it, the blueprint's entities present in it, and the
page in Chromium).
"""

from __future__ import annotations

import math
import os
import queue
import re
import signal
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

os.environ["CI"] = "1"  # Rerun analytics off, before rerun is imported

import rerun as rr  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from immmot.app.cli import app  # noqa: E402
from immmot.errors import InputError  # noqa: E402
from viewer import entities as E  # noqa: E402
from viewer import inspect as I  # noqa: E402

from conftest import TRACKER_CFG  # noqa: E402

FRAMES = 60
MODELS = ("CV", "CA", "CTRV", "CTRA")
# track -> (first frame, last frame) of its series
LIVES = {3: (0, 44), 12: (0, 25), 40: (26, 59), 7: (10, 20), 9: (5, 50), 123: (30, 59)}
GT_A, GT_B, GT_C = "3fa2c1d0aa11", "77ee01bc9d02", "c0ffee000003"
# (frame, kind, track, other_track, gt, last_frame, x, y, scene)
ERRORS = [
    (12, "fp", 7, -1, "", 18, 30.0, 4.0, "scene-a"),
    (20, "fn", -1, -1, GT_C, 24, 55.0, -6.0, "scene-a"),
    (26, "idsw", 40, 12, GT_A, 26, 60.0, 2.0, "scene-a"),
    (44, "idsw", 9, 3, GT_B, 44, 90.0, 8.0, "scene-b"),
    (50, "death", 9, -1, GT_B, 50, 100.0, 9.0, "scene-b"),
]


def _position(track: int, frame: int) -> tuple[float, float]:
    return (2.0 * frame + track, float(track % 5))


def write_recording(path: Path, *, errors: list[tuple] | None = None, lives: dict[int, tuple[int, int]] = LIVES,
                    stories: bool = True, error_index: bool = True, gt_series: bool = False,
                    without: frozenset[tuple[int, str]] = frozenset(), split: bool = False) -> Path:
    """A small recording in the documented tree: ego, 3D track boxes, per-track series and stories, errors.

    ``split``: the per-track entities in the recording's per-track file beside it (same recording id).
    """
    rec = rr.RecordingStream("immmot", recording_id=path.stem)
    rec.save(str(path))
    side = rec
    if split:
        from viewer._common import series_file

        side = rr.RecordingStream("immmot", recording_id=path.stem)
        side.save(str(series_file(path)))
    frames = list(range(FRAMES))
    rec.log(E.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.send_columns(E.EGO, indexes=[rr.TimeColumn(E.TIMELINE_FRAME, sequence=frames)],
                     columns=rr.Transform3D.columns(translation=[[2.0 * f, 0.0, 0.5] for f in frames]))
    for f in frames:
        rec.set_time(E.TIMELINE_FRAME, sequence=f)
        alive = [t for t, (a, b) in lives.items() if a <= f <= b]
        rec.log(E.TRACKS_3D, rr.Boxes3D(centers=[(*_position(t, f), 0.8) for t in alive],
                                        half_sizes=[(2.0, 1.0, 0.8)] * len(alive), labels=[str(t) for t in alive]))
    rng = np.random.default_rng(0)
    for t, (a, b) in lives.items():
        fr = list(range(a, b + 1))
        n = len(fr)
        idx = [rr.TimeColumn(E.TIMELINE_FRAME, sequence=fr)]
        mu = rng.dirichlet(np.ones(4), n)
        dw = np.c_[np.linspace(0.3, 0.9, n), np.full(n, 0.5), np.full(n, 0.2)]
        det = np.c_[rng.uniform(0.2, 0.9, n), rng.uniform(0.3, 1.0, n)]
        ll = -rng.uniform(1.0, 8.0, (n, 4))
        series = [("imm", MODELS, mu), ("dw", E.DW_SERIES, dw), ("det_score", E.DET_SCORE_SERIES, det),
                  ("loglik", MODELS, ll)]
        if gt_series:  # a centre distance to ground truth per track: not in the documented tree
            series.append(("gt", ("distance to ground truth (m)",), rng.uniform(0.1, 1.5, (n, 1))))
        for leaf, names, vals in series:
            if (t, leaf) in without:  # e.g. no DW score (a count-based lifecycle), no log-likelihood yet
                continue
            entity = f"{E.track_path(t)}/{leaf}"
            side.log(entity, rr.SeriesLines(names=list(names)), static=True)
            side.send_columns(entity, indexes=idx, columns=rr.Scalars.columns(scalars=vals))
        if stories:
            side.log(E.track_story(t), rr.TextDocument(
                f"# Track {t} (car), scene scene-a\n\n* **Born** at frame {a}.\n* **Died** at frame {b}: `dw` "
                f"score below the threshold.\n", media_type=rr.MediaType.MARKDOWN), static=True)
    rec.send_columns(E.EVENTS, indexes=[rr.TimeColumn(E.TIMELINE_FRAME, sequence=[a for a, _ in lives.values()])],
                     columns=rr.TextLog.columns(text=[f"track {t} confirmed" for t in lives],
                                                level=["INFO"] * len(lives)))
    errors = ERRORS if errors is None else errors
    if error_index and errors:
        cols = list(zip(*errors))
        rec.send_columns(E.ERRORS, indexes=[rr.TimeColumn(E.TIMELINE_FRAME, sequence=list(cols[0]))], columns=[
            *rr.TextLog.columns(text=[f"{k} of track {t}" for _, k, t, *_ in errors],
                                level=["ERROR" if k == "idsw" else "WARN" for _, k, *_ in errors]),
            *rr.AnyValues.columns(**{name: list(col) for name, col in zip(E.ERROR_FIELDS, cols[1:])})])
    elif error_index:  # an empty index: the entity exists (static), no rows
        rec.log(E.ERRORS, rr.TextLog("no error events"), static=True)
    for r in {id(rec): rec, id(side): side}.values():
        r.flush()
        r.disconnect()
    return path


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    return write_recording(tmp_path_factory.mktemp("inspect") / "run.rrd")


@pytest.fixture(scope="module")
def index(rec) -> I.RecordingIndex:
    return I.read_index(rec)


# ----------------------------------------------------------------------------- reading the index


def test_error_index_reads_back_in_frame_order(index) -> None:
    got = [(e.frame, e.kind, e.track, e.other_track, e.gt, e.last_frame, e.x, e.y, e.scene) for e in index.errors]
    assert got == ERRORS
    assert index.application_id == "immmot"
    assert index.tracks() == sorted(LIVES)
    for t, span in LIVES.items():
        assert index.track_frames(t) == span
    assert set(index.stories) == set(LIVES)
    assert index.ego[10] == (20.0, 0.0, 0.5)


def test_a_recording_in_two_files_reads_as_one(tmp_path, index) -> None:
    from viewer._common import series_file

    path = write_recording(tmp_path / "split.rrd", split=True)
    both = I.read_index(path)
    assert both.files == (path, series_file(path)) and both.series_files == (series_file(path),)
    assert both.errors == index.errors and set(both.series) == set(index.series) and both.stories == index.stories
    assert I.select(both, track=40).tracks == (12, 40)


# ----------------------------------------------------------------------------- a recording made by the tracker


@pytest.fixture(scope="module")
def real(synth_worlds, tmp_path_factory) -> tuple[Path, I.RecordingIndex]:
    """A 10-second scene of the demo world, tracked and recorded by RerunSink (no LiDAR points)."""
    from immmot.config.tree import load_tracker_config
    from immmot.run import run_tracker
    from viewer.logger import RerunSink

    frames = synth_worlds.get("world.n_scenes=1", "world.scene_duration_s=10", points=False).frames
    path = tmp_path_factory.mktemp("inspect_real") / "run.rrd"
    run_tracker(frames, load_tracker_config(TRACKER_CFG),
                [RerunSink(path, points="none")])
    return path, I.read_index(path)


def _raw_errors(path: Path) -> list[tuple]:
    """The error index's rows as the file holds them: (frame, *ERROR_FIELDS), read column by column."""
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for c in RrdReader(path).stream().filter(content="/" + E.ERRORS, is_static=False).to_chunks():
            b = c.to_record_batch()
            cols = [b.column(E.TIMELINE_FRAME).to_pylist()] + [[v[0] for v in b.column(f).to_pylist()]
                                                               for f in E.ERROR_FIELDS]
            rows += list(zip(*cols))
    return rows


def _plotted_switches(index: I.RecordingIndex) -> list[I.ErrorEvent]:
    return [e for e in index.errors if e.kind == "idsw" and {e.track, e.other_track} <= set(index.track_paths)]


def test_real_error_index_reads_back_as_written(real) -> None:
    path, index = real
    raw = sorted(_raw_errors(path), key=lambda r: r[0])
    got = [(e.frame, e.kind, e.track, e.other_track, e.gt, e.last_frame, e.x, e.y, e.scene) for e in index.errors]
    assert got == [tuple(r) for r in raw] and len(got) > 20
    assert {e.kind for e in index.errors} == set(E.ERROR_KINDS)
    assert all(e.text and e.level in ("WARN", "ERROR") for e in index.errors)
    assert index.application_id == "immmot" and index.frame_rate == 2.0
    assert all(p == E.track_path(t) for t, p in index.track_paths.items())
    assert set(index.stories) == set(index.track_paths)


def test_real_selection_follows_the_rules(real) -> None:
    _, index = real
    switches = [e for e in index.errors if e.kind == "idsw"]
    assert len(switches) >= 3
    for k, ev in enumerate(switches):
        t = I.select(index, kind="idsw", nth=k)
        assert (t.frame, t.track, t.other_track, t.event) == (ev.frame, ev.track, ev.other_track, ev)
    ev = _plotted_switches(index)[0]
    mine = [e for e in index.errors if e.track == ev.track or (e.kind == "idsw" and e.other_track == ev.track)]
    assert I.select(index, track=ev.track).event == mine[0]
    with pytest.raises(InputError, match=f"--next {len(switches)}: there are {len(switches)} idsw events"):
        I.select(index, kind="idsw", nth=len(switches))
    quiet = [t for t in index.track_paths if not index.events_of(t)]
    if quiet:
        t = I.select(index, track=quiet[0])
        assert t.event is None and t.frame == index.track_frames(quiet[0])[0]


def test_real_blueprint_names_entities_the_recording_has(real, tmp_path) -> None:
    path, index = real
    ev = _plotted_switches(index)[0]
    target = I.select(index, track=ev.track)
    views = _views(_blueprint_rows(I.save_blueprint(index, target, tmp_path / "real.rbl")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        present = {c.entity_path for f in index.files for c in RrdReader(f).stream()}
    per_track = {v["origin"]: n for n, v in views.items() if v["class"] in ("TimeSeries", "TextDocument")}
    assert {o.rsplit("/", 2)[1] for o in per_track} == {f"{t:06d}" for t in (ev.other_track, ev.track)}
    assert {f"/{E.track_path(t)}/story" for t in (ev.other_track, ev.track)} <= set(per_track)
    for origin, name in per_track.items():  # what the recording lacks is said in the title
        assert (origin in present) != name.endswith("(not recorded)"), (origin, name)
    (world,) = [v for v in views.values() if v["class"] == "3D"]
    eye = world["props"]["EyeControls3D"]
    assert eye["EyeControls3D:look_target"][0][:2] == pytest.approx([ev.x, ev.y], abs=1e-3)


def test_real_explain_prints_the_recorded_story(real) -> None:
    from viewer.story import markdown_to_text

    path, index = real
    ev = _plotted_switches(index)[0]
    r = CliRunner().invoke(app, ["explain", str(path), "--track", str(ev.track)])
    assert r.exit_code == 0, r.output
    assert r.output.startswith(markdown_to_text(index.stories[ev.track]).rstrip())
    assert f"Track {ev.track} (" in r.output and "**" not in r.output
    assert f"frame {ev.frame}  idsw" in r.output and ev.text in r.output


def _select(index: I.RecordingIndex, **kw) -> tuple[int, int | None, int | None, str | None]:
    t = I.select(index, **kw)
    return t.frame, t.track, t.other_track, (t.event.kind if t.event else None)


# ----------------------------------------------------------------------------- choosing the frame


def test_event_kind_picks_its_first_event_and_next_steps_through_them(index) -> None:
    assert _select(index, kind="idsw") == (26, 40, 12, "idsw")
    assert _select(index, kind="idsw", nth=0) == (26, 40, 12, "idsw")
    assert _select(index, kind="idsw", nth=1) == (44, 9, 3, "idsw")
    assert _select(index, kind="fp") == (12, 7, None, "fp")
    assert _select(index, kind="fn") == (20, None, None, "fn")
    assert _select(index, kind="death") == (50, 9, None, "death")
    # no kind: every error event in frame order
    assert [_select(index, nth=k)[0] for k in range(len(ERRORS))] == [e[0] for e in ERRORS]


def test_track_picks_its_first_error_event_else_its_first_frame(index) -> None:
    assert _select(index, track=40) == (26, 40, 12, "idsw")
    assert _select(index, track=12) == (26, 40, 12, "idsw")  # the track the object had before: the same switch
    assert _select(index, track=9) == (44, 9, 3, "idsw")
    assert _select(index, track=9, nth=1) == (50, 9, None, "death")
    assert _select(index, track=9, kind="death") == (50, 9, None, "death")
    assert _select(index, track=3, kind="idsw") == (44, 9, 3, "idsw")
    assert _select(index, track=123) == (LIVES[123][0], 123, None, None)


def test_where_to_look_is_the_events_place_or_the_track_box(index) -> None:
    assert I.select(index, kind="fn").look_at == (55.0, -6.0)
    assert I.select(index, track=123).look_at == _position(123, LIVES[123][0])


def test_one_line_says_what_is_shown(index) -> None:
    line = I.describe(I.select(index, kind="idsw"))
    assert line.startswith(f"id switch at frame 26: ground truth {GT_A[:8]} was track 12, is now track 40")
    assert "showing track 40, and track 12 beside it" in line and "--next 1 for the next" in line
    assert "--next 1 of 0-1]" in I.describe(I.select(index, kind="idsw", nth=1))
    assert I.describe(I.select(index, kind="fp")).startswith("false positive at frames 12-18: track 7")
    assert I.describe(I.select(index, kind="death")).startswith("death at frame 50: track 9")
    assert I.describe(I.select(index, track=123)) == "track 123 has no error events; showing its first frame 30"


@pytest.mark.parametrize("kw, words", [
    (dict(track=999), ["no track 999", "3, 7, 9, 12, 40, 123"]),
    (dict(kind="bogus"), ["--event bogus", "idsw, fp, fn, death"]),
    (dict(track=40, kind="death"), ["no death event of track 40", "idsw 1"]),
    (dict(track=9, kind="fn"), ["no fn event of track 9", "a missed object has no track"]),
    (dict(kind="idsw", nth=2), ["--next 2", "2 idsw events", "--next 0 to 1"]),
    (dict(track=123, nth=0), ["no error event of track 123"]),
    (dict(nth=-1), ["--next -1"]),
])
def test_what_cannot_be_shown_is_an_input_error_naming_the_recording(index, rec, kw, words) -> None:
    with pytest.raises(InputError) as exc:
        I.select(index, **kw)
    msg = str(exc.value)
    assert msg.startswith(f"{rec}: ")
    for w in words:
        assert w in msg, msg


def test_recordings_without_an_error_index_or_without_errors(tmp_path) -> None:
    none = I.read_index(write_recording(tmp_path / "none.rrd", error_index=False))
    with pytest.raises(InputError, match="holds no error index"):
        I.select(none, kind="idsw")
    assert _select(none, track=40) == (LIVES[40][0], 40, None, None)  # a track alone still works
    empty = I.read_index(write_recording(tmp_path / "empty.rrd", errors=[]))
    assert empty.has_error_index and empty.errors == []
    with pytest.raises(InputError, match=r"no error event \(the error index holds: no events\)"):
        I.select(empty)


# ----------------------------------------------------------------------------- the blueprint


def _blueprint_rows(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> {component: value} of every row of a .rbl (the last row of each entity wins)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = RrdReader(path)
        (store,) = reader.blueprints()
        out: dict[str, dict[str, list]] = {}
        for c in reader.stream(store=store).to_chunks():
            b = c.to_record_batch()
            row = out.setdefault(c.entity_path, {})
            for name in b.schema.names:
                if ":" in name:
                    row[name] = b.column(name).to_pylist()[-1]
    return out


def _views(rows: dict[str, dict[str, list]]) -> dict[str, dict[str, object]]:
    """view name -> class, origin, contents query, and its properties (entity leaf -> components)."""
    views = {}
    for path, comps in rows.items():
        if path.startswith("/view/") and path.count("/") == 2:
            props = {p.rsplit("/", 1)[1]: c for p, c in rows.items() if p.startswith(path + "/")}
            views[comps["ViewBlueprint:display_name"][0]] = {
                "class": comps["ViewBlueprint:class_identifier"][0],
                "origin": comps["ViewBlueprint:space_origin"][0],
                "query": props.get("ViewContents", {}).get("ViewContents:query"), "props": props}
    return views


@pytest.fixture(scope="module")
def idsw_blueprint(index, tmp_path_factory) -> tuple[I.Target, dict[str, dict[str, object]], dict]:
    target = I.select(index, track=40)
    path = I.save_blueprint(index, target, tmp_path_factory.mktemp("rbl") / "idsw.rbl")
    rows = _blueprint_rows(path)
    return target, _views(rows), rows


def test_blueprint_views_name_only_the_tracks_entities(idsw_blueprint) -> None:
    _, views, _ = idsw_blueprint
    per_track = {n: v for n, v in views.items() if v["class"] in ("TimeSeries", "TextDocument")}
    leaves = ("imm", "dw", "det_score", "loglik", "story")
    expected = {f"/{E.track_path(t)}/{leaf}" for t in (12, 40) for leaf in leaves}
    assert {v["origin"] for v in per_track.values()} == expected
    for name, v in per_track.items():
        assert v["query"] == ["+ $origin"], (name, v["query"])  # exactly the entity, no children, no others
        assert name.startswith(("12: ", "40: ")) and v["origin"].startswith(f"/{E.track_path(int(name[:2]))}/")
    (world,) = [v for v in views.values() if v["class"] == "3D"]
    assert world["origin"] == "/" + E.WORLD
    (log,) = [v for v in views.values() if v["class"] == "TextLog"]
    assert log["query"] == [f"+ /{E.ERRORS}", f"+ /{E.EVENTS}"]
    assert len(views) == 12


def test_series_a_track_lacks_get_no_view_alone_and_an_empty_one_beside_the_other(tmp_path) -> None:
    index = I.read_index(write_recording(tmp_path / "some.rrd", without=frozenset({(7, "dw"), (12, "loglik")})))
    alone = _views(_blueprint_rows(I.save_blueprint(index, I.select(index, track=7), tmp_path / "a.rbl")))
    assert {v["origin"] for v in alone.values() if v["class"] == "TimeSeries"} == {
        f"/{E.track_path(7)}/{leaf}" for leaf in ("imm", "det_score", "loglik")}
    pair = _views(_blueprint_rows(I.save_blueprint(index, I.select(index, track=40), tmp_path / "p.rbl")))
    assert "12: log-likelihood (not recorded)" in pair and "40: log-likelihood" in pair


def test_a_distance_to_ground_truth_series_gets_its_view_when_recorded(tmp_path) -> None:
    index = I.read_index(write_recording(tmp_path / "gt.rrd", gt_series=True))
    views = _views(_blueprint_rows(I.save_blueprint(index, I.select(index, track=7), tmp_path / "gt.rbl")))
    assert {v["origin"] for v in views.values() if v["class"] == "TimeSeries"} == {
        f"/{E.track_path(7)}/{leaf}" for leaf in ("imm", "dw", "det_score", "loglik", "gt")}


def test_blueprint_shows_the_two_tracks_of_an_id_switch_side_by_side(idsw_blueprint) -> None:
    _, _, rows = idsw_blueprint
    names = {c.get("ContainerBlueprint:display_name", [None])[0]: c for p, c in rows.items()
             if p.startswith("/container/")}
    before_after = names["before | after"]["ContainerBlueprint:contents"]
    assert [rows["/" + c]["ContainerBlueprint:display_name"][0] for c in before_after] == ["track 12", "track 40"]
    assert names["before | after"]["ContainerBlueprint:container_kind"] == [2]  # horizontal


def test_time_series_follow_the_cursor_and_keep_the_legend_above_the_data(idsw_blueprint, index) -> None:
    _, views, _ = idsw_blueprint
    series = {n: v for n, v in views.items() if v["class"] == "TimeSeries"}
    assert len(series) == 8
    for name, v in series.items():
        axis = v["props"]["TimeAxis"]
        assert axis["TimeAxis:view_range"] == [{"start": -I.WINDOW, "end": I.WINDOW}], name
        assert v["props"]["PlotLegend"]["PlotLegend:corner"] == [1] and v["props"]["PlotLegend"]["PlotLegend:visible"]
        lo, hi = v["props"]["ScalarAxis"]["ScalarAxis:range"][0]
        s = index.series[v["origin"].lstrip("/")]
        vals = [x for row in s.values for x in row]
        d_lo, d_hi = min(vals), max(vals)
        assert lo <= d_lo and d_hi < hi
        legend_px = I.LEGEND_PAD_PX + I.LEGEND_ROW_PX * len(s.values[0])
        # the legend's share of the plot height (from the top) holds no data point
        assert (hi - d_hi) / (hi - lo) >= legend_px / I.PLOT_PX - 1e-9, name


def test_eye_looks_at_the_event_from_25_m_away_and_20_m_up(idsw_blueprint, index) -> None:
    target, views, _ = idsw_blueprint
    (world,) = [v for v in views.values() if v["class"] == "3D"]
    eye = world["props"]["EyeControls3D"]
    (tx, ty, tz), (px, py, pz) = eye["EyeControls3D:look_target"][0], eye["EyeControls3D:position"][0]
    assert (tx, ty) == pytest.approx((60.0, 2.0)) == target.look_at
    assert math.hypot(px - tx, py - ty) == pytest.approx(I.EYE_DISTANCE_M, rel=1e-5)
    assert pz - tz == pytest.approx(I.EYE_HEIGHT_M)
    ego = index.ego[26]  # the eye looks from the ego's side of the event
    to_eye, to_ego = (px - tx, py - ty), (ego[0] - tx, ego[1] - ty)
    cos = (to_eye[0] * to_ego[0] + to_eye[1] * to_ego[1]) / (math.hypot(*to_eye) * math.hypot(*to_ego))
    assert cos == pytest.approx(1.0)


def test_time_panel_is_on_frame_with_the_cursor_held_at_the_event(idsw_blueprint, index) -> None:
    _, _, rows = idsw_blueprint
    panel = rows["/time_panel"]
    assert panel["TimePanelBlueprint:timeline"] == [E.TIMELINE_FRAME]
    assert panel["TimePanelBlueprint:time_selection"] == [{"min": 26, "max": 27}]
    assert panel["TimePanelBlueprint:loop_mode"] == [2]  # selection
    assert panel["TimePanelBlueprint:play_state"] == [2]  # playing: runs to 26, each step past 27 back to 26
    fps, speed = panel["TimePanelBlueprint:fps"][0], panel["TimePanelBlueprint:playback_speed"][0]
    assert fps == index.frame_rate == 2.0
    assert fps * speed * 0.1 > 27  # one viewer step (at most 0.1 s) carries the cursor from 0 past frame 27


def test_missed_object_blueprint_has_no_track_views(index, tmp_path) -> None:
    target = I.select(index, kind="fn")
    views = _views(_blueprint_rows(I.save_blueprint(index, target, tmp_path / "fn.rbl")))
    assert sorted(v["class"] for v in views.values()) == ["3D", "TextLog"]
    with pytest.raises(InputError, match=r"\.rbl"):
        I.save_blueprint(index, target, tmp_path / "fn.rrd")


# ----------------------------------------------------------------------------- viewers


class FakeClient:
    """Records what a native viewer would be asked (rerun.experimental.ViewerClient's methods)."""

    def __init__(self, loading_rounds: int = 1) -> None:
        self.calls: list[tuple] = []
        self.rounds = loading_rounds

    def open(self, urls, *, navigate: bool = True):
        self.calls.append(("open", list(urls)))
        return type("Res", (), {"store_ids": ["Recording:immmot:run"], "loading": list(urls)})()

    def get_state(self):
        self.calls.append(("get_state",))
        self.rounds -= 1
        return type("State", (), {"loading": ["x"] if self.rounds > 0 else []})()

    def set_time(self, timeline=None, *, sequence=None, play_state=None, recording=None) -> None:
        self.calls.append(("set_time", timeline, sequence, play_state, recording))


def test_native_viewer_opens_recording_and_blueprint_then_sets_the_time(index, rec, tmp_path) -> None:
    target = I.select(index, kind="idsw", nth=1)
    rbl = I.save_blueprint(index, target, tmp_path / "x.rbl")
    client = FakeClient(loading_rounds=2)
    assert I.drive_viewer(client, rec, rbl, target.frame, wait_s=30)
    assert client.calls[0] == ("open", [str(rec.resolve()), str(rbl.resolve())])
    assert client.calls[-1] == ("set_time", "frame", 44, "paused", "Recording:immmot:run")
    assert [c[0] for c in client.calls].count("get_state") == 2


def test_native_viewer_opens_every_file_of_a_split_recording(tmp_path) -> None:
    from viewer._common import series_file

    index = I.read_index(write_recording(tmp_path / "split.rrd", split=True))
    target = I.select(index, kind="fp")
    rbl = I.save_blueprint(index, target, tmp_path / "s.rbl")
    client = FakeClient()
    assert I.drive_viewer(client, index.files, rbl, target.frame)
    assert client.calls[0] == ("open", [str((tmp_path / "split.rrd").resolve()),
                                        str(series_file(tmp_path / "split.rrd").resolve()), str(rbl.resolve())])


def test_connect_drives_the_viewer_at_that_url(index, rec, monkeypatch) -> None:
    import socket

    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]
        made: list[str | None] = []
        client = FakeClient()

        def factory(url):
            made.append(url)
            return client

        lines: list[str] = []
        code = I.show(index, I.select(index, kind="death"), connect=str(port), out=lines.append,
                      client_factory=factory)
    assert code == 0 and made == [f"rerun+http://127.0.0.1:{port}/proxy"]
    opened = client.calls[0][1]
    assert opened[0] == str(rec.resolve()) and opened[1].endswith(".rbl")
    assert not Path(opened[1]).exists()  # loaded by the viewer, then removed
    assert client.calls[-1][:3] == ("set_time", "frame", 50)
    assert "frame 50" in lines[-1]


def test_with_a_display_a_new_native_viewer_is_spawned_and_driven(index, rec, monkeypatch) -> None:
    import viewer.app

    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(viewer.app, "serve_web", lambda *a, **k: pytest.fail("served instead of spawning"))
    made: list[str | None] = []
    client = FakeClient()
    lines: list[str] = []
    code = I.show(index, I.select(index, kind="fp"), out=lines.append,
                  client_factory=lambda url: made.append(url) or client)
    assert code == 0 and made == [None]  # no URL: spawn one
    assert client.calls[-1][:3] == ("set_time", "frame", 12) and "a new viewer" in lines[-1]


def test_the_web_viewer_gets_every_file_of_a_split_recording_once(tmp_path, monkeypatch) -> None:
    import viewer.app
    from viewer._common import series_file

    path = write_recording(tmp_path / "split.rrd", split=True)
    index = I.read_index(path)
    got: dict = {}
    monkeypatch.setattr(viewer.app, "serve_web", lambda p, **kw: got.update(kw, path=p) or 0)
    assert I.show(index, I.select(index, kind="fp"), web=True, open_browser=False) == 0
    served = [f.resolve() for f in viewer.app.recordings_of(got["path"])] + [Path(f).resolve()
                                                                           for f in got["extra_files"]]
    names = [f.name for f in served]
    assert sorted(names) == sorted(["split.rrd", series_file(path).name, "split-inspect-7.rbl"])


def test_without_a_display_the_web_viewer_serves_recording_and_blueprint(index, rec, monkeypatch) -> None:
    import viewer.app

    got: dict = {}

    def fake_serve(path, **kw):
        got.update(kw, path=path, rbl_existed=[Path(f).is_file() for f in kw["extra_files"]])
        return 0

    monkeypatch.setattr(viewer.app, "serve_web", fake_serve)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert I.show(index, I.select(index, track=40), web_port=0, data_port=0, open_browser=False) == 0
    assert got["path"] == rec and got["when"] == ("frame", 26) and got["rbl_existed"] == [True]
    assert Path(got["extra_files"][0]).name == "run-inspect-12-40.rbl"
    assert not Path(got["extra_files"][0]).exists()  # removed once serving ends


# ----------------------------------------------------------------------------- the command line


def _one_line_error(r) -> str:
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2, r.output
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


def test_inspect_writes_the_blueprint_and_says_what_it_shows(rec, tmp_path) -> None:
    out = tmp_path / "bp" / "t40.rbl"
    r = CliRunner().invoke(app, ["inspect", str(rec), "--track", "40", "--blueprint-out", str(out)])
    assert r.exit_code == 0, r.output
    first = r.output.splitlines()[0]
    assert first.startswith("id switch at frame 26: ground truth 3fa2c1d0 was track 12, is now track 40")
    assert out.is_file() and f"wrote {out}" in r.output
    r = CliRunner().invoke(app, ["inspect", str(rec), "--event", "idsw", "--next", "1", "--blueprint-out", str(out)])
    assert r.exit_code == 0 and r.output.startswith("id switch at frame 44"), r.output


@pytest.mark.parametrize("args, words", [
    (["--track", "999"], ["no track 999"]),
    (["--event", "death", "--track", "40"], ["no death event of track 40"]),
    (["--event", "idsw", "--next", "7"], ["--next 7", "2 idsw events"]),
    (["--event", "nope"], ["--event nope"]),
    (["--web", "--connect", "9876"], ["--web or --connect"]),
])
def test_inspect_errors_are_one_line_naming_the_recording(rec, args, words) -> None:
    line = _one_line_error(CliRunner().invoke(app, ["inspect", str(rec), *args]))
    for w in words:
        assert w in line, line
    if "--connect" not in args:
        assert str(rec) in line


def test_inspect_of_a_missing_file_a_folder_or_not_a_recording(tmp_path) -> None:
    assert "no such recording" in _one_line_error(CliRunner().invoke(app, ["inspect", str(tmp_path / "x.rrd")]))
    assert "a folder" in _one_line_error(CliRunner().invoke(app, ["inspect", str(tmp_path)]))
    (tmp_path / "text.rrd").write_text("not a recording\n")
    line = _one_line_error(CliRunner().invoke(app, ["explain", str(tmp_path / "text.rrd"), "--track", "1"]))
    assert "text.rrd: not a Rerun recording" in line


def test_explain_prints_the_story_as_plain_text_and_the_error_events(rec) -> None:
    r = CliRunner().invoke(app, ["explain", str(rec), "--track", "9"])
    assert r.exit_code == 0, r.output
    text = r.output
    assert text.startswith("Track 9 (car), scene scene-a\n")
    assert "Born at frame 5." in text and "**" not in text and "\n# " not in text
    assert "error events of track 9: 2" in text
    assert "frame 44  idsw" in text and "frame 50  death" in text


def test_explain_without_a_story_names_the_tracks_that_have_one(rec, tmp_path) -> None:
    line = _one_line_error(CliRunner().invoke(app, ["explain", str(rec), "--track", "5"]))
    assert str(rec) in line and "no story for track 5" in line and "6 tracks: 3, 7, 9, 12, 40, 123" in line
    bare = write_recording(tmp_path / "bare.rrd", stories=False)
    line = _one_line_error(CliRunner().invoke(app, ["explain", str(bare), "--track", "9"]))
    assert "no track stories" in line


# ----------------------------------------------------------------------------- the page in a real browser


def _start_inspect(*args: str, env: dict[str, str]) -> tuple[subprocess.Popen, "queue.Queue[str | None]"]:
    """``immmot inspect <args>`` in a child process, its stdout and stderr read line by line on a thread."""
    from browser import start_cli

    return start_cli("inspect", *args, env=env, merge_stderr=True)


def _read_until(lines: "queue.Queue[str | None]", pattern: str, seen: list[str], timeout_s: float = 120.0):
    while True:
        line = lines.get(timeout=timeout_s)
        if line is None:
            raise AssertionError(f"output ended before a line matching {pattern!r}: {seen}")
        seen.append(line)
        if m := re.search(pattern, line):
            return m


# Where the views of an id switch's inspector sit in the 1600x1000 page (fractions of width and
# height): the 3D view on the left, then the track before and the track after, two plots a row.
_COLUMNS = ((0.265, 0.63), (0.635, 1.0))
_ROWS = ((0.05, 0.28), (0.30, 0.53))  # IMM | DW, detection score | log-likelihood


@pytest.mark.browser
def test_inspector_in_chromium_opens_at_the_id_switch_with_both_tracks_plots(real, tmp_path) -> None:
    from browser import crop, has_content, open_page, require_browser, saturated_fraction

    require_browser()
    from conftest import free_port

    path, index = real
    switches = [e for e in index.errors if e.kind == "idsw"]
    full = [k for k, e in enumerate(switches)  # both tracks with all four series: every plot cell is drawn
            if all(index.path_of(t, leaf) in index.series for t in (e.track, e.other_track)
                   for leaf in ("imm", "dw", "det_score", "loglik"))]
    k = full[0]
    ev = switches[k]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(CI="1", TMPDIR=str(tmp_path))
    proc, lines = _start_inspect(str(path), "--event", "idsw", "--next", str(k), "--web", "--no-browser",
                                 "--web-port", str(free_port()), "--data-port", str(free_port()), env=env)
    seen: list[str] = []
    rbl = f"run-inspect-{ev.other_track}-{ev.track}.rbl"
    try:
        assert _read_until(lines, rf"^id switch at frame {ev.frame}: ", seen)
        url = _read_until(lines, r"open (http://127\.0\.0\.1:\d+/\?\S+)", seen).group(1)
        assert rbl in url and list(tmp_path.glob(f"immmot-inspect-*/{rbl}"))
        with open_page(url) as page:
            page.wait_for_canvas()
            st = page.wait_until(lambda s: not s.loading and len(s.views) == 12 and s.recordings
                                 and s.recordings[0].cursor == (E.TIMELINE_FRAME, ev.frame))
            names = {v.name for v in st.views}
            for t in (ev.other_track, ev.track):
                assert {f"{t}: IMM probabilities", f"{t}: log-likelihood", f"{t}: story"} <= names
            assert [(v.name, v.reports) for v in st.views if v.reports] == []
            shot = page.screenshot(tmp_path / "inspector.png")
            assert [m.text for m in page.messages("error")] == [] and page.page_errors == []
        world = crop(shot, 0.0, 0.05, 0.26, 0.75)
        assert has_content(world) and saturated_fraction(world) > 0.002, "the 3D view shows no coloured boxes"
        for left, right in _COLUMNS:
            mid = (left + right) / 2
            for top, bottom in _ROWS:
                for a, b in ((left, mid), (mid, right)):
                    cell = crop(shot, a + 0.01, top, b - 0.01, bottom)
                    assert has_content(cell) and saturated_fraction(cell) > 0.002, (a, top)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)
    while (line := lines.get(timeout=10)) is not None:
        seen.append(line)
    assert code == 0 and seen[-1] == "stopped", seen
    assert not list(tmp_path.glob("immmot-inspect-*")), "the blueprint's folder was left behind"

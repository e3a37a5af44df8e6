"""The Rerun recording of a tracked synthetic scene, read back and checked against the tracker.

One small world (one scene of the demo config, conftest's ``demo_scene``) is tracked once per
module with the recording sink and a sink that keeps the FrameReports; the tests then read the
.rrd with ``rerun.chunk.RrdReader`` and compare.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

os.environ["CI"] = "1"  # Rerun analytics off, before rerun is imported
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from rerun.chunk import RrdReader  # noqa: E402

from immmot.classes import CLASS_INDEX, TRACKING_CLASSES  # noqa: E402
from immmot.config.tree import load_tracker_config  # noqa: E402
from immmot.errors import InputError  # noqa: E402
from immmot.frames import GroundTruth  # noqa: E402
from immmot.run import run_tracker  # noqa: E402
from viewer import entities as E  # noqa: E402
from viewer.app import WebServer, rerun_binary, view  # noqa: E402
from viewer.gt_match import GT_FN, GT_IDSW, GT_TP, GTMatcher  # noqa: E402
from viewer._common import series_file  # noqa: E402
from viewer.logger import RerunSink  # noqa: E402

from conftest import (  # noqa: E402
    CHILD_PROLOGUE, ROOT, TRACKER_CFG, Keep, recording_chunks, recording_entities, recording_rows, rrd_verify,
    three_scenes)


@pytest.fixture(scope="module")
def recorded(demo_scene, tmp_path_factory):
    """The scene tracked with the full recording (points and ghosts), into a folder that does not exist yet."""
    frames = demo_scene.frames
    path = tmp_path_factory.mktemp("recorded") / "not" / "yet" / "run.rrd"
    assert not path.parent.exists()
    keep = Keep()
    sink = RerunSink(path)
    run_tracker(frames, load_tracker_config(TRACKER_CFG), [keep, sink])
    return path, keep.reports, sink


# ----------------------------------------------------------------------------- the recording's content


def test_missing_folder_is_created_and_rrd_verify_accepts_it(recorded):
    path, reports, sink = recorded
    assert path.is_file() and path.stat().st_size > 0
    assert sink.frames_logged == len(reports) == 40
    for f in (path, series_file(path)):
        res = rrd_verify(f)
        assert res.returncode == 0, res.stdout + res.stderr
    assert sink.files == [path] and sink.series_files == [series_file(path)]


def test_per_track_entities_are_in_their_own_file_of_the_same_recording(recorded):
    """The recording loads without the thousands of one-track entities; the file beside it holds
    them under the same application and recording id, so a viewer given both merges them."""
    path, _, _ = recorded
    main, side = recording_entities(path, with_series=False), {c.entity_path for c in RrdReader(series_file(path)).stream()}
    assert not any(p.startswith("/tracks/") for p in main)
    assert side and all(p.startswith("/tracks/") for p in side - {"/__properties"})
    (a,), (b,) = RrdReader(path).recordings(), RrdReader(series_file(path)).recordings()
    assert (a.application_id, a.recording_id) == (b.application_id, b.recording_id)


def test_documented_entity_paths_exist(recorded):
    path, reports, _ = recorded
    present = recording_entities(path)
    expected = {"/" + p for p in E.world_entities()} | {"/" + p for p in E.STATS_ENTITIES}
    expected |= {"/" + E.WORLD, "/" + E.EGO_BODY, "/" + E.EVENTS, "/" + E.SCENES, "/" + E.FOCUS_ABOUT}
    expected |= {"/" + E.focus(k, s) for k in E.FOCUS_KINDS for s in ("imm", "det_score")}
    missing = expected - present
    assert not missing, sorted(missing)
    per_track = {p for p in present if p.startswith("/tracks/")}
    assert any(p.endswith("/imm") for p in per_track) and any(p.endswith("/dw") for p in per_track)
    assert any(p.endswith("/det_score") for p in per_track)
    # world: Z-up view coordinates and the class annotation context, static
    comps = set()
    for c in recording_chunks(path, "/world", static=True):
        comps |= set(c.to_record_batch().schema.names)
    assert "ViewCoordinates:xyz" in comps and "AnnotationContext:context" in comps
    # timelines: the run's frame counter and the sample time
    assert set(recording_chunks(path, "/world/tracks")[0].timeline_names) == {E.TIMELINE_FRAME, E.TIMELINE_TIME}
    import datetime

    times = recording_rows(path, "/world/tracks", E.TIMELINE_TIME)  # naive datetimes, UTC
    seconds = (times[3].replace(tzinfo=None) - datetime.datetime(1970, 1, 1)).total_seconds()
    assert abs(seconds - reports[3].frame.timestamp) < 1e-3


def _established(reports) -> list[set[int]]:
    """Per frame: the tracks confirmed or promoted, or matched to 2 detections, by the end of that frame."""
    hits: dict[int, int] = {}
    est: set[int] = set()
    out = []
    for r in reports:
        if r.frame.index == 0:
            hits, est = {}, set()
        for t in r.track_id[r.track_time_since_update == 0].tolist():
            hits[t] = hits.get(t, 0) + 1
        est |= {t for t, h in hits.items() if h >= 2}
        est |= {t for t, k in zip(r.events.track_id.tolist(), r.events.kind) if k in ("confirmed", "promoted")}
        out.append(set(est))
    return out


def test_track_boxes_per_frame_equal_the_reported_and_unreported_tracks(recorded):
    path, reports, _ = recorded
    centers = recording_rows(path, "/world/tracks", "Boxes3D:centers")
    labels = recording_rows(path, "/world/tracks", "Boxes3D:labels")
    un_labels = recording_rows(path, "/" + E.TRACKS_UNREPORTED, "Boxes3D:labels")
    est = _established(reports)
    assert sorted(centers) == list(range(len(reports)))
    for k, r in enumerate(reports):
        out = np.asarray(r.track_output, bool)
        assert len(centers[k]) == int(out.sum()), k
        np.testing.assert_allclose(np.array(centers[k], dtype=np.float64).reshape(-1, 3), r.track_box[out, :3],
                                   atol=1e-4)
        assert [int(s) for s in labels[k]] == r.track_id[out].tolist()  # the label is the id
        unrep = [t for t in r.track_id[~out].tolist() if t in est[k]]
        assert [int(s) for s in un_labels.get(k, [])] == unrep
    # detections split by preprocessing outcome, fused predictions of established tracks per frame
    kept = recording_rows(path, "/world/detections/kept", "Boxes3D:centers")
    filt = recording_rows(path, "/world/detections/filtered", "Boxes3D:labels")
    fused = recording_rows(path, "/world/predictions/fused", "Boxes3D:centers")
    for k, r in enumerate(reports):
        assert len(kept[k]) == int(np.count_nonzero(r.det_reason == 0))
        assert len(filt[k]) == int(np.count_nonzero(r.det_reason == 1))
        before = est[k - 1] if k > 0 and r.frame.index > 0 else set()
        assert len(fused[k]) == sum(t in before for t in r.pred_id.tolist())


def test_lidar_is_one_point_per_occupied_voxel_of_each_band(recorded):
    """Display points: a subset of the sweep holding exactly one point of every occupied voxel of the
    object band (fine grid), of the points above it and of the ground (coarse grids)."""
    from viewer import logger as L

    path, reports, _ = recorded
    above = recording_rows(path, "/world/lidar", "Points3D:positions")
    ground = recording_rows(path, "/" + E.LIDAR_GROUND, "Points3D:positions")
    for k in (0, 5, 17):
        r = reports[k]
        xyz = np.asarray(r.frame.points[:, :3], np.float32)
        h = xyz[:, 2] - np.float32(r.frame.ego_pose[2, 3])
        low, high = h < L.GROUND_BAND_M, h >= L.OBJECT_TOP_M
        a = np.array(above[k], np.float32).reshape(-1, 3)
        g = np.array(ground[k], np.float32).reshape(-1, 3)

        def n_voxels(p: np.ndarray, size: float) -> int:
            return len({tuple(v) for v in np.floor(p.astype(np.float64) / size).astype(np.int64).tolist()})

        expect_above = n_voxels(xyz[~low & ~high], L.VOXEL_BAND_M) + n_voxels(xyz[high], L.VOXEL_HIGH_M)
        assert len(a) == expect_above and len(g) == n_voxels(xyz[low], L.VOXEL_GROUND_M)
        assert len(a) + len(g) < len(xyz) / 3  # the point of decimating
        src = {tuple(p) for p in xyz.tolist()}
        assert all(tuple(p) in src for p in a.tolist()) and all(tuple(p) in src for p in g.tolist())
    # no per-point colour array: the colour is one static value per entity
    assert not any("Points3D:colors" in c.to_record_batch().schema.names
                   for e in ("/world/lidar", "/" + E.LIDAR_GROUND) for c in recording_chunks(path, e))


def _series(path: Path, entity: str) -> dict[int, list[float]]:
    return recording_rows(path, entity, "Scalars:scalars")


def _track_history(reports, tid: int):
    """frame -> (row in track_*, report) for one track."""
    out = {}
    for k, r in enumerate(reports):
        hit = np.flatnonzero(r.track_id == tid)
        if len(hit):
            out[k] = (int(hit[0]), r)
    return out


def _long_tracks(reports, n: int = 4) -> list[int]:
    life: dict[int, int] = {}
    for r in reports:
        for t in r.track_id[r.track_time_since_update == 0].tolist():
            life[t] = life.get(t, 0) + 1
    return sorted(life, key=lambda t: -life[t])[:n]


def test_model_probabilities_equal_the_trackers_and_sum_to_one(recorded):
    path, reports, _ = recorded
    for tid in _long_tracks(reports):
        logged = _series(path, E.track_imm(tid))
        hist = _track_history(reports, tid)
        assert sorted(logged) == sorted(hist), tid
        for k, (row, r) in hist.items():
            mu = np.array(logged[k])
            assert mu.shape == (len(r.model_names),)
            np.testing.assert_array_equal(mu, r.track_mu[row])
            assert abs(mu.sum() - 1.0) < 1e-9
        names = recording_rows(path, E.track_imm(tid), "SeriesLines:names")
        assert names[min(hist)] == list(reports[0].model_names)


def test_dw_series_equal_the_trackers_dw_scores(recorded):
    path, reports, _ = recorded
    th = reports[0].thresholds
    checked = 0
    for tid in _long_tracks(reports, 12):
        hist = _track_history(reports, tid)
        row0, r0 = next(iter(hist.values()))
        cname = TRACKING_CLASSES[int(r0.track_label[row0])]
        if cname not in th:
            continue
        logged = _series(path, E.track_dw(tid))
        assert sorted(logged) == sorted(hist)
        for k, (row, r) in hist.items():
            score, active, tentative = logged[k]
            assert score == float(r.track_score[row])
            assert (active, tentative) == th[cname]
        # the detection scores, at the frames a detection updated the track
        det = _series(path, E.track_det_score(tid))
        for k, (row, r) in hist.items():
            d = int(r.track_det[row])
            if d >= 0 and r.track_time_since_update[row] == 0:
                assert det[k] == [float(r.det_score_raw[d]), float(r.det_score[d])]
            else:
                assert k not in det
        checked += 1
    assert checked >= 2


def _texts(path: Path, entity: str) -> list[tuple[int, str, str]]:
    out = []
    for c in recording_chunks(path, entity):
        b = c.to_record_batch()
        out += [(f, t[0], lv[0]) for f, t, lv in zip(b.column(E.TIMELINE_FRAME).to_pylist(),
                                                     b.column("TextLog:text").to_pylist(),
                                                     b.column("TextLog:level").to_pylist())]
    return out


def test_events_stats_and_focus(recorded):
    path, reports, _ = recorded
    events, routine = _texts(path, "/events"), _texts(path, "/" + E.ROUTINE)
    n_events = sum(len(r.events) for r in reports)
    assert sum(t.startswith("track ") for _, t, _ in events + routine) == n_events  # every event, once
    assert all(lv == "DEBUG" for _, _, lv in routine) and all(lv != "DEBUG" for _, _, lv in events)
    n_born = sum(k == "born" for r in reports for k in r.events.kind)
    assert sum(" born " in t for _, t, _ in routine) == n_born and not any(" born " in t for _, t, _ in events)
    died = [t for _, t, _ in events + routine if " died: " in t]
    assert died and all(("DW" in t) or ("frames unmatched" in t) or ("tentative" in t) for t in died)
    assert all(int(t.split("hits)")[0].split(", ")[-1]) >= 3 for _, t, _ in events if " died: " in t)
    assert [f for f, t, _ in events if t.startswith("scene ")] == [0]
    assert [f for f, _, _ in _texts(path, "/" + E.SCENE_START)] == [0]
    det = _series(path, E.STATS_DETECTIONS)
    tracks = _series(path, E.STATS_TRACKS)
    for k, r in enumerate(reports):
        assert det[k][0] == len(r.det_reason) and det[k][3] == int(np.count_nonzero(r.det_reason == 0))
        assert tracks[k][0] + tracks[k][1] == r.n_live
    timing = _series(path, E.STATS_TIMING)
    assert len(timing[3]) == len(E.STATS_TIMING_SERIES) and timing[3][E.TIMING_STAGES.index("total")] > 0
    about = recording_rows(path, "/" + E.FOCUS_ABOUT, "TextDocument:text")
    assert about[0][0].startswith(f"# {reports[0].frame.scene}: frames 0 - 39")
    assert "switching" in about[0][0] and "died" in about[0][0]


def test_blueprint_is_in_the_file(recorded):
    path, _, _ = recorded
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    views = {}
    for c in RrdReader(path).stream(store=bp):
        b = c.to_record_batch()
        if "ViewBlueprint:class_identifier" in b.schema.names:
            cls = b.column("ViewBlueprint:class_identifier").to_pylist()[-1]
            origin = b.column("ViewBlueprint:space_origin").to_pylist()[-1]
            views.setdefault(str(cls[0] if isinstance(cls, list) else cls), []).append(
                str(origin[0] if isinstance(origin, list) else origin).lstrip("/"))
    assert E.EGO in views.get("3D", [])  # the chase camera's frame
    assert E.focus("switching", "imm") in views.get("TimeSeries", [])
    assert E.EVENTS in views.get("TextLog", []) and E.ERRORS in views.get("TextLog", [])
    assert set(E.STATS_ENTITIES) <= set(views.get("TimeSeries", []))


def test_flags_leave_out_points_and_ghosts(recorded, tmp_path):
    _, reports, _ = recorded
    path = tmp_path / "light.rrd"
    with RerunSink(path, points=False, ghosts=False) as sink:
        for r in reports[:12]:
            sink.on_frame(r)
    present = recording_entities(path)
    assert not any(p.startswith("/world/lidar") for p in present)
    assert not any(p.startswith("/world/predictions/C") for p in present)
    assert "/world/tracks" in present and "/world/predictions/fused" in present
    assert path.stat().st_size < recorded[0].stat().st_size / 4


def test_scenes_follow_one_another_and_are_listed(demo_scene, tmp_path):
    """Two scenes in one recording: consecutive `frame` ranges, a scene-start event each, listed in `scenes`."""
    import dataclasses

    frames = demo_scene.frames
    two = [dataclasses.replace(f, points=None) if k < 20 else
           dataclasses.replace(f, scene="second", index=k - 20, points=None) for k, f in enumerate(frames[:35])]
    path = tmp_path / "two.rrd"
    keep = Keep()
    run_tracker(two, load_tracker_config(TRACKER_CFG), [keep, RerunSink(path)])
    first = frames[0].scene
    assert sorted(recording_rows(path, "/world/tracks", "Boxes3D:centers")) == list(range(35))
    for c in recording_chunks(path, "/world/tracks"):  # a chunk never spans two scenes
        fr = c.to_record_batch().column(E.TIMELINE_FRAME).to_pylist()
        assert max(fr) < 20 or min(fr) >= 20
        assert set(c.timeline_names) == {E.TIMELINE_FRAME, E.TIMELINE_TIME}
    starts = {}
    for c in recording_chunks(path, "/events"):
        b = c.to_record_batch()
        for f, t in zip(b.column(E.TIMELINE_FRAME).to_pylist(), b.column("TextLog:text").to_pylist()):
            if t[0].startswith("scene "):
                starts[t[0].split()[1]] = f
    assert starts == {first: 0, "second": 20}
    doc = recording_chunks(path, "/" + E.SCENES, static=True)[-1].to_record_batch().column("TextDocument:text").to_pylist()
    assert f"| {first} | 0 - 19 | 20 |" in doc[-1][0] and "| second | 20 - 34 | 15 |" in doc[-1][0]
    about = recording_rows(path, "/" + E.FOCUS_ABOUT, "TextDocument:text")
    assert sorted(about) == [0, 20] and about[20][0].startswith("# second: frames 20 - 34")
    # per-track series of a track of the second scene are at its frames only
    tid = _long_tracks(keep.reports[20:], 1)[0]
    assert min(_series(path, E.track_imm(tid))) >= 20


def test_frames_without_detections_points_or_ground_truth(tmp_path):
    """Empty frames, missing points and ground truth: every entity is still logged, the file verifies."""
    from immmot.frames import Detections, Frame
    from immmot.tracker import Tracker

    tracker = Tracker(load_tracker_config(TRACKER_CFG))
    car = CLASS_INDEX["car"]
    path = tmp_path / "empty.rrd"
    with RerunSink(path) as sink:
        for k in range(6):
            if k in (2, 3):
                det = Detections.empty()
            else:
                boxes = np.array([[10.0 + 5 * k, 0.0, 0.8, 1.9, 4.6, 1.7, 0.0]])
                det = Detections(boxes, np.array([[10.0, 0.0]]), np.array([0.9]), np.array([car]))
            sink.on_frame(tracker.step(Frame("s", k, 0.5 * k, f"t{k}", np.eye(4), np.eye(4), det)))
    assert rrd_verify(path).returncode == 0
    boxes = recording_rows(path, "/world/tracks", "Boxes3D:centers")
    assert sorted(boxes) == list(range(6)) and len(boxes[0]) == 1
    assert recording_rows(path, "/world/lidar", "Points3D:positions")[0] == []  # points missing: an empty cloud
    assert recording_rows(path, "/" + E.LIDAR_GROUND, "Points3D:positions")[0] == []
    assert recording_rows(path, "/world/gt", "Boxes3D:centers")[4] == []


def test_without_footer_the_file_still_reads_back(recorded, tmp_path):
    _, reports, _ = recorded
    path = tmp_path / "nofooter.rrd"
    with RerunSink(path, footer=False, points=False) as sink:
        for r in reports[:12]:
            sink.on_frame(r)
    assert sorted(recording_rows(path, "/world/tracks", "Boxes3D:centers")) == list(range(12))
    assert rrd_verify(path).returncode != 0  # `rerun rrd verify` checks footers by default


# ----------------------------------------------------------------------------- files: overwrite, interrupts


def test_existing_recording_is_never_overwritten_without_force(tmp_path):
    path = tmp_path / "keep.rrd"
    path.write_bytes(b"precious")
    with pytest.raises(InputError, match="already exists"):
        RerunSink(path)
    assert path.read_bytes() == b"precious"
    with pytest.raises(InputError, match=r"\.rrd"):
        RerunSink(tmp_path / "x.txt")
    RerunSink(path, force=True).close()
    assert path.read_bytes() != b"precious" and rrd_verify(path).returncode == 0


def test_keyboard_interrupt_mid_scene_leaves_every_logged_frame(demo_scene, tmp_path):
    frames = demo_scene.frames
    stop = 17

    def interrupted():
        for k, f in enumerate(frames):
            if k == stop:
                raise KeyboardInterrupt
            yield f

    path = tmp_path / "interrupted.rrd"
    keep = Keep()
    sink = RerunSink(path)
    with pytest.raises(KeyboardInterrupt):
        run_tracker(interrupted(), load_tracker_config(TRACKER_CFG), [keep, sink])
    assert rrd_verify(path).returncode == 0
    centers = recording_rows(path, "/world/tracks", "Boxes3D:centers")
    assert sorted(centers) == list(range(stop))
    assert [len(centers[k]) for k in range(stop)] == [int(r.track_output.sum()) for r in keep.reports]
    tid = _long_tracks(keep.reports, 1)[0]
    assert len(_series(path, E.track_imm(tid))) == len(_track_history(keep.reports, tid))


def test_sigint_while_a_batch_is_being_sent_is_held_until_it_is_complete(demo_scene, tmp_path):
    """A real SIGINT in the middle of sending a batch: the batch completes, then KeyboardInterrupt."""
    frames = demo_scene.frames
    path = tmp_path / "mid_batch.rrd"
    keep = Keep()
    sink = RerunSink(path, batch_frames=10)
    real = sink.rec.send_columns
    calls = {"n": 0, "at": None}

    def send_columns(*a, **kw):
        calls["n"] += 1
        if calls["n"] == 30:  # inside the second batch (frames 10-19)
            calls["at"] = sink.frames_logged
            signal.raise_signal(signal.SIGINT)
        return real(*a, **kw)

    sink.rec.send_columns = send_columns
    old = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal, even if inherited ignored
    try:
        with pytest.raises(KeyboardInterrupt):
            run_tracker(frames, load_tracker_config(TRACKER_CFG), [keep, sink])
    finally:
        signal.signal(signal.SIGINT, old)
    n = sink.frames_logged
    assert calls["at"] == n == 20  # raised right after the frame whose batch it interrupted
    assert rrd_verify(path).returncode == 0
    assert sorted(recording_rows(path, "/world/tracks", "Boxes3D:centers")) == list(range(n))
    texts = [t for _, t, _ in _texts(path, "/events") + _texts(path, "/" + E.ROUTINE)]
    assert len(keep.reports) == n  # every event of the 20 frames, exactly once: nothing sent twice
    assert sum(t.startswith("track ") for t in texts) == sum(len(r.events) for r in keep.reports)


CHILD = CHILD_PROLOGUE + textwrap.dedent("""
    from viewer.logger import RerunSink

    root, out, cfg = sys.argv[1], sys.argv[2], sys.argv[3]
    dets, _ = load_detections(os.path.join(root, "detections.json"))

    def slow():
        for f in iter_frames(root, "v1.0-synth", "synth_val", dets, load_points=True):
            time.sleep(0.02)
            yield f

    sink = RerunSink(out)
    try:
        run_tracker(slow(), load_tracker_config(cfg), [sink, Progress()])
    except KeyboardInterrupt:
        print("interrupted after", sink.frames_logged, flush=True)
        sys.exit(130)
    print("finished", flush=True)
""")


def test_sigint_to_a_tracking_process_leaves_a_valid_recording(demo_scene, tmp_path):
    g = demo_scene.summary
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    out = tmp_path / "sigint.rrd"
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(script), str(g.root), str(out), str(TRACKER_CFG)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        seen = 0
        deadline = time.monotonic() + 90
        while seen < 8 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("logged"):
                seen = int(line.split()[1])
        assert seen >= 8, proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    n = int([ln for ln in rest.splitlines() if ln.startswith("interrupted after")][0].split()[-1])
    assert seen <= n < 40  # interrupted mid-scene, after every frame it reported
    assert rrd_verify(out).returncode == 0
    assert sorted(recording_rows(out, "/world/tracks", "Boxes3D:centers")) == list(range(n))


# ----------------------------------------------------------------------------- ground truth matching


def _gt(xy, labels, inst):
    n = len(xy)
    boxes = np.zeros((n, 7))
    boxes[:, :2] = xy
    boxes[:, 3:6] = (1.9, 4.6, 1.7)
    return GroundTruth(boxes, np.zeros((n, 2)), np.array(labels), tuple(inst), np.full(n, 10))


def test_gt_matching_counts_tp_fp_fn_and_id_switches():
    car, ped = CLASS_INDEX["car"], CLASS_INDEX["pedestrian"]
    m = GTMatcher(2.0)
    gt = _gt([[0, 0], [10, 0], [20, 0]], [car, car, ped], ["a", "b", "c"])
    trk = np.zeros((3, 7))
    trk[:, :2] = [[0.5, 0], [10, 3.0], [20, 0.2]]  # second too far, third matches the pedestrian
    res = m.match(gt, trk, np.array([car, car, ped]), np.array([7, 8, 9]))
    assert res.gt_status.tolist() == [GT_TP, GT_FN, GT_TP] and res.gt_track.tolist() == [7, -1, 9]
    assert (res.tp, res.fp, res.fn, res.idsw) == (2, 1, 1, 0)
    # class must agree: a pedestrian track on a car box is a FP and a FN
    res = m.match(gt, trk[:1], np.array([ped]), np.array([7]))
    assert (res.tp, res.fp, res.fn) == (0, 1, 3) and res.gt_track.tolist() == [-1, -1, -1]
    # the car "a" is now followed by track 11: an id switch, reported once
    res = m.match(gt, trk[:1], np.array([car]), np.array([11]))
    assert res.gt_status[0] == GT_IDSW and res.gt_prev_track[0] == 7
    res = m.match(gt, trk[:1], np.array([car]), np.array([11]))
    assert res.gt_status[0] == GT_TP
    # a kept correspondence wins over a closer newcomer (CLEAR-MOT), so no spurious switch
    two = np.zeros((2, 7))
    two[:, :2] = [[1.5, 0], [0.1, 0]]
    res = m.match(gt, two, np.array([car, car]), np.array([11, 12]))
    assert res.gt_track[0] == 11 and res.gt_status[0] == GT_TP and res.fp == 1
    m.reset()
    assert m.match(None, trk, np.array([car] * 3), np.array([1, 2, 3])).fp == 3


# ----------------------------------------------------------------------------- viewing: web, live, no display


def _get(url: str, timeout: float = 10.0):
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.status, dict(r.headers), r.read()


def test_web_viewer_serves_page_and_data_on_localhost(recorded):
    path = recorded[0]
    with WebServer(path, web_port=0, data_port=0) as srv:
        assert srv._httpd.server_address[0] == "127.0.0.1"
        status, _, page = _get(srv.page_url)
        assert status == 200 and b"<html" in page.lower()
        status, headers, data = _get(srv.data_url, timeout=30)
        assert status == 200 and data == path.read_bytes()
        assert headers.get("Access-Control-Allow-Origin") == "*"
        with pytest.raises(urllib.error.HTTPError):
            _get(srv.data_url.rsplit("/", 1)[0] + "/other.rrd")
        assert "url=http%3A%2F%2F127.0.0.1%3A" in srv.viewer_url
        page_url = srv.page_url
    with pytest.raises(OSError):
        _get(page_url, timeout=3)


def test_view_without_display_says_how_to_open(recorded, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    lines: list[str] = []
    assert view(recorded[0], out=lines.append) == 0
    assert "--web" in lines[0] and "rerun" in lines[0]
    with pytest.raises(InputError):
        view(recorded[0].parent / "missing.rrd", out=lines.append)


def test_connect_without_a_viewer_fails_fast(tmp_path):
    from conftest import free_port

    with pytest.raises(InputError, match="no Rerun viewer is listening"):
        RerunSink(tmp_path / "x.rrd", connect=str(free_port()))
    assert not (tmp_path / "x.rrd").exists()


def test_connect_streams_to_a_running_viewer(recorded, tmp_path):
    """--connect: a headless Rerun server (``rerun --save``) receives the live stream."""
    from conftest import free_port

    _, reports, _ = recorded
    port = free_port()
    saved = tmp_path / "live.rrd"
    server = subprocess.Popen([rerun_binary(), "--save", str(saved), "--port", str(port), "--bind", "127.0.0.1"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                              env={**os.environ, "CI": "1"})
    try:
        import socket

        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.1)
        sink = RerunSink(None, connect=str(port), points=False)
        for r in reports[:10]:
            sink.on_frame(r)
        sink.close()
        deadline = time.monotonic() + 20
        n = 0
        while time.monotonic() < deadline:
            time.sleep(0.5)
            try:
                n = len(recording_rows(saved, "/world/tracks", "Boxes3D:centers"))
            except Exception:  # the server may be mid-write
                n = 0
            if n == 10:
                break
        assert n == 10
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        try:
            server.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()


# ---------------------------------------------------------------------------- one recording per scene


def test_per_scene_writes_one_verified_recording_per_scene(demo_scene, tmp_path):
    frames = demo_scene.frames
    three = three_scenes(frames)
    folder = tmp_path / "runs" / "run"
    keep = Keep()
    sink = RerunSink(folder, per_scene=True)
    run_tracker(three, load_tracker_config(TRACKER_CFG), [keep, sink])
    names = [three[0].scene, "second", "third"]
    assert [f.name for f in sink.files] == [f"{n}.rrd" for n in names]
    assert sorted(p.name for p in folder.iterdir()) == sorted(f"{n}{x}" for n in names for x in (".rrd", ".tracks.rrd"))
    for k, f in enumerate(sink.files):
        res = rrd_verify(f)
        assert res.returncode == 0, res.stdout + res.stderr
        # only this scene's frames, the same numbering as in one file, and a full static layout
        assert sorted(recording_rows(f, "/world/tracks", "Boxes3D:centers")) == list(range(12 * k, 12 * k + 12))
        centers = recording_rows(f, "/world/tracks", "Boxes3D:centers")
        for j in range(12 * k, 12 * k + 12):
            assert len(centers[j]) == int(keep.reports[j].track_output.sum())
        assert "/" + E.WORLD in recording_entities(f)
        doc = recording_chunks(f, "/" + E.SCENES, static=True)[-1].to_record_batch().column("TextDocument:text").to_pylist()
        assert f"| {names[k]} | {12 * k} - {12 * k + 11} | 12 |" in doc[-1][0]
        assert sum(line.startswith(f"| {n} |") for n in names for line in doc[-1][0].splitlines()) == 1
    ids = {RrdReader(f).stream().to_chunks()[0].entity_path for f in sink.files}  # readable, distinct files
    assert ids
    # a folder of recordings is what `view` and the web server take
    with WebServer(folder, web_port=0, data_port=0) as srv:
        assert [Path(u).name for u in srv.data_urls] == [f.name for f in sink.files]
        for u, f in zip(srv.data_urls, sink.files):
            status, _, data = _get(u, timeout=30)
            assert status == 200 and data == f.read_bytes()
        assert srv.viewer_url.count("url=") == 3


def test_per_scene_folder_rules(tmp_path):
    with pytest.raises(InputError, match="needs a folder, not a .rrd"):
        RerunSink(tmp_path / "x.rrd", per_scene=True)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "scene-0001.rrd").write_bytes(b"old")
    with pytest.raises(InputError, match="not empty; pass --force"):
        RerunSink(busy, per_scene=True)
    assert (busy / "scene-0001.rrd").read_bytes() == b"old"
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not recordings \\(notes.txt\\)"):
        RerunSink(busy, per_scene=True, force=True)
    assert (busy / "notes.txt").read_text() == "mine" and (busy / "scene-0001.rrd").exists()
    (busy / "notes.txt").unlink()
    RerunSink(busy, per_scene=True, force=True).close()
    assert list(busy.iterdir()) == []
    with pytest.raises(InputError, match="no --connect"):
        RerunSink(tmp_path / "live", per_scene=True, connect="9876")


def test_per_scene_interrupt_leaves_finished_scenes_and_the_current_one(demo_scene, tmp_path):
    frames = demo_scene.frames
    three = three_scenes(frames)
    folder = tmp_path / "run"

    def interrupted():
        for k, f in enumerate(three):
            if k == 17:
                raise KeyboardInterrupt
            yield f

    sink = RerunSink(folder, per_scene=True)
    with pytest.raises(KeyboardInterrupt):
        run_tracker(interrupted(), load_tracker_config(TRACKER_CFG), [sink])
    assert len(sink.files) == 2
    for f, want in zip(sink.files, (list(range(12)), list(range(12, 17)))):
        assert rrd_verify(f).returncode == 0
        assert sorted(recording_rows(f, "/world/tracks", "Boxes3D:centers")) == want


def test_per_scene_repeated_scene_name_gets_its_own_file(demo_scene, tmp_path):
    import dataclasses

    frames = demo_scene.frames
    names = ["a", "b", "a"]
    run = [dataclasses.replace(f, scene=names[k // 6], index=k % 6, points=None) for k, f in enumerate(frames[:18])]
    sink = RerunSink(tmp_path / "rep", per_scene=True)
    run_tracker(run, load_tracker_config(TRACKER_CFG), [sink])
    assert [f.name for f in sink.files] == ["a.rrd", "b.rrd", "a-2.rrd"]
    assert sorted(recording_rows(sink.files[2], "/world/tracks", "Boxes3D:centers")) == list(range(12, 18))


# ----------------------------------------------------------------------------- errors first, stories, focus


def _error_rows(path: Path) -> list[dict]:
    rows = []
    for c in recording_chunks(path, "/" + E.ERRORS):
        b = c.to_record_batch()
        cols = {k: b.column(k).to_pylist() for k in (*E.ERROR_FIELDS, E.TIMELINE_FRAME, "TextLog:level")}
        for i in range(b.num_rows):
            rows.append({k: (v[i][0] if isinstance(v[i], list) else v[i]) for k, v in cols.items()})
    return rows


def test_error_index_equals_an_independent_replay_of_the_matching(recorded):
    """Id switches and FN runs recomputed from the reports with a fresh matcher; FP rows and deaths checked
    against the reports; levels: ERROR for id switches, WARN for the rest."""
    path, reports, _ = recorded
    rows = _error_rows(path)
    by_kind = {k: [r for r in rows if r["kind"] == k] for k in E.ERROR_KINDS}
    assert set(r["kind"] for r in rows) <= set(E.ERROR_KINDS) and by_kind["fn"]
    m = GTMatcher(2.0)
    idsw, fn_frames, matched_ever, reported_unmatched = [], {}, set(), set()
    for k, r in enumerate(reports):
        out = np.flatnonzero(r.track_output)
        gm = m.match(r.frame.gt, r.track_box[out], r.track_label[out], r.track_id[out])
        for j in gm.id_switches.tolist():
            idsw.append((k, int(gm.gt_track[j]), int(gm.gt_prev_track[j])))
        for j, st in enumerate(gm.gt_status.tolist()):
            fn_frames.setdefault(r.frame.gt.instance[gm.gt_rows[j]], []).append((k, st == GT_FN))
        matched_ever |= set(r.track_id[out[gm.track_gt >= 0]].tolist())
        reported_unmatched |= {(k, t) for t in r.track_id[out[gm.fp_rows]].tolist()}
    assert sorted((r["frame"], r["track"], r["other_track"]) for r in by_kind["idsw"]) == sorted(idsw)
    fn_runs = []
    for inst, obs in fn_frames.items():
        fr = [f for f, _ in obs]
        miss = np.array([x for _, x in obs])
        d = np.diff(np.r_[0, miss.astype(int), 0])
        fn_runs += [(fr[a], fr[b - 1], inst) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]
    assert sorted((r["frame"], r["last_frame"], r["gt"]) for r in by_kind["fn"]) == sorted(fn_runs)
    for r in by_kind["fp"]:
        assert all((f, r["track"]) in reported_unmatched for f in range(r["frame"], r["last_frame"] + 1))
    died = {t: k for k, r in enumerate(reports) for t in r.died_id.tolist()}
    assert sorted(r["track"] for r in by_kind["death"]) == sorted(t for t in died if t in matched_ever)
    assert all(r["frame"] == died[r["track"]] for r in by_kind["death"])
    assert all(r["TextLog:level"] == ("ERROR" if r["kind"] == "idsw" else "WARN") for r in rows)
    assert all(np.isfinite(r["x"]) and np.isfinite(r["y"]) for r in rows)
    # every track an error event names has its plots and story
    plotted = {E.track_id_of(p) for p in recording_entities(path) if p.endswith("/story")}
    named = {t for r in rows for t in (r["track"], r["other_track"]) if t >= 0}
    assert named <= plotted, sorted(named - plotted)


def test_every_plotted_track_has_a_story_that_follows_its_reports(recorded):
    path, reports, _ = recorded
    tid = _long_tracks(reports, 1)[0]
    (chunk,) = recording_chunks(path, "/" + E.track_story(tid))
    b = chunk.to_record_batch()
    assert b.column(E.TIMELINE_FRAME).to_pylist() == [0]  # at the scene's first frame: shown wherever the cursor is
    story = b.column("TextDocument:text").to_pylist()[0][0]
    hist = _track_history(reports, tid)
    first, last = min(hist), max(hist)
    assert story.startswith(f"# Track {tid} (")
    assert f"**Born** at frame {first}" in story
    n_rep = sum(bool(r.track_output[row]) for row, r in hist.values())
    assert f"**Reported** in {n_rep} frames" in story
    hits = sum(int(r.track_time_since_update[row] == 0) for row, r in hist.values())
    assert f"({last - first + 1} frames): matched in {hits} " in story
    died = [k for k, r in enumerate(reports) if tid in r.died_id.tolist()]
    assert (f"**Died** at frame {died[0]}" in story) if died else ("at the end of the scene" in story)
    plotted = {E.track_id_of(p) for p in recording_entities(path) if p.startswith("/tracks/")}
    assert plotted == {E.track_id_of(p) for p in recording_entities(path) if p.endswith("/story")}
    assert all(p.split("/")[2].isdigit() and len(p.split("/")[2]) == E.TRACK_ID_DIGITS
               for p in recording_entities(path) if p.startswith("/tracks/"))


def test_focus_series_start_each_scene_with_a_break(demo_scene, tmp_path):
    """Two scenes: every focus series has a NaN row at each scene's first frame, so no line joins two scenes."""
    import dataclasses

    frames = demo_scene.frames
    two = [dataclasses.replace(f, points=None) if k < 20 else
           dataclasses.replace(f, scene="second", index=k - 20, points=None) for k, f in enumerate(frames[:40])]
    path = tmp_path / "two.rrd"
    run_tracker(two, load_tracker_config(TRACKER_CFG), [RerunSink(path)])
    for kind in E.FOCUS_KINDS:
        got = [(f, v) for c in recording_chunks(path, "/" + E.focus(kind, "imm")) for f, v in
               zip(c.to_record_batch().column(E.TIMELINE_FRAME).to_pylist(),
                   c.to_record_batch().column("Scalars:scalars").to_pylist())]
        breaks = sorted(f for f, v in got if np.isnan(v).all())
        assert breaks == [0, 20], kind
        assert all(not np.isnan(v).any() for f, v in got if (f, v) not in [(b, v) for b in breaks])


def test_blueprint_hides_the_noise_and_plays_at_the_source_rate(tmp_path):
    from viewer.blueprint import HIDDEN_BY_DEFAULT
    from viewer.cli_support import make_sink

    path = tmp_path / "ten.rrd"
    make_sink(path, frame_rate=10.0).close()
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    hidden, fps = set(), []
    for c in RrdReader(path).stream(store=bp):
        b = c.to_record_batch()
        names = b.schema.names
        if "EntityBehavior:visible" in names and not np.ravel(b.column("EntityBehavior:visible").to_pylist()[-1])[0]:
            hidden.add(c.entity_path.split("/overrides/", 1)[1].rsplit("/visualizers", 1)[0])
        fps += [float(np.ravel(v)[0]) for n in names if n == "TimePanelBlueprint:fps" for v in b.column(n).to_pylist()]
    assert hidden == set(HIDDEN_BY_DEFAULT)
    assert fps == [10.0]


def test_viewer_readme_documents_every_entity():
    text = (ROOT / "viewer" / "README.md").read_text()
    paths = [*E.world_entities(points="voxel"), *E.STATS_ENTITIES, E.EVENTS, E.ROUTINE, E.ERRORS, E.SCENE_START,
             E.SCENES, E.FOCUS_ABOUT, E.EGO_BODY]
    text += "".join(f"\n    {E.pred_model(m)} " for m in E.MODEL_NAMES if f"{E.PREDICTIONS}/{{CV,CA,CTRV,CTRA}}" in text)
    missing = [p for p in paths if f"\n    {p} " not in text]
    assert not missing, missing
    assert all(f in text for f in E.ERROR_FIELDS)

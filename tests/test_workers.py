"""Scene-parallel tracking (``immmot track --workers N``, immmot/app/parallel.py).

The claim: N worker processes give what one process gives. Results byte for byte (track ids
included: they count across scenes), the per-scene recordings with the same tracks under the
same ids, a worker's failure as one error line naming its scene with nothing written. The
premise of the recording pass, that a tracker started at ``first_id`` decides exactly what one
started at 0 does with every id shifted, is tested on its own.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from immmot.app.cli import app
from immmot.app.pipeline import RecordingOptions, track
from immmot.config.tree import TrackerConfig
from immmot.data.nuscenes.results import TrackingResults
from immmot.errors import InputError
from immmot.frames import Detections, Frame
from immmot.run import Progress, run_tracker
from immmot.tracker import Tracker

from conftest import Keep, one_error_line, recording_entities

pytestmark = pytest.mark.skipif("fork" not in __import__("multiprocessing").get_all_start_methods(),
                                reason="scene-parallel tracking forks its workers")


@pytest.fixture(scope="module")
def world(synth_worlds):
    """Three 10 s scenes of the demo world (60 key frames), no point clouds."""
    return synth_worlds.get("world.n_scenes=3", "world.scene_duration_s=10", "points=false", points=False)


def _track(world, out: Path, *args: str):
    r = CliRunner().invoke(app, ["track", "--dataroot", str(world.summary.root), "--detections",
                                 str(world.summary.detections_path), "--out", str(out), *args])
    return r


@pytest.fixture(scope="module")
def serial(world, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serial")
    r = _track(world, tmp / "results.json", "--rrd", str(tmp / "rec"), "--rrd-per-scene", "--no-points")
    assert r.exit_code == 0, r.output
    return tmp


def test_results_byte_identical_to_one_process(world, serial, tmp_path):
    for workers in ("2", "3"):
        out = tmp_path / f"w{workers}.json"
        r = _track(world, out, "--workers", workers)
        assert r.exit_code == 0, r.output
        assert out.read_bytes() == (serial / "results.json").read_bytes(), f"--workers {workers}"
        assert f"({workers} worker processes)" in r.output


def test_ids_unique_across_the_run(world, serial):
    """Every track id belongs to one scene only, and later scenes have larger ids (they count across scenes)."""
    res = json.loads((serial / "results.json").read_text())["results"]
    scene_of = {f.token: f.scene for f in world.frames}
    scenes_of_id: dict[str, set] = {}
    for token, boxes in res.items():
        for b in boxes:
            scenes_of_id.setdefault(b["tracking_id"], set()).add(scene_of[token])
    assert len({s for v in scenes_of_id.values() for s in v}) == 3
    assert all(len(v) == 1 for v in scenes_of_id.values())
    order = {s: k for k, s in enumerate(dict.fromkeys(f.scene for f in world.frames))}
    by_scene: dict[int, list[int]] = {}
    for tid, (s,) in scenes_of_id.items():
        by_scene.setdefault(order[s], []).append(int(tid))
    assert max(by_scene[0]) < min(by_scene[1]) and max(by_scene[1]) < min(by_scene[2])


def test_per_scene_recordings_show_the_results_ids(world, serial, tmp_path):
    out = tmp_path / "results.json"
    r = _track(world, out, "--workers", "2", "--rrd", str(tmp_path / "rec"), "--rrd-per-scene", "--no-points")
    assert r.exit_code == 0, r.output
    assert out.read_bytes() == (serial / "results.json").read_bytes()
    files = sorted(p.name for p in (tmp_path / "rec").iterdir())
    assert files == sorted(p.name for p in (serial / "rec").iterdir())
    assert not any(n.startswith(".") for n in files), files  # no temporary file left
    res = json.loads(out.read_text())["results"]
    reported: dict[str, set[int]] = {}
    for fr in world.frames:
        reported.setdefault(fr.scene, set()).update(int(b["tracking_id"]) for b in res[fr.token])
    for f in sorted((tmp_path / "rec").glob("*.rrd")):
        if f.name.endswith(".tracks.rrd"):
            continue
        par = recording_entities(f)  # the per-track series tracks/{id}/... (of established tracks) included
        assert par == recording_entities(serial / "rec" / f.name), f.name
        shown = {int(e.split("/")[2]) for e in par if e.startswith("/tracks/") and e.count("/") >= 3}
        others = set().union(*(v for s, v in reported.items() if s != f.stem))
        assert shown & reported[f.stem] and not shown & others, f.stem


def test_first_id_shifts_ids_and_nothing_else(world):
    """A tracker started at first_id decides what one started at 0 does: every report equal, ids shifted."""
    frames = [f for f in world.frames if f.scene == world.frames[0].scene]
    a, b = Keep(), Keep()
    sa = run_tracker(frames, TrackerConfig(), [a])
    sb = run_tracker(frames, TrackerConfig(), [b], first_id=1000)
    assert sa.next_id > 0 and sb.next_id == sa.next_id + 1000
    assert len(a.reports) == len(b.reports) == len(frames)
    id_fields = {"pred_id", "track_id", "died_id"}
    for ra, rb in zip(a.reports, b.reports):
        for f in dataclasses.fields(ra):
            va, vb = getattr(ra, f.name), getattr(rb, f.name)
            if f.name in id_fields:
                np.testing.assert_array_equal(np.asarray(va) + 1000, vb, err_msg=f.name)
            elif f.name == "events":
                np.testing.assert_array_equal(va.track_id + 1000, vb.track_id)
                assert va.kind == vb.kind and va.reason == vb.reason
            elif isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb, err_msg=f.name)
    with pytest.raises(ValueError, match="first_id"):
        Tracker(first_id=-1)


# ----------------------------------------------------------------------------- errors


class ScenesSource:
    """Three scenes of two cars each (12 frames at 2 Hz); ``fail_scene``'s frames raise an InputError."""

    name = "scenes"
    frame_rate = 2.0
    n_frames = 36

    def __init__(self, fail_scene: int | None = None, die_scene: int | None = None,
                 interrupt_mark: Path | None = None) -> None:
        self.fail_scene, self.die_scene = fail_scene, die_scene
        self.interrupt_mark = interrupt_mark  # scene s2's second pass (the recording's) sends the parent a Ctrl-C

    def describe(self) -> list[str]:
        return []

    def scene_sizes(self) -> list[tuple[str, int]]:
        return [(f"s{k}", 12) for k in range(3)]

    def frames(self, load_points: bool, only=None):
        for k in range(3) if only is None else sorted(only):
            for i in range(12):
                if k == self.fail_scene and i == 5:
                    raise InputError(f"frame {i}: broken record")
                if k == self.die_scene and i == 5:
                    os.kill(os.getpid(), signal.SIGKILL)
                if k == 2 and i == 5 and self.interrupt_mark is not None:
                    if self.interrupt_mark.exists():
                        os.kill(os.getppid(), signal.SIGINT)
                        time.sleep(30)  # the parent terminates this worker
                    self.interrupt_mark.touch()
                t = 0.5 * i
                boxes = np.array([[10 + 10 * t, 0, 0, 1.9, 4.6, 1.7, 0.0], [10 + 10 * t, 8, 0, 1.9, 4.6, 1.7, 0.0]])
                dets = Detections(boxes, np.tile([10.0, 0.0], (2, 1)), np.array([0.9, 0.8]),
                                  np.zeros(2, np.int64) + 2)
                yield Frame(scene=f"s{k}", index=i, timestamp=t, token=f"s{k}-{i:03d}", ego_pose=np.eye(4),
                            lidar_pose=np.eye(4), detections=dets)

    def results_writer(self) -> TrackingResults:
        return TrackingResults({"use_lidar": True})

    def metric_names(self) -> tuple[str, ...]:
        return ()

    def describe_results(self, writer, out: Path) -> str:
        return f"wrote {out}"


def _run(source, out: Path, workers: int, **kw):
    return track(source, TrackerConfig(), out, workers=workers, progress=False, echo=lambda s: None, **kw)


def test_in_memory_source_equals_one_process(tmp_path):
    _run(ScenesSource(), tmp_path / "one.json", 1)
    _run(ScenesSource(), tmp_path / "two.json", 2)
    assert (tmp_path / "one.json").read_bytes() == (tmp_path / "two.json").read_bytes()
    ids = {b["tracking_id"] for v in json.loads((tmp_path / "two.json").read_text())["results"].values() for b in v}
    assert len(ids) == 6  # two cars in each of three scenes, each its own id


def test_a_failing_scene_is_one_error_naming_it(tmp_path):
    out = tmp_path / "results.json"
    with pytest.raises(InputError, match=r"^scene s1: frame 5: broken record$"):
        _run(ScenesSource(fail_scene=1), out, 2)
    assert list(tmp_path.iterdir()) == []  # nothing written, no work folder left


def test_a_dying_worker_is_reported(tmp_path):
    from immmot.app.parallel import WorkerError

    with pytest.raises(WorkerError, match=r"scene s2: its worker process ended without a result \(signal SIGKILL\)"):
        _run(ScenesSource(die_scene=2), tmp_path / "results.json", 2)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_recording_keeps_only_finished_scenes(tmp_path):
    """Ctrl-C during the recording pass: the workers stop, no results, the finished scenes' recordings in
    ``rec.partial/`` (whole files, each loadable) and nothing of the unfinished ones."""
    from rerun.chunk import RrdReader

    out, rec = tmp_path / "out" / "results.json", tmp_path / "out" / "rec"
    # Python's own Ctrl-C handler for the test (a pytest-xdist worker process ignores SIGINT)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            _run(ScenesSource(interrupt_mark=tmp_path / "mark"), out, 2,
                 recording=RecordingOptions(rrd=rec, per_scene=True, points="none"))
    finally:
        signal.signal(signal.SIGINT, previous)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["rec.partial"]
    kept = sorted(p.name for p in (tmp_path / "out" / "rec.partial").iterdir())
    assert kept and set(kept) <= {"s0.rrd", "s0.tracks.rrd", "s1.rrd", "s1.tracks.rrd"}, kept
    for name in kept:
        assert list(RrdReader(str(tmp_path / "out" / "rec.partial" / name)).stream().to_chunks()), name
    assert not [p for p in __import__("multiprocessing").active_children() if p.name.startswith("immmot-scene")]


def test_workers_refuse_one_recording_file_and_live_streams(tmp_path):
    with pytest.raises(InputError, match="--rrd-per-scene"):
        _run(ScenesSource(), tmp_path / "r.json", 2, recording=RecordingOptions(rrd=tmp_path / "one.rrd"))
    with pytest.raises(InputError, match="--connect"):
        _run(ScenesSource(), tmp_path / "r.json", 2, recording=RecordingOptions(connect="127.0.0.1:9"))
    with pytest.raises(InputError, match="--workers must be an integer >= 1"):
        _run(ScenesSource(), tmp_path / "r.json", 0)
    assert list(tmp_path.iterdir()) == []


def test_cli_workers_errors_are_one_line(world, tmp_path):
    one_error_line(_track(world, tmp_path / "r.json", "--workers", "2", "--rrd", str(tmp_path / "a.rrd")))
    one_error_line(_track(world, tmp_path / "r.json", "--workers", "0"))
    assert list(tmp_path.iterdir()) == []


def test_progress_counts_frames_and_scenes_of_interleaved_workers():
    p = Progress(36, enabled=False)
    p.advance(3, "s0", new_scene=True)
    p.advance(4, "s1", new_scene=True)
    p.advance(9, "s0", new_scene=False)
    assert (p.frames, p.scenes) == (16, 2)
    p.advance(1, "s0")  # serial use: a new scene when the name changes
    p.advance(1, "s2")
    assert (p.frames, p.scenes) == (18, 3)


def test_kitti_sequences_in_parallel_equal_one_process(tmp_path):
    """KITTI: sequences are the scenes; the result folders are byte-identical (ids counting across sequences)."""
    import shutil

    from immmot.app.sources import KittiSource, kitti_config
    from immmot.paths import shared_data_dir

    kitti = shared_data_dir() / "kitti"
    det = kitti / "detection" / "pointrcnn_Car_val" / "0001.txt"
    if not det.is_file():
        pytest.skip(f"the shipped KITTI sequence is not here ({det})")
    root, calib = tmp_path / "det", tmp_path / "calib"
    (root / "pointrcnn_Car_val").mkdir(parents=True)
    calib.mkdir()
    lines = [ln for ln in det.read_text().splitlines() if int(ln.split(",")[0]) < 30]
    for s, text in (("0001", lines), ("0002", []), ("0003", lines[::2])):
        (root / "pointrcnn_Car_val" / f"{s}.txt").write_text("".join(ln + "\n" for ln in text))
        shutil.copy(kitti / "calib" / "0001.txt", calib / f"{s}.txt")
    outs = {}
    for workers in (1, 2):
        source = KittiSource(root, calib=calib, split="val")
        outs[workers] = tmp_path / f"out{workers}"
        track(source, kitti_config(source.layout.classes), outs[workers], workers=workers, progress=False,
              echo=lambda s: None)
    names = sorted(p.name for p in outs[1].iterdir())
    assert names == sorted(p.name for p in outs[2].iterdir()) and "0003.txt" in names
    for n in names:
        assert (outs[1] / n).read_bytes() == (outs[2] / n).read_bytes(), n
    assert (outs[2] / "0001.txt").read_text() and (outs[2] / "0003.txt").read_text()

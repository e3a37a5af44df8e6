"""KITTI tracking end to end: score mapping, results format, empty sequences, atomic output, CLI errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from immmot.app.cli import app
from immmot.data.kitti.calib import image_boxes, observation_angle
from immmot.app import sources
from immmot.app.pipeline import RecordingOptions, track
from immmot.app.sources import KittiSource, kitti_config
from immmot.data.kitti.reader import SCORE_TEMPERATURE, map_score, unmap_score
from immmot.data.kitti.results import MARKER
from immmot.data.kitti.txt import read_kitti_tracking, read_kitti_txt_table
from immmot.errors import ConfigError
from immmot.paths import shared_data_dir

KITTI = shared_data_dir() / "kitti"
DET = KITTI / "detection"
TYPES = {"Car", "Pedestrian", "Cyclist"}


@pytest.fixture(scope="module")
def shipped_run(tmp_path_factory):
    """The shipped sequence 0001, all three classes, through the CLI, with --eval."""
    out = tmp_path_factory.mktemp("kitti") / "results"
    r = CliRunner().invoke(app, ["track", "--kitti-detections", str(DET), "--kitti-calib", str(KITTI / "calib"),
                                 "--kitti-labels", str(KITTI / "label_02"), "--split", "val", "--seqs", "0001",
                                 "--out", str(out), "--eval"])
    assert r.exit_code == 0, r.output
    return out, r.output


def _small_root(tmp: Path, frames: int = 30, seqs=("0001",), empty=()) -> tuple[Path, Path]:
    """A small copy of the real layout: the first ``frames`` frames of the real car detections."""
    root, calib = tmp / "det", tmp / "calib"
    (root / "pointrcnn_Car_val").mkdir(parents=True)
    calib.mkdir()
    lines = (DET / "pointrcnn_Car_val" / "0001.txt").read_text().splitlines()
    keep = [ln for ln in lines if int(ln.split(",")[0]) < frames]
    for s in seqs:
        (root / "pointrcnn_Car_val" / f"{s}.txt").write_text("" if s in empty else "\n".join(keep) + "\n")
        shutil.copy(KITTI / "calib" / "0001.txt", calib / f"{s}.txt")
    return root, calib


# ----------------------------------------------------------------------------- scores


def test_score_mapping_is_monotonic_and_in_unit_interval() -> None:
    raw = np.concatenate([read_kitti_txt_table(DET / f"pointrcnn_{c}_val" / "0001.txt").score for c in TYPES])
    grid = np.concatenate([np.linspace(-50, 50, 10001), np.sort(raw), [-1e300, -1e4, 1e4, 1e300]])
    grid.sort()
    s = map_score(grid)
    assert np.isfinite(s).all() and (s >= 0).all() and (s <= 1).all()
    assert (np.diff(s) >= 0).all()
    m = map_score(np.sort(raw))
    assert (np.diff(m) >= 0).all() and (m > 0).all() and (m < 1).all()
    assert (np.diff(map_score(np.linspace(-20, 20, 401))) > 0).all()  # strictly inside the real range
    assert map_score(0.0) == 0.5  # the detector's decision boundary
    assert map_score(raw.max()) < 0.99  # no saturation on real scores (module doc of immmot.data.kitti.reader)
    np.testing.assert_allclose(map_score(-0.847), 1 / (1 + np.exp(0.847 / SCORE_TEMPERATURE)))
    np.testing.assert_allclose(unmap_score(map_score(np.sort(raw))), np.sort(raw), atol=1e-9)


# ----------------------------------------------------------------------------- the shipped sequence


def test_results_format_every_line(shipped_run) -> None:
    out, _ = shipped_run
    labels = read_kitti_tracking(KITTI / "label_02" / "0001.txt")
    n_frames = labels.frame.max() + 1
    lines = (out / "0001.txt").read_text().splitlines()
    assert len(lines) > 2000
    for ln in lines:
        f = ln.split(" ")
        assert len(f) == 18, ln
        assert f[2] in TYPES
        assert f[0].isdigit() and int(f[0]) < n_frames
        assert f[1].isdigit()
        float(f[5]), [float(v) for v in f[6:]]
    res = read_kitti_tracking(out / "0001.txt", results=True)
    assert set(res.type) == TYPES
    x1, y1, x2, y2 = res.bbox2d.T
    assert ((0 <= x1) & (x1 < x2) & (x2 <= 1241) & (0 <= y1) & (y1 < y2) & (y2 <= 374)).all()
    assert ((res.score >= 0) & (res.score <= 1)).all() and res.score.std() > 0.05
    assert (res.h > 0).all() and (res.w > 0).all() and (res.l > 0).all()
    # the image box is the projection of the written 3D box; alpha follows from rot_y and the position
    bb, vis = image_boxes(np.loadtxt(KITTI / "calib" / "0001.txt", usecols=range(1, 13), max_rows=3)[2].reshape(3, 4),
                          res.h, res.w, res.l, res.x, res.y, res.z, res.rot_y)
    assert vis.all()
    assert np.abs(bb - res.bbox2d).max() < 0.1  # the 3D fields are written to 0.1 mm
    d = np.angle(np.exp(1j * (observation_angle(res.x, res.z, res.rot_y) - res.alpha)))
    assert np.abs(d).max() < 1e-4
    assert (res.frame[1:] >= res.frame[:-1]).all()  # frame order


def test_track_ids_unique_per_frame_and_class_stable(shipped_run) -> None:
    out, _ = shipped_run
    res = read_kitti_tracking(out / "0001.txt", results=True)
    pairs = set()
    for f, i in zip(res.frame.tolist(), res.track_id.tolist()):
        assert (f, i) not in pairs, f"track {i} twice in frame {f}"
        pairs.add((f, i))
    for i in np.unique(res.track_id):  # a track keeps its class
        assert len(set(res.type[res.track_id == i])) == 1


def test_shipped_run_prints_speed_table_and_writes_metrics(shipped_run) -> None:
    out, text = shipped_run
    assert "frames/s" in text and "MOTA" in text and "Car" in text
    assert (out / "kitti_metrics.json").is_file() and (out / MARKER).is_file()
    assert "sAMOTA" in text and "HOTA" in text
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".results")]  # temp folders gone


# ----------------------------------------------------------------------------- small layouts


def _track(root: Path, out: Path, calib: Path, rrd: Path | None = None):
    """The pipeline on a KITTI layout, quietly: (source, run)."""
    source = KittiSource(root, calib=calib, split="val")
    run = track(source, kitti_config(source.layout.classes), out, recording=RecordingOptions(rrd=rrd),
                progress=False, echo=lambda s: None)
    return source, run


def test_empty_sequences_are_written(tmp_path) -> None:
    root, calib = _small_root(tmp_path, seqs=("0001", "0002", "0003"), empty=("0002",))
    source, _ = _track(root, tmp_path / "out", calib)
    assert source.layout.seqs == ("0001", "0002", "0003") and source.layout.classes == ("Car",)
    assert (tmp_path / "out" / "0002.txt").read_text() == ""
    a = (tmp_path / "out" / "0001.txt").read_text().splitlines()
    c = (tmp_path / "out" / "0003.txt").read_text().splitlines()
    assert len(a) > 50 and len(a) == len(c)  # same detections, same tracks (ids keep counting across sequences)
    ids_a = {ln.split()[1] for ln in a}
    assert not ids_a & {ln.split()[1] for ln in c}


def test_output_is_atomic_and_force_rules(tmp_path) -> None:
    root, calib = _small_root(tmp_path, seqs=("0001", "0002"))
    bad = root / "pointrcnn_Car_val" / "0002.txt"
    bad.write_text(bad.read_text() + "29,2,1,2,3,4,0.5,1.5,1.6,3.9,1,1.6,20,0.1\n")  # 14 fields, last line
    r = CliRunner().invoke(app, ["track", "--kitti-detections", str(root), "--kitti-calib", str(calib),
                                 "--split", "val", "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "0002.txt: line" in r.output and "expected 15" in r.output
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]
    # a good run, then no overwrite without --force, then --force replaces it
    bad.unlink()
    shutil.copy(root / "pointrcnn_Car_val" / "0001.txt", bad)
    args = ["track", "--kitti-detections", str(root), "--kitti-calib", str(calib), "--split", "val",
            "--out", str(tmp_path / "out")]
    assert CliRunner().invoke(app, args).exit_code == 0
    first = (tmp_path / "out" / "0001.txt").read_text()
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2 and "already exists" in r.output
    r = CliRunner().invoke(app, args + ["--force", "--kitti-classes", "Car"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "out" / "0001.txt").read_text() == first  # deterministic
    # --force never replaces a folder this writer did not make
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    r = CliRunner().invoke(app, args[:-1] + [str(other), "--force"])
    assert r.exit_code == 2 and "not made by immmot" in r.output
    assert (other / "notes.txt").read_text() == "keep me"


def test_recording_of_a_small_run(tmp_path) -> None:
    root, calib = _small_root(tmp_path, frames=10)
    rrd = tmp_path / "k.rrd"
    _, run = _track(root, tmp_path / "out", calib, rrd=rrd)
    assert rrd.is_file() and rrd.stat().st_size > 0 and run.stats.frames == 10


def test_class_configs_combine_and_shared_keys_must_agree(tmp_path) -> None:
    cfg = kitti_config(["Car", "Pedestrian", "Cyclist"])
    car, ped = cfg.lifecycle.classes["car"].output, cfg.lifecycle.classes["pedestrian"].output
    assert (car.coast_frames, car.report_first_frames) == (0, 3)  # each class's own file: the car's
    assert (ped.coast_frames, ped.coast_score_decay) == (1, 0.3)  # and the pedestrian's
    assert cfg.motion.classes["pedestrian"].imm.models == ("CTRA",)
    assert cfg.motion.classes["bicycle"].imm.models == ("CV", "CA", "CTRV", "CTRA")
    assert not cfg.preprocess.dbse.enabled
    for c in ("car", "pedestrian", "bicycle"):
        assert cfg.motion.classes[c].measurement.std_vxy == 30.0
        assert not cfg.motion.classes[c].measurement.velocity  # not measured: R_vv = +inf
        assert np.isinf(cfg.motion.classes[c].measurement.R()[6, 6])
        assert cfg.lifecycle.classes[c].dw.min_hits == 3
    # overrides reach every class file
    cfg = kitti_config(["Car", "Pedestrian"], overrides=["association.gate=5.0"])
    assert cfg.association.gate == 5.0
    # a shared key that differs between the class files is an error naming the key
    d = tmp_path / "cfgs"
    d.mkdir()
    for c in ("car", "pedestrian"):
        shutil.copy(sources.preset(f"kitti_{c}.yaml"), d / f"kitti_{c}.yaml")
    p = d / "kitti_pedestrian.yaml"
    p.write_text(p.read_text().replace("  gate: 10.0", "  gate: 7.0"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sources, "preset", lambda name: d / name)
        with pytest.raises(ConfigError, match=r"kitti_pedestrian.yaml: association.gate: differs"):
            kitti_config(["Car", "Pedestrian"])


# ----------------------------------------------------------------------------- CLI errors


def _one_line_error(r) -> str:
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2, r.output
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


@pytest.mark.parametrize("case, expect", [
    ("fields", r"0001.txt: line 3: expected 15 comma-separated fields"),
    ("number", r"0001.txt: line 3: field 'score' \(column 7\): not a number: 'high'"),
    ("type", r"0001.txt: line 3: field 'type' \(column 2\): unknown type 9"),
    ("wrong_class", r"0001.txt: line 3: field 'type' \(column 2\): type 1 \(Pedestrian\) in a Car file"),
    ("size", r"0001.txt: line 3: field 'l' \(column 10\): size must be > 0"),
    ("calib_key", r"calib/0001.txt: missing calibration key 'P2'"),
    ("calib_missing", r"calib/0001.txt: calibration file not found"),
    ("seq_missing", r"pointrcnn_Car_val/0042.txt: missing sequence file"),
    ("split", r"no pointrcnn_<Car\|Pedestrian\|Cyclist>_test folders \(splits found: val; pass --split\)"),
    ("label_fields", r"label_02/0001.txt: line 2: expected 17 or 18 space-separated fields"),
    ("label_type", r"label_02/0001.txt: line 2: field 'type' \(column 3\): unknown type 'Spaceship'"),
    ("eval_no_labels", r"--eval needs --kitti-labels"),
    ("class", r"unknown KITTI class 'Truck'"),
])
def test_cli_errors_are_one_line_and_write_nothing(tmp_path, case, expect) -> None:
    root, calib = _small_root(tmp_path)
    det = root / "pointrcnn_Car_val" / "0001.txt"
    lines = det.read_text().splitlines()
    labels = tmp_path / "label_02"
    labels.mkdir()
    lab_lines = (KITTI / "label_02" / "0001.txt").read_text().splitlines()[:40]
    extra: list[str] = []
    f = lines[2].split(",")
    if case == "fields":
        lines[2] = ",".join(f[:-1])
    elif case == "number":
        f[6] = "high"
        lines[2] = ",".join(f)
    elif case == "type":
        f[1] = "9"
        lines[2] = ",".join(f)
    elif case == "wrong_class":
        f[1] = "1"
        lines[2] = ",".join(f)
    elif case == "size":
        f[9] = "0"
        lines[2] = ",".join(f)
    elif case == "calib_key":
        c = calib / "0001.txt"
        c.write_text("\n".join(ln for ln in c.read_text().splitlines() if not ln.startswith("P2")))
    elif case == "calib_missing":
        (calib / "0001.txt").unlink()
    elif case == "seq_missing":
        extra = ["--seqs", "0001,0042"]
    elif case == "split":
        extra = ["--split", "test"]
    elif case == "label_fields":
        lab_lines[1] = " ".join(lab_lines[1].split()[:10])
    elif case == "label_type":
        p = lab_lines[1].split()
        p[2] = "Spaceship"
        lab_lines[1] = " ".join(p)
    elif case == "eval_no_labels":
        extra = ["--eval"]
    elif case == "class":
        extra = ["--kitti-classes", "Car,Truck"]
    det.write_text("\n".join(lines) + "\n")
    (labels / "0001.txt").write_text("\n".join(lab_lines) + "\n")
    args = ["track", "--kitti-detections", str(root), "--kitti-calib", str(calib), "--out", str(tmp_path / "out")]
    if "--split" not in extra:
        args += ["--split", "val"]
    if case.startswith("label"):
        args += ["--kitti-labels", str(labels), "--eval"]
    r = CliRunner().invoke(app, args + extra)
    import re

    assert re.search(expect, _one_line_error(r)), r.output
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


# ----------------------------------------------------------------------------- KITTI metrics of the shipped sequence


def test_kitti_metrics_of_the_tracks(shipped_run) -> None:
    """Bounds set from physics and from published baselines, not from this tracker's output.

    * Car, 3D IoU 0.25: AB3DMOT, a CV Kalman filter on these very PointRCNN detections, reports sAMOTA
      ~0.93 and MOTA ~0.84 on KITTI val under the same protocol: a working IMM tracker is above 0.8 / 0.7;
    * ID switches below 1 % of the matches (10 Hz, cars on a road);
    * three pedestrians walk beside the road, all within 30 m: found most of the time;
    * the sequence has no cyclists: the Cyclist protocol is undefined (null), only FP are counted."""
    import json

    out, _ = shipped_run
    doc = json.loads((out / "kitti_metrics.json").read_text())
    car = doc["kitti_3dmot"]["Car"]["0.25"]
    assert car["sAMOTA"] > 0.8 and car["best"]["mota"] > 0.7
    assert car["best"]["ids"] < 0.01 * car["best"]["tp"]
    assert car["best"]["recall"] > 0.8 and car["best"]["motp"] > 0.6
    assert doc["kitti_hota"]["Car"]["HOTA"] > 0.5 and doc["kitti_hota"]["Car"]["IDF1"] > 0.6
    assert doc["kitti_3dmot"]["Pedestrian"]["0.25"]["best"]["recall"] > 0.5
    cyc = doc["kitti_3dmot"]["Cyclist"]["0.25"]
    assert cyc["best"]["num_gt"] == 0 and cyc["sAMOTA"] is None and cyc["best"]["mota"] is None

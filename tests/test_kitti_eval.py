"""The KITTI evaluation (immmot.eval.kitti*): hand-computed cases, 3D IoU against shapely, trackeval's own
KITTI dataset, the shipped sequence, and `immmot eval --kitti`."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from immmot.app.cli import app
from immmot.data.kitti.txt import KittiObjects, format_tracking_line, read_kitti_tracking, read_kitti_txt_table
from immmot.eval import kitti_3dmot, kitti_hota
from immmot.eval.kitti import METRICS_FILE, evaluate, read_folders
from immmot.eval.kitti_3dmot import Scorer, recall_thresholds, trajectory_counts
from immmot.eval.kitti_frames import iou_3d, prepare
from immmot.paths import shared_data_dir

KITTI = shared_data_dir() / "kitti"
LABELS = KITTI / "label_02"
needs_data = pytest.mark.skipif(not (LABELS / "0001.txt").is_file(),
                                reason="the shipped KITTI sequence 0001 (shared data) is not available")

# One object per (frame, id): (frame, id, type, X, Z, score[, truncated, occluded, box2d]) with a car-sized
# 3D box at camera X (right), Z (forward); its image box is a 100 x 60 px box at a place set by X and Z.
H, W, L = 1.5, 1.6, 4.0


def _box2d(x: float, z: float) -> tuple[float, float, float, float]:
    u, v = 600 + 20 * x, 100 + z
    return (u, v, u + 100, v + 60)


def _objs(rows: list[tuple]) -> KittiObjects:
    n = len(rows)
    col = lambda i, d=0.0: np.array([r[i] if len(r) > i and r[i] is not None else d for r in rows], float)  # noqa: E731
    box2d = np.array([r[8] if len(r) > 8 else _box2d(r[3], r[4]) for r in rows], float).reshape(n, 4)
    return KittiObjects(
        frame=col(0).astype(np.int64), track_id=col(1).astype(np.int64),
        type=np.array([r[2] for r in rows], dtype=object).reshape(n), truncated=col(6), occluded=col(7).astype(np.int64),
        alpha=np.zeros(n), bbox2d=box2d, h=np.full(n, H), w=np.full(n, W), l=np.full(n, L), x=col(3), y=np.full(n, 1.6),
        z=col(4), rot_y=np.zeros(n), score=col(5, np.nan), line=np.arange(1, n + 1))


def _protocol(res_rows, gt_rows, cls="Car", iou=0.25, similarity="3d"):
    return kitti_3dmot.evaluate_class([prepare(_objs(res_rows), _objs(gt_rows), cls, seq="s")], iou, similarity)


def _cars(n_frames: int, ids=(1, 2, 3)) -> list[tuple]:
    """Labelled cars ``ids`` in every frame, each at its own lane, driving away."""
    return [(f, i, "Car", 4.0 * i - 8.0, 10.0 + f, None) for f in range(n_frames) for i in ids]


def _as_results(gt_rows, score=0.9, id_of=lambda f, i: i) -> list[tuple]:
    return [(f, id_of(f, i), "Car", x, z, score) for f, i, _t, x, z, *_ in gt_rows]


# ----------------------------------------------------------------------------- hand-computed cases


def test_perfect_tracker_scores_one() -> None:
    gt = _cars(10)
    p = _protocol(_as_results(gt), gt)
    assert p.samota == pytest.approx(1.0) and p.amota == pytest.approx(1.0) and p.amotp == pytest.approx(1.0)
    assert len(p.points) == 40 and p.best.mota == 1.0 and p.best.recall == 1.0 and p.best.precision == 1.0
    assert (p.best.tp, p.best.fp, p.best.fn, p.best.ids, p.best.frag) == (30, 0, 0, 0, 0)
    assert (p.best.mt, p.best.ml, p.best.gt_tracks) == (3, 0, 3)
    h = kitti_hota.evaluate_class([prepare(_objs(_as_results(gt)), _objs(gt), "Car", seq="s")])
    for f in ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr", "MOTA", "MOTP", "IDF1", "IDR", "IDP"):
        assert h[f] == pytest.approx(1.0), f
    assert (h["IDSW"], h["Frag"], h["MT"], h["ML"]) == (0, 0, 3, 0)


def test_one_id_switch() -> None:
    gt = _cars(6, ids=(1,))
    res = _as_results(gt, id_of=lambda f, i: 1 if f < 3 else 2)  # the same car, a new id from frame 3 on
    p = _protocol(res, gt)
    assert (p.best.tp, p.best.fp, p.best.fn, p.best.ids, p.best.frag) == (6, 0, 0, 1, 1)
    assert p.best.mota == pytest.approx(1 - 1 / 6)
    # every point keeps both tracks (the same score): FN = FP = 0, IDS = 1 of n = 6, so
    # sMOTA_r = min(1, 1 - (1 - (1 - r) 6) / (6 r)) = min(1, 5 / (6 r)): 1 up to r = 33/40
    assert len(p.points) == 40
    assert p.samota == pytest.approx((33 + sum(5 / (6 * k / 40) for k in range(34, 41))) / 40)
    h = kitti_hota.evaluate_class([prepare(_objs(res), _objs(gt), "Car", seq="s")])
    assert h["IDSW"] == 1 and h["MOTA"] == pytest.approx(1 - 1 / 6)
    assert h["AssA"] == pytest.approx((3 * 0.5 + 3 * 0.5) / 6)  # each match's track covers half the object
    assert h["DetA"] == pytest.approx(1.0) and h["HOTA"] == pytest.approx(np.sqrt(0.5))


def test_one_false_positive_track() -> None:
    gt = _cars(10)
    ghost = [(f, 9, "Car", 30.0, 40.0, 0.95) for f in range(3)]  # nothing there, never below a threshold
    p = _protocol(_as_results(gt) + ghost, gt)
    assert (p.best.tp, p.best.fp, p.best.fn, p.best.ids) == (30, 3, 0, 0)
    assert p.best.mota == pytest.approx(1 - 3 / 30) and p.best.precision == pytest.approx(30 / 33)
    h = kitti_hota.evaluate_class([prepare(_objs(_as_results(gt) + ghost), _objs(gt), "Car", seq="s")])
    assert h["CLR_FP"] == 3 and h["DetPr"] == pytest.approx(30 / 33)


def test_dontcare_covered_result_does_not_count() -> None:
    gt = _cars(4, ids=(1,))
    ghost = [(f, 9, "Car", 30.0, 40.0, 0.95) for f in range(2)]
    x1, y1, x2, y2 = _box2d(30.0, 40.0)
    region = [(f, -1, "DontCare", 0.0, 0.0, None, 0, 0, (x1 - 10, y1 - 10, x2 + 5, y2 + 5)) for f in range(2)]
    covered = _protocol(_as_results(gt) + ghost, gt + region)
    assert (covered.best.fp, covered.best.tp, covered.best.num_gt) == (0, 4, 4) and covered.best.mota == 1.0
    # the same region moved so it covers less than half of the box: both boxes are false positives
    half = [(f, -1, "DontCare", 0.0, 0.0, None, 0, 0, (x1 + 55, y1, x2 + 50, y2)) for f in range(2)]
    assert _protocol(_as_results(gt) + ghost, gt + half).best.fp == 2
    h = kitti_hota.evaluate_class([prepare(_objs(_as_results(gt) + ghost), _objs(gt + region), "Car", seq="s")])
    assert h["tracker_dets"] == 4 and h["CLR_FP"] == 0


def test_van_matched_by_a_car_track_does_not_count() -> None:
    gt = _cars(5, ids=(1,))
    van = [(f, 7, "Van", 6.0, 12.0 + f, None) for f in range(5)]
    on_van = [(f, 8, "Car", 6.0, 12.0 + f, 0.9) for f in range(5)]
    p = _protocol(_as_results(gt) + on_van, gt + van)
    assert (p.best.tp, p.best.fp, p.best.fn, p.best.num_gt, p.best.ignored_matches) == (5, 0, 0, 5, 5)
    assert p.best.mota == 1.0 and p.samota == pytest.approx(1.0)
    # the same object labelled Truck (not the Car's neighbour): the track is 5 false positives
    truck = [(f, 7, "Truck", 6.0, 12.0 + f, None) for f in range(5)]
    assert _protocol(_as_results(gt) + on_van, gt + truck).best.fp == 5
    # truncated and occluded-beyond-2 cars are ignored the same way; a missed one is no FN
    hidden = [(f, 5, "Car", -6.0, 12.0 + f, None, 1 if f < 2 else 0, 3 if f >= 2 else 0) for f in range(5)]
    p = _protocol(_as_results(gt), gt + hidden)
    assert (p.best.fn, p.best.num_gt) == (0, 5)
    h = kitti_hota.evaluate_class([prepare(_objs(_as_results(gt) + on_van), _objs(gt + van), "Car", seq="s")])
    assert (h["gt_dets"], h["tracker_dets"], h["HOTA"]) == (5, 5, pytest.approx(1.0))


def test_person_label_is_read_and_ignored_for_pedestrian(tmp_path) -> None:
    """KITTI tracking labels spell a sitting person ``Person``: the file reads, and a pedestrian track on it is
    neither TP nor FP (as on ``Person_sitting``)."""
    rows = [(f, 4, "Person", 6.0, 12.0 + f, None) for f in range(3)]
    path = tmp_path / "0000.txt"
    path.write_text("".join(f"{f} {i} {t} 0 0 0 10 10 50 80 1.7 0.6 0.8 {x} 1.6 {z} 0\n" for f, i, t, x, z, _ in rows))
    assert list(read_kitti_tracking(path).type) == ["Person"] * 3
    on_person = [(f, 9, "Pedestrian", 6.0, 12.0 + f, 0.9) for f in range(3)]
    p = _protocol(on_person, rows, cls="Pedestrian")
    assert (p.best.tp, p.best.fp, p.best.ignored_matches) == (0, 0, 3)


def _low_score_case(b_scores) -> tuple[list, list]:
    """40 frames of one car: track A (0.9) in frames 0-29, track B (``b_scores``) in 30-39, ghost C (0.2) 0-4."""
    gt = _cars(40, ids=(1,))
    res = [(f, 1, "Car", x, z, 0.9) for f, _i, _t, x, z, *_ in gt[:30]]
    res += [(f, 2, "Car", x, z, s) for (f, _i, _t, x, z, *_), s in zip(gt[30:], b_scores)]
    res += [(f, 3, "Car", 30.0, 40.0, 0.2) for f in range(5)]
    return res, gt


def test_low_score_track_cut_at_the_right_recall_point() -> None:
    res, gt = _low_score_case([0.5] * 10)
    p = _protocol(res, gt)
    # TP scores: 30 x 0.9 then 10 x 0.5 of n = 40: recall k/40 is reached at the k-th TP
    assert [q.threshold for q in p.points] == pytest.approx([0.9] * 30 + [0.5] * 10)
    at30, at31 = p.points[29], p.points[30]
    assert at30.achieved_recall == 0.75 and at30.mota == pytest.approx(0.75) and at30.smota == pytest.approx(1.0)
    assert at31.achieved_recall == 1.0 and at31.mota == pytest.approx(1 - 1 / 40)  # the A -> B switch
    assert p.amota == pytest.approx((30 * 0.75 + 10 * (1 - 1 / 40)) / 40)
    assert p.samota == pytest.approx((39 + (1 - 1 / 40)) / 40)
    assert p.best.threshold == pytest.approx(0.5) and (p.best.fp, p.best.ids, p.best.fn) == (0, 1, 0)  # the ghost is cut
    assert (p.all_boxes.fp, p.all_boxes.mota) == (5, pytest.approx(1 - 6 / 40))


def test_a_track_is_kept_at_its_own_mean_score() -> None:
    """Scores whose re-averaged mean is one ulp below the mean: the community script would cut track B
    at its own threshold; here B stays (recall 1 at the last point)."""
    rng = np.random.default_rng(3)
    for _ in range(1000):
        b = list(rng.uniform(0.3, 0.7, 10))
        m = sum(b) / len(b)
        if sum([m] * 10) / 10 < m:
            break
    else:
        pytest.skip("no such scores found")
    res, gt = _low_score_case(b)
    p = _protocol(res, gt)
    assert p.points[-1].threshold == pytest.approx(m) and p.points[-1].achieved_recall == 1.0
    assert p.points[-1].threshold == Scorer([prepare(_objs(res), _objs(gt), "Car")], 0.25).run()[1].min()


def test_trajectory_rules() -> None:
    def counts(tracks, ignored=None):
        n = len(tracks)
        return trajectory_counts(np.zeros(n, np.int64), np.array(tracks, np.int64),
                                 np.array(ignored or [False] * n))
    # ids, frag, mt, pt, ml, objects
    assert counts([1, 1, 2, 2]) == (1, 1, 1, 0, 0, 1)   # a switch is also a fragmentation
    assert counts([1, -1, 2, 2]) == (0, 1, 0, 1, 0, 1)  # a switch across a miss: no IDS (the devkit's rule)
    assert counts([1, -1, 1, 1]) == (0, 1, 0, 1, 0, 1)
    assert counts([1, -1, 1]) == (0, 1, 0, 1, 0, 1)     # the last appearance
    assert counts([1, 2], [False, False]) == (1, 1, 1, 0, 0, 1)
    assert counts([1, 1, 2], [False, True, False]) == (0, 1, 1, 0, 0, 1)  # an ignored frame resets the last id
    assert counts([1, -1, -1, -1, -1]) == (0, 0, 0, 1, 0, 1)  # 1/5 = 0.2 is not below 0.2
    assert counts([-1, -1, -1, -1, -1, 1]) == (0, 1, 0, 0, 1, 1)
    assert counts([3, 3], [True, True]) == (0, 0, 0, 0, 0, 0)  # every appearance ignored: not scored


def test_recall_points_end_after_the_largest_recall() -> None:
    # 30 TPs of 40 objects: points 1/40 .. 30/40, then 31/40, whose nearest TP is the last one
    pts = recall_thresholds(np.linspace(1.0, 0.1, 30), 40)
    assert len(pts) == 30 and pts[-1][0] == 30 / 40
    pts = recall_thresholds(np.linspace(1.0, 0.1, 31), 41)
    assert len(pts) == 31 and pts[-1][1] == pytest.approx(0.1)
    assert recall_thresholds(np.zeros(0), 10) == [] and recall_thresholds(np.ones(3), 0) == []


def test_no_ground_truth_is_undefined() -> None:
    p = _protocol([(0, 1, "Cyclist", 0.0, 10.0, 0.5)], [], cls="Cyclist")
    assert np.isnan(p.samota) and np.isnan(p.best.mota) and p.best.fp == 1 and p.points == ()


# ----------------------------------------------------------------------------- 3D IoU, trackeval


def test_iou_3d_against_shapely() -> None:
    shapely = pytest.importorskip("shapely.geometry")
    rng = np.random.default_rng(7)
    n = 160
    h, w, l = rng.uniform(0.5, 3, n), rng.uniform(0.5, 3, n), rng.uniform(0.5, 6, n)  # noqa: E741
    x, y, z, ry = rng.uniform(-2, 2, n), rng.uniform(-1, 1, n), rng.uniform(8, 12, n), rng.uniform(-np.pi, np.pi, n)
    a = KittiObjects(frame=np.zeros(n, np.int64), track_id=np.arange(n), type=np.array(["Car"] * n, object),
                     truncated=np.zeros(n), occluded=np.zeros(n, np.int64), alpha=np.zeros(n), bbox2d=np.zeros((n, 4)),
                     h=h, w=w, l=l, x=x, y=y, z=z, rot_y=ry, score=np.ones(n), line=np.arange(n))
    got = iou_3d(a.boxes_zup()[:80], a.boxes_zup()[80:])

    def footprint(i):  # camera x-z plane, corners R_y(ry) (+-l/2, 0, +-w/2)
        c, s = np.cos(ry[i]), np.sin(ry[i])
        pts = [(c * dx + s * dz + x[i], -s * dx + c * dz + z[i])
               for dx, dz in ((l[i] / 2, w[i] / 2), (l[i] / 2, -w[i] / 2), (-l[i] / 2, -w[i] / 2), (-l[i] / 2, w[i] / 2))]
        return shapely.Polygon(pts)

    want = np.zeros((80, 80))
    for i in range(80):
        pa = footprint(i)
        for j in range(80):
            k = 80 + j
            dy = max(0.0, min(y[i], y[k]) - max(y[i] - h[i], y[k] - h[k]))  # y down, bottom at y
            inter = pa.intersection(footprint(k)).area * dy
            want[i, j] = inter / (h[i] * w[i] * l[i] + h[k] * w[k] * l[k] - inter)
    assert (want > 0.05).sum() > 200  # plenty of real overlaps
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_2d_clear_mota_from_trackeval_equals_the_count() -> None:
    """Two cars over 8 frames: car 1 switches id at frame 4, car 2 is missed in frames 6-7, one false box."""
    gt = _cars(8, ids=(1, 2))
    res = [(f, (1 if f < 4 else 5) if i == 1 else 2, "Car", x, z, 0.9) for f, i, _t, x, z, *_ in gt
           if not (i == 2 and f >= 6)]
    res.append((3, 9, "Car", 30.0, 40.0, 0.9))
    fp, fn, ids, n = 1, 2, 1, 16  # counted by hand
    cf = prepare(_objs(res), _objs(gt), "Car", seq="s")
    ours = Scorer([cf], 0.5, "2d").run()[0]
    assert (ours.fp, ours.fn, ours.ids, ours.num_gt) == (fp, fn, ids, n)
    h = kitti_hota.evaluate_class([cf])
    assert (h["CLR_FP"], h["CLR_FN"], h["IDSW"]) == (fp, fn, ids)
    assert h["MOTA"] == pytest.approx(ours.mota) == pytest.approx(1 - (fp + fn + ids) / n)


def _trackeval_kitti2dbox(results_dir: Path, labels_dir: Path, seq: str, tmp: Path) -> dict:
    """trackeval's own KITTI 2D box dataset and evaluator on a folder layout of one sequence."""
    import trackeval

    gt, trk = tmp / "gt", tmp / "trackers" / "immmot" / "data"
    (gt / "label_02").mkdir(parents=True)
    trk.mkdir(parents=True)
    shutil.copy(labels_dir / f"{seq}.txt", gt / "label_02" / f"{seq}.txt")
    shutil.copy(results_dir / f"{seq}.txt", trk / f"{seq}.txt")
    frames = [int(ln.split()[0]) for p in (gt / "label_02" / f"{seq}.txt", trk / f"{seq}.txt")
              for ln in p.read_text().splitlines() if ln.strip()]
    (gt / "evaluate_tracking.seqmap.val").write_text(f"{seq} empty 000000 {max(frames) + 1:06d}\n")
    cfg = trackeval.Evaluator.get_default_eval_config()
    cfg.update(PRINT_RESULTS=False, PRINT_CONFIG=False, TIME_PROGRESS=False, OUTPUT_SUMMARY=False,
               OUTPUT_DETAILED=False, PLOT_CURVES=False, LOG_ON_ERROR=None)
    dataset = trackeval.datasets.Kitti2DBox(dict(GT_FOLDER=str(gt), TRACKERS_FOLDER=str(tmp / "trackers"),
                                                 SPLIT_TO_EVAL="val", CLASSES_TO_EVAL=["car", "pedestrian"],
                                                 PRINT_CONFIG=False, OUTPUT_FOLDER=str(tmp / "out")))
    metrics = [trackeval.metrics.HOTA(), trackeval.metrics.CLEAR({"PRINT_CONFIG": False}),
               trackeval.metrics.Identity({"PRINT_CONFIG": False})]
    with contextlib.redirect_stdout(io.StringIO()):
        out, msg = trackeval.Evaluator(cfg).evaluate([dataset], metrics)
    assert msg["Kitti2DBox"]["immmot"] == "Success", msg
    return out["Kitti2DBox"]["immmot"]["COMBINED_SEQ"]


# ----------------------------------------------------------------------------- the shipped sequence


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """The tracker on the shipped sequence (default KITTI presets) with --eval: its results folder."""
    from immmot.app.pipeline import track
    from immmot.app.sources import KittiSource, kitti_config

    out = tmp_path_factory.mktemp("kitti_eval") / "results"
    source = KittiSource(KITTI / "detection", calib=KITTI / "calib", labels=LABELS, split="val", seqs=["0001"],
                         evaluate=True)
    track(source, kitti_config(source.layout.classes), out, evaluate=True, progress=False, echo=lambda s: None)
    return out


@needs_data
def test_shipped_tracker_metrics_in_range_and_consistent(shipped) -> None:
    doc = json.loads((shipped / METRICS_FILE).read_text())
    assert doc["sequences"] == ["0001"] and doc["classes"] == ["Car", "Pedestrian", "Cyclist"]
    for cls in ("Car", "Pedestrian"):
        for iou, p in doc["kitti_3dmot"][cls].items():
            b = p["best"]
            assert 0 <= p["sAMOTA"] <= 1 and p["AMOTA"] <= p["sAMOTA"] and 0 <= p["AMOTP"] <= 1
            assert b["mota"] <= b["recall"] <= 1 and b["ids"] >= 0 and b["frag"] >= 0
            assert b["tp"] + b["fn"] == b["num_gt"] and 0 < b["precision"] <= 1
            assert b["mt"] + b["pt"] + b["ml"] == b["gt_tracks"]
        # a stricter IoU can only lose matches: recall, sAMOTA fall from 0.25 to 0.7
        p25, p70 = doc["kitti_3dmot"][cls]["0.25"], doc["kitti_3dmot"][cls]["0.7"]
        assert p70["all_boxes"]["tp"] <= p25["all_boxes"]["tp"] and p70["sAMOTA"] <= p25["sAMOTA"]
        h = doc["kitti_hota"][cls]
        for f in ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr", "IDF1", "IDR", "IDP"):
            assert 0 <= h[f] <= 1, f
        assert h["HOTA"] == pytest.approx(np.sqrt(h["DetA"] * h["AssA"]), abs=0.02)  # HOTA ~ sqrt(DetA AssA)
        assert h["MOTA"] <= h["CLR_Re"] and h["IDSW"] >= 0
    car = doc["kitti_3dmot"]["Car"]["0.25"]
    # AB3DMOT (a CV Kalman filter on these very detections) reports sAMOTA ~0.93 and MOTA ~0.84 on KITTI val
    assert car["sAMOTA"] > 0.8 and car["best"]["mota"] > 0.7
    assert doc["kitti_3dmot"]["Cyclist"]["0.25"]["sAMOTA"] is None  # no cyclist in 0001


@needs_data
def test_ground_truth_as_results_scores_one(tmp_path) -> None:
    lab = read_kitti_tracking(LABELS / "0001.txt")
    keep = np.isin(lab.type, ["Car", "Pedestrian", "Cyclist"])
    res = lab.take(keep)
    res = KittiObjects(**{**{f: getattr(res, f) for f in res.__dataclass_fields__}, "score": np.ones(len(res))})
    ev = evaluate({"0001": res}, {"0001": lab}, ["Car", "Pedestrian"], iou_thresholds=(0.25, 0.7))
    for cls in ("Car", "Pedestrian"):
        for p in ev.protocol[cls].values():
            assert p.samota == pytest.approx(1) and p.amota == pytest.approx(1) and p.amotp == pytest.approx(1)
            b = p.best
            assert (b.mota, b.recall, b.precision, b.fp, b.fn, b.ids, b.frag) == (1, 1, 1, 0, 0, 0, 0)
            assert b.num_gt < len(res.take(res.type == cls))  # some objects are ignored (truncated, occluded)
        h = ev.hota[cls]
        for f in ("HOTA", "DetA", "AssA", "LocA", "MOTA", "MOTP", "IDF1"):
            assert h[f] == pytest.approx(1.0), (cls, f)


@needs_data
def test_hota_equals_trackeval_kitti2dbox(shipped, tmp_path) -> None:
    theirs = _trackeval_kitti2dbox(shipped, LABELS, "0001", tmp_path)
    res, lab = read_folders(shipped, LABELS, ["0001"])
    ev = evaluate(res, lab, ["Car", "Pedestrian"], iou_thresholds=(0.25,))
    for cls in ("Car", "Pedestrian"):
        t, ours = theirs[cls.lower()], ev.hota[cls]
        for f in kitti_hota.HOTA_FIELDS:
            assert ours[f] == pytest.approx(float(np.mean(t["HOTA"][f])), abs=1e-12), (cls, f)
        for f in ("MOTA", "MOTP", "IDSW", "Frag", "MT", "ML"):
            assert ours[f] == pytest.approx(float(t["CLEAR"][f]), abs=1e-12), (cls, f)
        for f in ("IDF1", "IDR", "IDP"):
            assert ours[f] == pytest.approx(float(t["Identity"][f]), abs=1e-12), (cls, f)


@needs_data
def test_raw_detections_as_tracks_are_a_reference(shipped) -> None:
    """Each PointRCNN detection its own track: every consecutive match is an id switch, so the tracker's
    MOTA and IDF1 must be far above; detection-level figures (recall) are comparable."""
    lab = read_kitti_tracking(LABELS / "0001.txt")
    b = read_kitti_txt_table(KITTI / "detection" / "pointrcnn_Car_val" / "0001.txt")
    n = len(b)
    det = KittiObjects(frame=b.frame, track_id=np.arange(n), type=np.array(["Car"] * n, dtype=object),
                       truncated=np.zeros(n), occluded=np.zeros(n, np.int64), alpha=b.alpha, bbox2d=b.bbox2d,
                       h=b.h, w=b.w, l=b.l, x=b.x, y=b.y, z=b.z, rot_y=b.rot_y, score=b.score, line=np.arange(n))
    raw = evaluate({"0001": det}, {"0001": lab}, ["Car"], iou_thresholds=(0.25,))
    doc = json.loads((shipped / METRICS_FILE).read_text())
    p, h = raw.headline("Car"), raw.hota["Car"]
    assert 0 <= p.samota <= 1 and p.best.ids > 0.5 * p.best.tp
    assert doc["kitti_3dmot"]["Car"]["0.25"]["best"]["mota"] > p.best.mota
    assert doc["kitti_hota"]["Car"]["IDF1"] > h["IDF1"] and doc["kitti_hota"]["Car"]["AssA"] > h["AssA"]


# ----------------------------------------------------------------------------- immmot eval --kitti


def _write(folder: Path, seq: str, objs: KittiObjects, results: bool) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    lines = []
    for i in range(len(objs)):
        ln = format_tracking_line(int(objs.frame[i]), int(objs.track_id[i]), objs.type[i], 0.0, objs.bbox2d[i],
                                  objs.h[i], objs.w[i], objs.l[i], objs.x[i], objs.y[i], objs.z[i], objs.rot_y[i],
                                  float(objs.score[i]) if results else 0.0, truncated=int(objs.truncated[i]),
                                  occluded=int(objs.occluded[i]))
        lines.append(ln if results else ln.rsplit(" ", 1)[0])
    (folder / f"{seq}.txt").write_text("\n".join(lines) + "\n")


@pytest.fixture
def small(tmp_path):
    gt = _cars(6)
    res = _as_results(gt, id_of=lambda f, i: i if f < 3 or i != 2 else 7)
    _write(tmp_path / "labels", "0003", _objs(gt), results=False)
    _write(tmp_path / "res", "0003", _objs(res), results=True)
    return tmp_path


def _one_line_error(r) -> str:
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2, r.output
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


def test_cli_prints_both_families_and_writes_the_file_once(small) -> None:
    args = ["eval", "--kitti", str(small / "res"), "--labels", str(small / "labels"), "--classes", "Car"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "sAMOTA" in r.output and "HOTA" in r.output and "IDF1" in r.output
    doc = json.loads((small / "res" / METRICS_FILE).read_text())
    car = doc["kitti_3dmot"]["Car"]["0.25"]["best"]
    assert (car["ids"], car["fp"], car["fn"], car["tp"]) == (1, 0, 0, 18)  # car 2 changes id once
    assert doc["kitti_hota"]["Car"]["IDSW"] == 1 and set(doc["kitti_3dmot"]["Car"]) == {"0.25", "0.5", "0.7"}
    before = (small / "res" / METRICS_FILE).read_text()
    assert "already exists" in _one_line_error(CliRunner().invoke(app, args))
    assert (small / "res" / METRICS_FILE).read_text() == before
    r = CliRunner().invoke(app, args + ["--force", "--out", str(small / "m")])
    assert r.exit_code == 0 and json.loads((small / "m" / METRICS_FILE).read_text()) == doc
    assert not [p for p in (small / "res").iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("case, expect", [
    ("no_results", r"res: results folder not found"),
    ("no_labels_dir", r"nolabels: labels folder not found"),
    ("field", r"0003.txt: line 2: field 'x1' \(column 7\): not a number: 'wide'"),
    ("count", r"0003.txt: line 2: expected 18 space-separated fields"),
    ("unlabelled", r"0004.txt: sequence 0004 has no labels"),
    ("duplicate", r"0003.txt: line 4: field 'track_id' \(column 2\): track 1 already in frame 0 \(line 1\)"),
    ("class", r"unknown KITTI class 'Truck'"),
    ("seq", r"0009.txt: results file not found \(sequence 0009\)"),
])
def test_cli_bad_input_is_one_line_and_writes_nothing(small, case, expect) -> None:
    import re

    res, labels = small / "res", small / "labels"
    lines = (res / "0003.txt").read_text().splitlines()
    extra: list[str] = []
    if case == "no_results":
        shutil.rmtree(res)
    elif case == "no_labels_dir":
        labels = small / "nolabels"
    elif case == "field":
        f = lines[1].split()
        f[6] = "wide"
        lines[1] = " ".join(f)
    elif case == "count":
        lines[1] = " ".join(lines[1].split()[:12])
    elif case == "unlabelled":
        shutil.copy(res / "0003.txt", res / "0004.txt")
    elif case == "duplicate":
        lines[3] = lines[0]
    elif case == "class":
        extra = ["--classes", "Car,Truck"]
    elif case == "seq":
        extra = ["--seqs", "0003,0009"]
    if res.is_dir():
        (res / "0003.txt").write_text("\n".join(lines) + "\n")
    r = CliRunner().invoke(app, ["eval", "--kitti", str(res), "--labels", str(labels)] + extra)
    assert re.search(expect, _one_line_error(r)), r.output
    assert not list(small.rglob(METRICS_FILE))


@needs_data
def test_track_eval_and_cli_write_the_same_file(shipped, tmp_path) -> None:
    r = CliRunner().invoke(app, ["eval", "--kitti", str(shipped), "--labels", str(LABELS), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert (tmp_path / METRICS_FILE).read_text() == (shipped / METRICS_FILE).read_text()

"""The output policy of immmot.stages.lifecycle.OutputConfig: coasted output, early reporting, per class.

Expectations come from the rule as documented (coasting for up to ``coast_frames`` unmatched frames after an
association while ACTIVE, the score times ``coast_score_decay ** u``; early reporting of tracks with a
detection in a scene's first ``report_first_frames`` frames or scoring ``>= report_score``), from the input
detections (positions, velocities, scores) and from the defaults tables, never from a recorded output.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from immmot.classes import CLASS_INDEX, TRACKING_CLASSES
from immmot.config import defaults
from immmot.config.tree import TrackerConfig, load_tracker_config
from immmot.data.kitti.results import KittiResults
from immmot.data.nuscenes.results import TrackingResults
from immmot.errors import ConfigError
from immmot.frames import Detections, Frame
from immmot.stages.lifecycle import ACTIVE, DEAD, DWConfig, LifecycleConfig, LifecycleManager, OutputConfig
from immmot.tracker import Tracker

CAR = CLASS_INDEX["car"]
DT = 0.5  # s per frame
SPEED = 10.0  # m/s along +x
LANES = (-4.0, 0.0, 4.0)  # m: three cars side by side; the middle one is in front of a KITTI camera
SCORE = 0.8


def _frame(k: int, det: Detections, scene: str = "s0") -> Frame:
    return Frame(scene, k, DT * k, f"{scene}-{k}", np.eye(4), np.eye(4), det)


def _cars(k: int, lanes=LANES, scores=None) -> Detections:
    """Cars on ``lanes`` (y), driving +x at SPEED from x = 10 m at frame 0, at frame ``k``."""
    n = len(lanes)
    boxes = np.zeros((n, 7))
    boxes[:, 0] = 10.0 + SPEED * DT * k
    boxes[:, 1] = lanes
    boxes[:, 2] = 0.85
    boxes[:, 3:6] = (1.9, 4.6, 1.7)
    vel = np.tile([SPEED, 0.0], (n, 1))
    s = np.full(n, SCORE) if scores is None else np.asarray(scores, float)
    return Detections(boxes, vel, s, np.full(n, CAR))


def _cfg(*sets: str) -> TrackerConfig:
    return load_tracker_config(None, ["preprocess.dbse.enabled=false", *sets])


def _id_at(rep, y: float) -> int:
    """The id of the live track nearest to lane ``y``."""
    return int(rep.track_id[np.argmin(np.abs(rep.track_box[:, 1] - y))])


def _row(rep, tid: int) -> int | None:
    hit = np.flatnonzero(rep.track_id == tid)
    return int(hit[0]) if len(hit) else None


# ----------------------------------------------------------------------------- coasted output

LOST_AT = 8  # the middle car's detections stop at this frame
AFTER = 5  # frames tracked after the loss (count max_age 10: the track stays alive through all of them)


def _lose_middle_car(cfg: TrackerConfig, sinks=()) -> tuple[list, int]:
    """Three cars for LOST_AT frames, then only the outer two; returns the reports and the middle car's id."""
    tr = Tracker(cfg)
    reps = []
    for k in range(LOST_AT + AFTER):
        lanes = LANES if k < LOST_AT else (LANES[0], LANES[2])
        rep = tr.step(_frame(k, _cars(k, lanes)))
        for s in sinks:
            s.on_frame(rep)
        reps.append(rep)
    return reps, _id_at(reps[LOST_AT - 1], 0.0)


@pytest.mark.parametrize("n", [0, 1, 3])
def test_a_lost_track_is_reported_for_exactly_coast_frames_with_its_prediction_and_decayed_score(n: int) -> None:
    count_decay, coast_decay = 0.9, 0.7
    cfg = _cfg("lifecycle.classes.car.kind=count", "lifecycle.classes.car.count.max_age=10",
               f"lifecycle.classes.car.count.score_decay={count_decay}",
               f"lifecycle.classes.car.output.coast_frames={n}",
               f"lifecycle.classes.car.output.coast_score_decay={coast_decay}")
    assert cfg.lifecycle.classes["car"].output.punish_num == 0  # the car default: no ordinary coasting
    reps, lost = _lose_middle_car(cfg)
    for k in range(LOST_AT):
        assert lost in reps[k].track_id[reps[k].outputs()].tolist()
    for k in range(LOST_AT, LOST_AT + AFTER):
        rep, u = reps[k], k - LOST_AT + 1  # u frames without a detection
        r = _row(rep, lost)
        assert r is not None and rep.track_status[r] != DEAD, "the track is alive: only the policy decides"
        assert rep.track_time_since_update[r] == u
        assert bool(rep.track_output[r]) is (u <= n), (k, u, n)
        assert not rep.track_output_early[r]
        assert bool(rep.track_output_coasted[r]) is (u <= n)
        if u <= n:
            # the box is the prediction: the fused prediction of this frame, the constant-speed extrapolation
            p = int(np.flatnonzero(rep.pred_id == lost)[0])
            np.testing.assert_allclose(rep.track_box[r], rep.pred_box[p], atol=1e-9)
            np.testing.assert_allclose(rep.track_box[r, :2], [10.0 + SPEED * DT * k, 0.0], atol=0.3)
            assert rep.track_output_score[r] == pytest.approx(SCORE * count_decay ** u * coast_decay ** u, rel=1e-12)
        # the other two are matched: reported, not coasted, with their own score
        others = [_row(rep, _id_at(reps[LOST_AT - 1], y)) for y in (LANES[0], LANES[2])]
        assert all(rep.track_output[o] and not rep.track_output_coasted[o] for o in others)
        np.testing.assert_allclose(rep.track_output_score[others], SCORE)


def test_coasted_rows_reach_both_results_writers_with_their_decayed_scores() -> None:
    n, decay = 2, 0.5
    P2 = np.array([[700.0, 0.0, 620.0, 0.0], [0.0, 700.0, 187.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    nus, kitti = TrackingResults({"use_lidar": True}), KittiResults({"s0": P2})
    cfg = _cfg("lifecycle.classes.car.kind=count", f"lifecycle.classes.car.output.coast_frames={n}",
               f"lifecycle.classes.car.output.coast_score_decay={decay}", "lifecycle.classes.car.count.score_decay=1.0")
    reps, lost = _lose_middle_car(cfg, sinks=(nus, kitti))
    lines = [ln.split() for ln in kitti.lines("s0")]
    for k in range(LOST_AT, LOST_AT + AFTER):
        u = k - LOST_AT + 1
        tb = nus.results[f"s0-{k}"]
        got = dict(zip(tb.track_id.tolist(), tb.score.tolist()))
        kit = {int(f[1]): float(f[17]) for f in lines if int(f[0]) == k}
        if u <= n:
            assert got[lost] == pytest.approx(SCORE * decay ** u, rel=1e-12)
            assert kit[lost] == pytest.approx(SCORE * decay ** u, abs=1e-6)  # 6 decimals in the file
            r = _row(reps[k], lost)
            np.testing.assert_allclose(tb.boxes[tb.track_id == lost][0], reps[k].track_box[r])
        else:
            assert lost not in got and lost not in kit
        assert len(got) == len(kit) == 2 + (u <= n)


def test_the_recording_draws_coasted_boxes_thinner(tmp_path) -> None:
    """``world/tracks``: one radius per reported box, the thin one exactly where the report says coasted."""
    os.environ["CI"] = "1"  # Rerun analytics off
    from conftest import recording_rows
    from viewer.logger import RerunSink

    cfg = _cfg("lifecycle.classes.car.kind=count", "lifecycle.classes.car.output.coast_frames=2")
    path = tmp_path / "coast.rrd"
    with RerunSink(path, points=False, ghosts=False) as sink:
        reps, lost = _lose_middle_car(cfg, sinks=(sink,))
    radii = recording_rows(path, "/world/tracks", "Boxes3D:radii")
    centers = recording_rows(path, "/world/tracks", "Boxes3D:centers")
    n_coasted = 0
    for k, rep in enumerate(reps):
        coasted = np.asarray(rep.track_output_coasted)[rep.outputs()]
        assert len(radii[k]) == len(centers[k]) == len(coasted)
        thin = np.array(radii[k]) < 0.07
        np.testing.assert_array_equal(thin, coasted)
        n_coasted += int(coasted.sum())
    assert n_coasted == 2


# ----------------------------------------------------------------------------- early reporting


def _run(cfg: TrackerConfig, frames: list[Frame]) -> list:
    tr = Tracker(cfg)
    return [tr.step(f) for f in frames]


def _reported_ids(rep) -> set[int]:
    return set(rep.track_id[rep.outputs()].tolist())


def _early_ids(rep) -> set[int]:
    return set(rep.track_id[rep.track_output_early].tolist())


MIN_HITS_3 = "lifecycle.classes.car.dw.min_hits=3"  # DW car: reported from its 3rd hit (birth included)


def test_report_first_frames_reports_a_track_born_in_the_first_frame_at_once() -> None:
    """Car A from frame 0, car B from frame 3, in scene "a"; car C from frame 0 of scene "b"."""
    f = 2
    frames = [_frame(k, _cars(k, (0.0,) if k < 3 else (0.0, 6.0)), "a") for k in range(7)]
    frames += [_frame(k, _cars(k, (0.0,)), "b") for k in range(3)]
    plain = _run(_cfg(MIN_HITS_3), frames)
    explicit_off = _run(_cfg(MIN_HITS_3, "lifecycle.classes.car.output.report_first_frames=0"), frames)
    early = _run(_cfg(MIN_HITS_3, f"lifecycle.classes.car.output.report_first_frames={f}"), frames)
    a, b, c = int(plain[0].track_id[0]), _id_at(plain[3], 6.0), int(plain[7].track_id[0])
    born = {a: ("a", 0), b: ("a", 3), c: ("b", 0)}
    for p, o, e, fr in zip(plain, explicit_off, early, frames):
        assert _reported_ids(p) == _reported_ids(o)
        live = {t: fr.index - k0 for t, (sc, k0) in born.items() if sc == fr.scene and fr.index >= k0}  # hits - 1
        # without the policy: a track is reported from its third hit
        want_plain = {t for t, h in live.items() if h >= 2}
        assert _reported_ids(p) == want_plain, fr
        assert not _early_ids(p)
        # with it: every track with a detection in the scene's first f frames, flagged early until it is ACTIVE
        want_early = set(live) if fr.index < f else set()
        assert _reported_ids(e) == want_plain | want_early, fr
        assert _early_ids(e) == want_early - want_plain, fr
        assert not e.track_output_coasted.any()
    assert a in _early_ids(early[0]) and c in _early_ids(early[7])  # reported in the first frame of its scene
    assert b not in _reported_ids(early[3]) | _reported_ids(early[4])  # born after the first f frames


def test_early_rows_need_a_detection_and_tentative_tracks_do_not_coast() -> None:
    """Car A from frame 0 for ever; car C only at frame 0: in the first frames C is reported at its detection
    only, and never coasts (it was not ACTIVE at its last association)."""
    frames = [_frame(k, _cars(k, (0.0, 6.0) if k == 0 else (0.0,))) for k in range(4)]
    reps = _run(_cfg(MIN_HITS_3, "lifecycle.classes.car.output.report_first_frames=3",
                     "lifecycle.classes.car.output.coast_frames=3"), frames)
    c = _id_at(reps[0], 6.0)
    assert c in _early_ids(reps[0])
    r = _row(reps[1], c)
    assert r is not None and reps[1].track_status[r] != DEAD  # alive, tentative, unmatched
    assert not reps[1].track_output[r]


def test_report_score_reports_a_confident_detection_at_once() -> None:
    thr = 0.7
    frames = [_frame(k, _cars(k, (0.0, 6.0, 12.0), scores=(0.9, 0.5, thr))) for k in range(6)]
    plain = _run(_cfg(MIN_HITS_3), frames)
    scored = _run(_cfg(MIN_HITS_3, f"lifecycle.classes.car.output.report_score={thr}"), frames)
    hi, lo, eq = (_id_at(plain[0], y) for y in (0.0, 6.0, 12.0))
    for j, (p, s) in enumerate(zip(plain, scored)):
        ordinary = {hi, lo, eq} if j >= 2 else set()
        assert _reported_ids(p) == ordinary
        want_early = {hi, eq} if j < 2 else set()  # 0.9 >= thr and thr >= thr; 0.5 never is
        assert _reported_ids(s) == ordinary | want_early, j
        assert _early_ids(s) == want_early, j
    r = _row(scored[0], hi)
    assert scored[0].track_output_score[r] == pytest.approx(0.9)  # the last detection's score


# ----------------------------------------------------------------------------- the rule, frame by frame


@pytest.mark.parametrize("use_numba", [False, True])
def test_output_rule_equals_the_documented_rule_on_random_tracks(use_numba: bool) -> None:
    """Tracks of three kinds with random associations; the reported set, the flags and the scores against
    the rule computed here from the associations and the statuses the manager went through."""
    rng = np.random.default_rng(7)
    cfgs = {
        # demoted by one miss, re-found TENTATIVE after two: associations while TENTATIVE are frequent
        "car": LifecycleConfig(kind="dw", dw=DWConfig(function="exp", tau=1.5, window=None, active=0.7,
                                                       tentative=0.05, min_hits=3),
                               output=OutputConfig(punish_num=1, score="last_det", coast_frames=3,
                                                   coast_score_decay=0.8, report_first_frames=2, report_score=0.9)),
        "bus": LifecycleConfig(kind="dw", output=OutputConfig(coast_frames=2, report_score=0.75)),
        "truck": LifecycleConfig(kind="count", output=OutputConfig(punish_num=1, coast_frames=4,
                                                                   coast_score_decay=0.6)),
    }
    lm = LifecycleManager(cfgs, use_numba=use_numba)
    ocfg = {c: cfg.output for c, cfg in cfgs.items()}
    names = ("car", "bus", "truck")
    lab = np.array([CLASS_INDEX[c] for c in names for _ in range(6)])
    T = len(lab)
    lm.step(np.zeros(0, bool), np.zeros(0))  # frame 1 of the scene, as the tracker does: step, then births
    det0 = rng.uniform(0.3, 1.0, T)
    lm.birth(lab, det0)
    tsu, last, was_active = np.zeros(T, int), det0.copy(), np.asarray(lm.status) == ACTIVE
    seen_early_by_score = seen_tentative_hit = False
    for n in range(2, 40):  # the frame number in the scene
        alive_before = np.asarray(lm.status) != DEAD
        assoc = alive_before & (rng.random(T) < 0.55)
        det = np.where(assoc, rng.uniform(0.3, 1.0, T), np.nan)
        lm.step(assoc, det)
        status = np.asarray(lm.status)
        tsu = np.where(assoc, 0, tsu + alive_before)
        last = np.where(assoc, det, last)
        was_active = np.where(assoc, status == ACTIVE, was_active)
        out, coasted, early = lm.output_rule()
        score = lm.output_score
        for t in range(T):
            name = TRACKING_CLASSES[lab[t]]
            o = ocfg[name]
            alive = status[t] != DEAD
            ordinary = status[t] == ACTIVE and tsu[t] <= o.punish_num
            coast = alive and was_active[t] and 1 <= tsu[t] <= o.coast_frames
            rs = np.inf if o.report_score is None else o.report_score
            e = alive and tsu[t] == 0 and (n <= o.report_first_frames or last[t] >= rs)
            assert out[t] == (ordinary or coast or e), (n, t)
            assert coasted[t] == (out[t] and tsu[t] >= 1)
            assert early[t] == (e and not ordinary and not coast)
            if out[t]:  # every class here reports the last detection's score (car: last_det; bus, truck: auto)
                sd = cfgs[name].count.score_decay if cfgs[name].kind == "count" else 1.0
                assert score[t] == pytest.approx(last[t] * sd ** tsu[t] * o.coast_score_decay ** tsu[t], rel=1e-12)
        assert (np.asarray(lm.output_mask) == out).all()
        assert out.any() and coasted.any()
        seen_early_by_score |= bool((early & (tsu == 0) & (last >= 0.9) & (lab == CAR)).any())
        seen_tentative_hit |= bool((assoc & (status != ACTIVE) & (status != DEAD)).any())
        lm.compress()
        keep = status != DEAD
        lab, tsu, last, was_active = lab[keep], tsu[keep], last[keep], was_active[keep]
        T = len(lab)
    assert seen_early_by_score and seen_tentative_hit  # the cases the rule singles out did occur


# ----------------------------------------------------------------------------- defaults and per class


def _policy_at_defaults() -> list[str]:
    return [f"lifecycle.classes.{c}.output.{k}={v}" for c in TRACKING_CLASSES
            for k, v in (("coast_frames", 0), ("coast_score_decay", 1.0), ("report_first_frames", 0),
                         ("report_score", "null"))]


def _same_reports(a: list, b: list) -> None:
    fields = ("track_id", "track_box", "track_output", "track_output_score", "track_output_coasted",
              "track_output_early", "track_status")
    for ra, rb in zip(a, b, strict=True):
        for name in fields:
            np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name), err_msg=name)


@pytest.fixture(scope="module")
def default_run(demo_scene) -> list:
    return _run(TrackerConfig(), demo_scene.frames)


def test_the_policy_keys_at_their_defaults_change_nothing(demo_scene, default_run) -> None:
    explicit = _run(load_tracker_config(None, _policy_at_defaults()), demo_scene.frames)
    _same_reports(default_run, explicit)


def test_the_defaults_are_the_official_output_rule(default_run) -> None:
    """Every frame of the demo scene: reported = ACTIVE and time_since_update <= punish_num (the defaults
    table), the score the last associated detection's (times count.score_decay ** u for count classes),
    coasted = reported and unmatched, nothing early."""
    active = default_run[0].status_names.index("active")
    punish = np.array([defaults.PUNISH_NUM[c] for c in TRACKING_CLASSES])
    decay = np.array([defaults.COUNT_SCORE_DECAY[c] if defaults.LIFECYCLE_KIND[c] == "count" else 1.0
                      for c in TRACKING_CLASSES])
    last: dict[int, float] = {}
    n_coasted = 0
    for rep in default_run:
        tsu = np.asarray(rep.track_time_since_update)
        hit = np.flatnonzero(rep.track_det >= 0)
        last.update(zip(rep.track_id[hit].tolist(), np.asarray(rep.det_score)[rep.track_det[hit]].tolist()))
        want = (rep.track_status == active) & (tsu <= punish[rep.track_label])
        np.testing.assert_array_equal(rep.track_output, want)
        np.testing.assert_array_equal(rep.track_output_coasted, want & (tsu >= 1))
        assert not rep.track_output_early.any()
        for r in rep.outputs().tolist():
            lab = rep.track_label[r]
            assert rep.track_output_score[r] == pytest.approx(last[int(rep.track_id[r])] * decay[lab] ** tsu[r],
                                                              rel=1e-12)
        n_coasted += int(rep.track_output_coasted.sum())
    assert n_coasted > 0  # the count classes' punish_num = 1 rows: the check above saw coasted rows


def test_the_policy_is_per_class(demo_scene, default_run) -> None:
    """Coasting and early reporting for cars only: every other class's rows are the default run's, and the
    cars' reported rows a superset of theirs."""
    on = _run(load_tracker_config(None, ["lifecycle.classes.car.output.coast_frames=2",
                                         "lifecycle.classes.car.output.report_first_frames=3",
                                         "lifecycle.classes.car.output.coast_score_decay=0.5"]), demo_scene.frames)
    extra = 0
    for a, b in zip(default_run, on, strict=True):
        np.testing.assert_array_equal(a.track_id, b.track_id)  # the output rule changes no track's life
        np.testing.assert_array_equal(a.track_box, b.track_box)
        car = a.track_label == CAR
        np.testing.assert_array_equal(a.track_output[~car], b.track_output[~car])
        np.testing.assert_array_equal(a.track_output_score[~car], b.track_output_score[~car])
        assert not (a.track_output[car] & ~b.track_output[car]).any()
        extra += int((b.track_output[car] & ~a.track_output[car]).sum())
        for name in ("track_output_coasted", "track_output_early"):
            np.testing.assert_array_equal(getattr(a, name)[~car], getattr(b, name)[~car])
    assert extra > 0


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize("key,value", [
    ("coast_frames", "-1"), ("coast_frames", "1.5"), ("coast_frames", "true"),
    ("coast_score_decay", "1.5"), ("coast_score_decay", "-0.1"), ("coast_score_decay", "fast"),
    ("report_first_frames", "-2"), ("report_first_frames", "2.0"),
    ("report_score", "1.2"), ("report_score", "-0.5"), ("report_score", "high"),
])
def test_bad_policy_values_are_one_config_error_naming_the_key(key: str, value: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_tracker_config(None, [f"lifecycle.classes.pedestrian.output.{key}={value}"])
    msg = str(exc.value)
    assert f"lifecycle.classes.pedestrian.output.{key}" in msg and "\n" not in msg, msg


def test_a_policy_key_in_a_file_is_named_with_the_file(tmp_path) -> None:
    p = tmp_path / "policy.yaml"
    p.write_text("lifecycle: {classes: {car: {output: {coast_frames: -3}}}}\n")
    with pytest.raises(ConfigError) as exc:
        load_tracker_config(p)
    assert "policy.yaml" in str(exc.value) and "lifecycle.classes.car.output.coast_frames" in str(exc.value)

"""Per-model noise from the config to the filter: each motion model of a class with its own Q, R and P0
(``motion.classes.<class>.models.<model>.{noise,measurement}``), the sizes shared; the tracker's tables,
its behaviour, the per-track baseline, the warm-up, config errors and the official-noise preset."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from immmot.classes import TRACKING_CLASSES
from immmot.config import defaults
from immmot.config.presets import preset
from immmot.config.tree import TrackerConfig, load_tracker_config
from immmot.config.yamlio import to_mapping
from immmot.errors import ConfigError
from immmot.filter import motion as mo
from immmot.state import (
    AX, AY, MEAS_IDX, MODEL_INDEX, MODEL_NAMES, OMEGA, STATE_DIM, THETA, VX, VY, VZ, W, X, Y, Z,
)
from immmot.tracker import Tracker, _params

from conftest import counting_compiles

CAR = TRACKING_CLASSES.index("car")
CV, CA, CTRV, CTRA = (MODEL_INDEX[m] for m in ("CV", "CA", "CTRV", "CTRA"))
SIZES = [W, W + 1, W + 2]
Q = mo.NOISE_INDEX


def class_noise(c: str) -> tuple[dict, dict]:
    """A class's documented noise: the dataclass defaults with the class's deviations (immmot.config.defaults)."""
    return ({f.name: f.default for f in fields(mo.MotionNoise)} | defaults.MOTION_NOISE[c],
            {f.name: f.default for f in fields(mo.MeasurementNoise)} | defaults.MEASUREMENT_NOISE[c])


CAR_NOISE, CAR_MEAS = class_noise("car")

DEVIATION = ["motion.classes.car.models.CV.noise.q_acc=6.0", "motion.classes.car.models.CV.noise.std_vz=0.05",
             "motion.classes.car.models.CV.measurement.std_xy=0.05",
             "motion.classes.car.models.CTRA.noise.std_omega=0.9",
             "motion.classes.car.models.CTRA.measurement.std_theta=0.4"]


# ----------------------------------------------------------------------------- the tables


def test_class_params_hold_each_models_own_noise() -> None:
    """Rows of the deviating models carry their values (Q parameters, R, the newborn variances that come from
    them), every other row the class's, and the size entries are the same in every row of every class."""
    p = _params(load_tracker_config(None, DEVIATION))
    M = len(MODEL_NAMES)
    assert p.q.shape == (len(TRACKING_CLASSES), M, mo.NQ)
    assert p.R_diag.shape == (len(TRACKING_CLASSES), M, 9) and p.P0.shape == (len(TRACKING_CLASSES), M, STATE_DIM)
    car_q = np.array([CAR_NOISE[k] for k in ("q_acc", "q_acc_z", "q_jerk", "q_jerk_z", "q_omega", "q_yaw", "q_size")]
                     + [CAR_NOISE[k] ** 2 for k in ("std_acc", "std_acc_z", "std_omega")])
    np.testing.assert_array_equal(p.q[CAR, CA], car_q)
    np.testing.assert_array_equal(p.q[CAR, CTRV], car_q)
    cv = car_q.copy()
    cv[Q["q_acc"]] = 6.0
    np.testing.assert_array_equal(p.q[CAR, CV], cv)
    ctra = car_q.copy()
    ctra[Q["var_omega"]] = 0.9 ** 2
    np.testing.assert_array_equal(p.q[CAR, CTRA], ctra)
    std = {"xy": CAR_MEAS["std_xy"], "z": CAR_MEAS["std_z"], "v": CAR_MEAS["std_vxy"], "th": CAR_MEAS["std_theta"]}
    def r(xy: float, th: float) -> np.ndarray:
        return np.array([xy, xy, std["z"], CAR_MEAS["std_w"], CAR_MEAS["std_l"], CAR_MEAS["std_h"], std["v"],
                         std["v"], th]) ** 2

    np.testing.assert_allclose(p.R_diag[CAR, CV], r(0.05, std["th"]), rtol=1e-15)
    np.testing.assert_allclose(p.R_diag[CAR, CTRA], r(std["xy"], 0.4), rtol=1e-15)
    np.testing.assert_allclose(p.R_diag[CAR, CA], r(std["xy"], std["th"]), rtol=1e-15)
    # newborn variances: measured components from the model's R, the priors from its noise
    np.testing.assert_allclose(p.P0[CAR, CV, [X, Y]], 0.05 ** 2, rtol=1e-15)
    np.testing.assert_allclose(p.P0[CAR, CV, VZ], 0.05 ** 2, rtol=1e-15)
    np.testing.assert_allclose(p.P0[CAR, CA, [X, Y]], std["xy"] ** 2, rtol=1e-15)
    np.testing.assert_allclose(p.P0[CAR, CTRA, OMEGA], 0.9 ** 2, rtol=1e-15)
    np.testing.assert_allclose(p.P0[CAR, CTRA, THETA], 0.4 ** 2, rtol=1e-15)
    np.testing.assert_allclose(p.P0[CAR, CV, OMEGA], CAR_NOISE["std_omega"] ** 2, rtol=1e-15)
    # the shared sizes, and every other class, the same in every row
    np.testing.assert_array_equal(p.q[:, :, Q["q_size"]], p.q[:, :1, Q["q_size"]].repeat(M, 1))
    np.testing.assert_array_equal(p.R_diag[:, :, 3:6], p.R_diag[:, :1, 3:6].repeat(M, 1))
    np.testing.assert_array_equal(p.P0[:, :, SIZES], p.P0[:, :1, SIZES].repeat(M, 1))
    others = [c for c in range(len(TRACKING_CLASSES)) if c != CAR]
    for t in (p.q, p.R_diag, p.P0):
        np.testing.assert_array_equal(t[others], t[others][:, :1].repeat(M, 1))
    # no deviation anywhere: the tables of the default config are the class's in every row
    d = _params(TrackerConfig())
    for t in (d.q, d.R_diag, d.P0):
        np.testing.assert_array_equal(t, t[:, :1].repeat(M, 1))


def test_slots_a_class_does_not_use_get_the_class_values() -> None:
    """Pedestrian runs CTRA alone: a CV deviation does not reach its (masked) CV slot; single-model mode uses the
    one model's own noise."""
    p = _params(load_tracker_config(None, ["motion.classes.pedestrian.models.CV.noise.q_acc=9.0",
                                           "motion.classes.pedestrian.models.CTRA.noise.q_jerk=7.0"]))
    ped = TRACKING_CLASSES.index("pedestrian")
    assert not p.mask[ped, CV] and p.mask[ped, CTRA]
    assert p.q[ped, CV, Q["q_acc"]] == class_noise("pedestrian")[0]["q_acc"]
    assert p.q[ped, CTRA, Q["q_jerk"]] == 7.0
    s = _params(load_tracker_config(None, ["motion.mode=single", "motion.classes.car.single_model=CV",
                                           "motion.classes.car.models.CV.noise.q_acc=9.0",
                                           "motion.classes.car.models.CTRA.noise.q_jerk=7.0"]))
    assert s.mask[CAR].tolist() == [True, False, False, False]
    assert s.q[CAR, CV, Q["q_acc"]] == 9.0 and s.q[CAR, CTRA, Q["q_jerk"]] == CAR_NOISE["q_jerk"]


# ----------------------------------------------------------------------------- the tracker


def _run(frames: list, overrides: list[str]) -> list:
    tr = Tracker(load_tracker_config(None, overrides))
    return [tr.step(f) for f in frames]


def _sorted_boxes(report, keep: np.ndarray) -> np.ndarray:
    b = np.asarray(report.track_box)[keep]
    return b[np.lexsort(b.T[::-1])]


def test_a_cv_deviation_for_car_changes_car_tracks_only(demo_scene) -> None:
    frames = demo_scene.frames[:16]
    base = _run(frames, [])
    dev = _run(frames, DEVIATION)
    same = _run(frames, ["motion.classes.car.models.CV.noise.q_acc=0.5",  # the car's own values, restated
                         "motion.classes.car.models.CV.measurement.std_xy=0.25",
                         "motion.classes.car.models.CTRA.noise.std_omega=0.3"])
    assert CAR_NOISE["q_acc"] == 0.5 and CAR_MEAS["std_xy"] == 0.25 and CAR_NOISE["std_omega"] == 0.3
    differs = False
    for a, b, c in zip(base, dev, same):
        for name in ("track_id", "track_box", "track_mu", "loglik", "pred_model_box", "mu_post"):
            np.testing.assert_array_equal(getattr(a, name), getattr(c, name))
        car_a, car_b = np.asarray(a.track_label) == CAR, np.asarray(b.track_label) == CAR
        if car_a.sum() != car_b.sum() or not np.array_equal(_sorted_boxes(a, car_a), _sorted_boxes(b, car_b)):
            differs = True
        # association and lifecycle are per class: the other classes' tracks are exactly the same boxes
        np.testing.assert_array_equal(_sorted_boxes(a, ~car_a), _sorted_boxes(b, ~car_b))
    assert differs
    assert any(np.any(np.asarray(r.track_label) == CAR) for r in base)


def test_the_per_track_baseline_uses_each_models_noise(demo_scene) -> None:
    """The filterpy baseline (one filter per model, each with its model's R and Q) agrees with the vectorised
    tracker under per-model noise."""
    pytest.importorskip("filterpy")
    from immmot.bench.baseline_imm import agreement

    a = agreement(demo_scene.frames, load_tracker_config(None, DEVIATION), n_frames=6)
    assert a["same_track_ids"] and a["same_matches"] and a["track_rows_compared"] > 0
    assert a["max_abs_diff"]["track_mu"] < 1e-6 and a["max_abs_diff"]["loglik"] < 1e-6
    assert a["max_abs_diff"]["track_box"] < 1e-6


def test_the_warm_up_covers_per_model_noise() -> None:
    """The kernels take the per-model tables with the signatures the warm-up compiles: tracking with per-model
    noise after the warm-up compiles nothing."""
    pytest.importorskip("numba")
    from immmot import backend
    from immmot.warmup import warm_frames, warm_up

    if not backend.use_numba():
        pytest.skip("numba switched off")
    warm_up([TrackerConfig()], echo=None)

    with counting_compiles() as count:
        tr = Tracker(load_tracker_config(preset("imm_mot_official_noise.yaml")))
        for f in warm_frames():
            tr.step(f)
    assert count.n == 0


# ----------------------------------------------------------------------------- config errors


@pytest.mark.parametrize("key", ["noise.q_size", "measurement.std_w", "measurement.std_l", "measurement.std_h"])
def test_a_size_key_per_model_is_refused_naming_it(key: str, tmp_path) -> None:
    full = f"motion.classes.car.models.CV.{key}"
    with pytest.raises(ConfigError, match=full.replace(".", r"\.") + ".*shared by every model"):
        load_tracker_config(None, [f"{full}=0.5"])
    section, name = key.split(".")
    path = tmp_path / "c.yaml"
    path.write_text("motion:\n  classes:\n    car:\n      models:\n        CV:\n"
                    f"          {section}: {{{name}: 0.5}}\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: " + full.replace(".", r"\.")):
        load_tracker_config(path)


def test_unknown_model_and_key_are_named() -> None:
    with pytest.raises(ConfigError, match=r"models\.CTRX.*unknown motion model"):
        load_tracker_config(None, ["motion.classes.car.models.CTRX.noise.q_acc=1.0"])
    with pytest.raises(ConfigError, match=r"models\.CV\.noise\.q_accel.*unknown key"):
        load_tracker_config(None, ["motion.classes.car.models.CV.noise.q_accel=1.0"])


# ----------------------------------------------------------------------------- the official-noise preset


def test_official_noise_preset_is_the_official_per_step_noise() -> None:
    """configs/imm_mot_official_noise.yaml: the nuScenes preset except the per-model noise, which gives at the
    2 Hz step the official per-step variances where the comments say it does (Q = 100 I for CV / CA, I for CTRV /
    CTRA; R = 0.001 I and I on the core measurement), and the class's sizes."""
    cfg = load_tracker_config(preset("imm_mot_official_noise.yaml"))
    base = load_tracker_config(preset("imm_mot_nuscenes.yaml"))
    a, b = to_mapping(cfg), to_mapping(base)
    for c in TRACKING_CLASSES:
        assert set(a["motion"]["classes"][c]["models"]) == set(MODEL_NAMES)
        a["motion"]["classes"][c]["models"] = b["motion"]["classes"][c]["models"]
    assert a == b  # nothing else changed
    p = _params(cfg)
    core = [0, 1, 2, 6, 7, 8]  # x, y, z, vx, vy, theta of the measurement
    dt = np.array([0.5])
    x = np.zeros((1, STATE_DIM))
    for c in ("car", "bus", "bicycle"):
        k = TRACKING_CLASSES.index(c)
        np.testing.assert_allclose(p.R_diag[k, [CV, CA]][:, core], 0.001, rtol=1e-9)
        np.testing.assert_allclose(p.R_diag[k, [CTRV, CTRA]][:, core], 1.0, rtol=1e-15)
        sizes = np.array([class_noise(c)[1][s] for s in ("std_w", "std_l", "std_h")]) ** 2
        np.testing.assert_allclose(p.R_diag[k, :, 3:6], np.broadcast_to(sizes, (4, 3)), rtol=1e-15)
        assert np.all(p.q[k, :, Q["q_size"]] == class_noise(c)[0]["q_size"])
        Qm = {m: mo.MODELS[m].Q(x, dt, p.q[k, MODEL_INDEX[m]])[0] for m in MODEL_NAMES}
        assert math.isclose(Qm["CV"][X, X], 100.0, rel_tol=1e-12) and math.isclose(Qm["CV"][Z, Z], 100.0, rel_tol=1e-12)
        assert math.isclose(Qm["CA"][VX, VX], 100.0, rel_tol=1e-12)
        assert math.isclose(Qm["CTRV"][Y, Y], 1.0, rel_tol=1e-12)
        assert math.isclose(Qm["CTRA"][VY, VY], 1.0, rel_tol=1e-12)
        assert math.isclose(Qm["CTRV"][OMEGA, OMEGA], 1.0, rel_tol=1e-12)
        for m, var in (("CV", 100.0), ("CA", 100.0), ("CTRV", 1.0), ("CTRA", 1.0)):  # yaw walk q_yaw dt
            assert math.isclose(p.q[k, MODEL_INDEX[m], Q["q_yaw"]] * 0.5, var, rel_tol=1e-12)
        # P0: 0.01 on CV / CA's unmeasured vz and CA's acceleration; measured components start at R's 0.001
        np.testing.assert_allclose(p.P0[k, [CV, CA], VZ], 0.01, rtol=1e-12)
        np.testing.assert_allclose(p.P0[k, CA, [AX, AY]], 0.01, rtol=1e-12)
        np.testing.assert_allclose(p.P0[k, CV][MEAS_IDX[core]], 0.001, rtol=1e-9)

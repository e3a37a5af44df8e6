"""``immmot fit`` (immmot/fit/): estimates checked against data whose true noise is known.

* the robust scale recovers a Gaussian's standard deviation, and ignores a few gross outliers;
* R is recovered from detections made as ground truth plus known per-component noise, matched by
  centre distance, with the score filter applied;
* Q of CV (``q_acc``) is recovered from trajectories simulated with the discrete-time white-noise
  acceleration model itself (position variance ``q dt^3 / 3``, cross ``q dt^2 / 2``, velocity ``q dt``,
  written here from the definition, not taken from the filter's code);
* the written preset loads, derives from its base and changes exactly the fitted keys; the CLI's
  errors are one line.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from immmot.app.cli import app
from immmot.classes import TRACKING_CLASSES
from immmot.config.tree import TrackerConfig, load_tracker_config
from immmot.filter.motion import MeasurementNoise, MotionNoise
from immmot.fit.measurement import MIN_MATCHES, fit_measurement, robust_std
from immmot.fit.process import fit_model_noise, measurements
from immmot.fit.tracks import Tracks, read_frames
from immmot.frames import Detections, Frame, GroundTruth

from conftest import one_error_line

CAR = TRACKING_CLASSES.index("car")


def test_robust_std_recovers_sigma_and_ignores_outliers():
    rng = np.random.default_rng(1)
    r = rng.normal(0.3, 0.2, 40000)
    # the MAD's standard error is about 1.17 sigma / sqrt(n) = 0.6 % here: 3 % is five of them
    assert robust_std(r) == pytest.approx(0.2, rel=0.03)
    r[:2000] = rng.normal(0, 20, 2000)  # 5 % gross outliers move the plain std by two orders of magnitude
    assert np.std(r) > 3.0
    assert robust_std(r) == pytest.approx(0.2, rel=0.1)


def _frames(n_frames: int, stds: np.ndarray, seed: int = 0, low_score_every: int = 5) -> list[Frame]:
    """Cars on a line, annotated exactly; detections = truth + N(0, stds) in measurement order, every
    ``low_score_every``-th with a score under the car's score filter (and a gross error that must not count)."""
    rng = np.random.default_rng(seed)
    frames = []
    G = 40
    for k in range(n_frames):
        t = 0.5 * k
        boxes = np.column_stack([np.arange(G) * 10.0 + 8.0 * t, np.zeros(G), np.zeros(G), np.full(G, 1.9),
                                 np.full(G, 4.6), np.full(G, 1.7), np.zeros(G)])
        vel = np.column_stack([np.full(G, 8.0), np.zeros(G)])
        e = rng.standard_normal((G, 9)) * stds
        db = boxes + e[:, [0, 1, 2, 3, 4, 5, 8]]
        dv = vel + e[:, 6:8]
        score = np.full(G, 0.9)
        low = np.arange(G) % low_score_every == 0
        score[low] = 0.01
        db[low, 3] += 5.0  # a size error of the ignored detections: it must not reach R
        gt = GroundTruth(boxes, vel, np.full(G, CAR), tuple(f"obj{i}" for i in range(G)), np.full(G, 100))
        frames.append(Frame(scene="s", index=k, timestamp=t, token=f"t{k}", ego_pose=np.eye(4), lidar_pose=np.eye(4),
                            detections=Detections(db, dv, score, np.full(G, CAR)), gt=gt))
    return frames


def test_measurement_noise_recovered_from_matched_detections():
    stds = np.array([0.2, 0.2, 0.1, 0.05, 0.15, 0.08, 0.3, 0.3, 0.07])
    tracks, res = read_frames(_frames(120, stds), TrackerConfig().preprocess.score_thresholds())
    assert len(res.r[CAR]) == 120 * 32  # 8 of 40 per frame under the score filter
    assert tracks.alive.shape == (40, 120) and tracks.alive.all() and tracks.steps == 40 * 119
    fitted = fit_measurement(res.r[CAR], MeasurementNoise()).noise
    got = [fitted.std_xy, fitted.std_xy, fitted.std_z, fitted.std_w, fitted.std_l, fitted.std_h, fitted.std_vxy,
           fitted.std_vxy, fitted.std_theta]
    # 3840 samples per component (7680 for the pooled ones): the MAD scale's standard error is 1.17 / sqrt(n),
    # under 2 %; 10 % is five of them
    np.testing.assert_allclose(got, stds, rtol=0.1)


def test_too_few_matches_keep_the_base():
    base = MeasurementNoise(std_xy=0.7)
    f = fit_measurement(np.zeros((MIN_MATCHES - 1, 9)), base)
    assert f.kept and f.noise == base


def _cv_tracks(q_acc: float, n: int = 200, steps: int = 30, dt: float = 0.5, seed: int = 3) -> Tracks:
    """Trajectories of the continuous white-noise acceleration model, discretised exactly per axis:
    Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]; yaw and sizes constant."""
    rng = np.random.default_rng(seed)
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q_acc * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    L = np.linalg.cholesky(Q)
    z = np.zeros((n, steps, 9))
    for axis, (p, v) in enumerate(((0, 6), (1, 7))):
        s = np.zeros((n, 2))
        s[:, 1] = rng.normal(0, 5, n)
        for k in range(steps):
            z[:, k, p], z[:, k, v] = s[:, 0], s[:, 1]
            s = s @ F.T + rng.standard_normal((n, 2)) @ L.T
    z[..., 3:6] = (1.9, 4.6, 1.7)
    t = np.broadcast_to(np.arange(steps) * dt, (n, steps)).copy()
    return Tracks(t, z, np.ones((n, steps), bool), np.full(n, CAR), 1)


@pytest.mark.parametrize("q_true", [0.3, 3.0])
def test_cv_process_noise_recovered_by_likelihood(q_true):
    tracks = _cv_tracks(q_true)
    meas = MeasurementNoise(std_xy=0.1, std_vxy=0.3)
    z = measurements(tracks, meas, seed=0)
    start = MotionNoise(q_acc=1.0, q_yaw=0.01)
    f = fit_model_noise(tracks, z, "CV", start, meas, max_evals=40)
    # 200 x 29 predicted steps of a 4-D measurement: the MLE of one scale parameter is within a few per cent
    assert f.psds["q_acc"] == pytest.approx(q_true, rel=0.1)
    assert f.loglik >= f.base_loglik
    assert f.noise.q_jerk == start.q_jerk  # the model's other PSDs are not touched


def test_fit_cli_writes_a_preset_that_changes_only_fitted_keys(demo_scene, tmp_path):
    out = tmp_path / "fitted.yaml"
    r = CliRunner().invoke(app, ["fit", "--dataroot", str(demo_scene.summary.root), "--detections",
                                 str(demo_scene.summary.detections_path), "--split", "synth_val",
                                 "--classes", "pedestrian", "--out", str(out)])
    assert r.exit_code == 0, r.output
    text = out.read_text()
    assert text.startswith("# Tracker noise fitted by `immmot fit`") and "split: synth_val" in text
    doc = yaml.safe_load(text)
    assert doc["derive"] == {"from": "imm_mot_nuscenes.yaml"}
    assert set(doc["motion"]["classes"]) == {"pedestrian"}
    cfg, base = load_tracker_config(out), TrackerConfig()
    for c in TRACKING_CLASSES:
        if c != "pedestrian":
            assert cfg.motion.classes[c] == base.motion.classes[c], c
    ped = cfg.motion.classes["pedestrian"]
    assert ped.measurement != base.motion.classes["pedestrian"].measurement
    assert set(ped.models) == {"CTRA"} and set(ped.models["CTRA"].noise) == {"q_jerk", "q_omega", "q_yaw"}
    assert all(math.isfinite(v) and v > 0 for v in ped.models["CTRA"].noise.values())
    assert cfg.lifecycle == base.lifecycle and cfg.association == base.association
    again = CliRunner().invoke(app, ["fit", "--dataroot", str(demo_scene.summary.root), "--detections",
                                     str(demo_scene.summary.detections_path), "--split", "synth_val",
                                     "--classes", "pedestrian", "--out", str(out)])
    assert "already exists" in one_error_line(again)
    assert out.read_text() == text


@pytest.mark.parametrize("args, expect", [
    (["--out", "x.json"], "YAML"),
    (["--out", "x.yaml"], "give exactly one source"),
    (["--out", "x.yaml", "--dataroot", "nope", "--detections", "nope.json", "--classes", "car,plane"], "plane"),
])
def test_fit_cli_errors_are_one_line(tmp_path, monkeypatch, args, expect):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["fit", *args])
    assert expect in one_error_line(r)
    assert list(tmp_path.iterdir()) == []


def test_bench_accuracy_reads_the_fitted_rows():
    """The bench's tables with fitted twins: both variants rendered, and the IMM-vs-single reading computed from
    the numbers (here the fitted IMM is ahead overall, the unfitted one is not)."""
    from immmot.bench.accuracy import FIT_SUFFIX, METRICS, SINGLE_MODELS, render_markdown

    def run(amota: float) -> dict:
        o = dict.fromkeys(METRICS, 1.0) | {"amota": amota}
        return {"overall": o, "per_class": {"car": dict(o), "pedestrian": dict(o) | {"amota": amota - 0.1}}}

    runs = {"8_full": run(0.60), "8_full" + FIT_SUFFIX: run(0.70)}
    for k, m in enumerate(SINGLE_MODELS):
        runs[f"single_{m}"] = run(0.62 - 0.01 * k)
        runs[f"single_{m}{FIT_SUFFIX}"] = run(0.65 - 0.01 * k)
    fit = {"train_world": {"scenes": 2, "seed": 1011, "samples": 80, "split": "synth_train"}, "seconds": 1.0,
           "classes": {}}
    md = render_markdown({"world": {"scenes": 2, "seed": 11, "samples": 80, "split": "synth_val"},
                          "parts": ["models"], "runs": runs, "fit": fit})
    assert md.count("## Figure 6") == 2 and "with the noise fitted on the training world" in md
    readings = [ln for ln in md.splitlines() if ln.startswith("IMM (row 8) overall AMOTA")]
    assert len(readings) == 2
    assert "0.600, best single-model configuration CV 0.620: the IMM is not ahead overall" in readings[0]
    assert "0.700, best single-model configuration CV 0.650: the IMM is ahead overall" in readings[1]
    assert "classes where some single model is ahead of it: car, pedestrian" in readings[0]
    assert readings[1].endswith("classes where some single model is ahead of it: none.")


def test_fitted_transitions_are_written_as_valid_probabilities():
    """Rounded to four digits, a fitted Markov matrix and initial vector still sum to 1 and load as a config."""
    import dataclasses

    from immmot.config.tree import tracker_config_from_mapping
    from immmot.fit.measurement import MeasurementFit
    from immmot.fit.preset import ClassFit, FitResult
    from immmot.fit.process import TransitionFit, uniform_markov

    base = TrackerConfig()
    imm = dataclasses.replace(base.motion.classes["car"].imm,
                              markov=uniform_markov(0.98717, ("CV", "CA", "CTRV", "CTRA")),
                              initial=(0.288314, 0.0599312, 0.3000004, 0.3517544))
    cf = ClassFit(MeasurementFit(base.motion.classes["car"].measurement, 0, True, (0.0,) * 9),
                  transitions=TransitionFit(imm, 0.98717, 0.0, 0.0))
    mapping = FitResult({"car": cf}, base, 1, 1).mapping()
    written = mapping["motion"]["classes"]["car"]["imm"]
    assert all(abs(sum(row) - 1.0) < 1e-12 for row in written["markov"]) and abs(sum(written["initial"]) - 1) < 1e-12
    cfg = tracker_config_from_mapping(mapping)
    np.testing.assert_allclose(cfg.motion.classes["car"].imm.markov, imm.markov, atol=1e-4)
    np.testing.assert_allclose(cfg.motion.classes["car"].imm.initial, imm.initial, atol=1e-4)


def test_frames_without_ground_truth_break_tracks_and_none_at_all_is_an_error():
    import dataclasses

    from immmot.errors import InputError

    frames = _frames(6, np.full(9, 0.1))
    frames[3] = dataclasses.replace(frames[3], gt=None)  # a frame with nothing annotated (KITTI: no label line)
    tracks, res = read_frames(frames, TrackerConfig().preprocess.score_thresholds())
    assert tracks.alive.shape == (40, 6) and not tracks.alive[:, 3].any() and tracks.alive[:, [0, 1, 2, 4, 5]].all()
    assert tracks.steps == 40 * 3  # 0->1, 1->2, 4->5
    assert len(res.r[CAR]) == 5 * 32
    with pytest.raises(InputError, match="no frame of the source has ground truth"):
        read_frames([dataclasses.replace(f, gt=None) for f in frames], TrackerConfig().preprocess.score_thresholds())

"""Weak messages and first-run surprises through the CLI: each case gives the line a user needs and
leaves on disk exactly what it should.

Weak before, right now:

* an invalid ``--set`` value is reported as that ``--set`` argument (the preset file is fine), in
  ``immmot track`` and ``immmot synth``; a value in a file, or in the base a preset derives from,
  still names that file;
* ``1e-3`` and ``1e300`` (every decimal form Python's ``float()`` reads) are numbers, in ``--set``
  values and in config files; words stay words and integers stay integers;
* an Argoverse 2 log without ``calibration/egovehicle_SE3_sensor.feather`` is tracked with the
  up_lidar at AV2's nominal mount and one warning line naming the missing file; the recording
  summary's size is the recording's;
* numba's first-use compile happens before the timed loop, announced ("compiling kernels (first
  run only) ...") and timed; with a warm cache the warm-up says nothing; ``make install`` runs it.

Good before, kept (each case once; the ones tested elsewhere are named there):

* config file and ``--set`` syntax errors: one ``error:`` line, exit 2, nothing written: here (an
  unknown ``--set`` key: tests/test_cli.py::test_track_refuses_to_overwrite_and_reports_bad_input);
* ``IMMMOT_NUMBA=0`` gives the compiled path's results to the JSON's rounding: here, through the
  CLI (the reports to 1e-9: tests/test_imm_kernels.py::test_tracker_reports_agree).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from immmot import backend, warmup
from immmot.app.cli import app
from immmot.config.tree import load_tracker_config
from immmot.config.yamlio import parse_override
from immmot.errors import ConfigError
from immmot.synth.pipeline import load_synth_config

from conftest import (ROOT, TRACKER_CFG, WORLD_CFG, Compiles, counting_compiles, needs_log, nonblank_lines,
                      one_error_line, shipped_log, write_table)

Q_ACC = "motion.classes.car.noise.q_acc"
needs_numba = pytest.mark.skipif(not backend.use_numba(), reason="numba not installed or IMMMOT_NUMBA=0")


@pytest.fixture(scope="module")
def world(demo_scene):
    """The demo scene's dataroot and detections (read-only)."""
    return Path(demo_scene.summary.root), Path(demo_scene.summary.detections_path)


def _track(world, out: Path, *extra: str):
    root, detections = world
    return CliRunner().invoke(app, ["track", "--dataroot", str(root), "--detections", str(detections),
                                    "--out", str(out), *extra])


def _nothing_written(out: Path) -> None:
    """No results and no work folder or temporary file beside them."""
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]


# ----------------------------------------------------------------------------- 8. --set values and numbers


def test_a_bad_set_value_names_the_set_argument_not_the_preset(world, tmp_path) -> None:
    out = tmp_path / "res.json"
    line = one_error_line(_track(world, out, "--set", f"{Q_ACC}=-1"))
    assert line == f"error: --set {Q_ACC}=-1: must be > 0.0, got -1.0"
    _nothing_written(out)
    # a cross-field check and an unknown class: still the --set argument, with the key that failed
    line = one_error_line(_track(world, out, "--set", "lifecycle.classes.car.dw.active=0.01"))
    assert line.startswith("error: --set lifecycle.classes.car.dw.active=0.01: ") and ".yaml" not in line
    line = one_error_line(_track(world, out, "--set", "motion.classes.cat.imm.mu_floor=0.1"))
    assert line.startswith("error: --set motion.classes.cat.imm.mu_floor=0.1: motion.classes.cat: unknown class")
    _nothing_written(out)


def test_a_bad_set_value_of_the_world_names_the_set_argument(tmp_path) -> None:
    out = tmp_path / "w"
    r = CliRunner().invoke(app, ["synth", str(out), "--set", "world.n_scenes=0"])
    line = one_error_line(r)
    assert line.startswith("error: --set world.n_scenes=0: must be ") and "synth_demo.yaml" not in line
    assert not out.exists()


def test_a_bad_value_in_the_file_still_names_the_file(world, tmp_path) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("motion: {classes: {car: {noise: {q_acc: -1}}}}\n")
    out = tmp_path / "res.json"
    line = one_error_line(_track(world, out, "--config", str(cfg), "--set", "motion.classes.car.noise.q_jerk=2"))
    assert line == f"error: {cfg}: {Q_ACC}: must be > 0.0, got -1.0"
    _nothing_written(out)
    # an override of the same key replaces the file's value
    assert load_tracker_config(cfg, [f"{Q_ACC}=2"]).motion.classes["car"].noise.q_acc == 2.0


def test_errors_inside_a_derived_preset_base_name_the_base_file(world, tmp_path) -> None:
    (tmp_path / "base.yaml").write_text("motion: {classes: {car: {noise: {q_acc: -1}}}}\n")
    derived = tmp_path / "fast.yaml"
    derived.write_text("derive: {from: base.yaml, frame_rate: [2, 1e1]}\n")
    out = tmp_path / "res.json"
    line = one_error_line(_track(world, out, "--config", str(derived), "--set", "output.post_nms=true"))
    assert line == f"error: {derived}: derive.from: {tmp_path / 'base.yaml'}: {Q_ACC}: must be > 0.0, got -1.0"
    _nothing_written(out)


def test_exponent_numbers_are_numbers_in_set_values(world, tmp_path) -> None:
    out = tmp_path / "res.json"
    r = _track(world, out, "--set", f"{Q_ACC}=1e-3", "--set", "output.post_nms_iou=5E-2")
    assert r.exit_code == 0, r.output
    assert out.exists() and json.loads(out.read_text())["results"]
    cfg = load_tracker_config(TRACKER_CFG, [f"{Q_ACC}=1e300", "output.post_nms_iou=5E-2"])
    assert cfg.motion.classes["car"].noise.q_acc == 1e300 and cfg.output.post_nms_iou == 0.05
    with pytest.raises(ConfigError, match=rf"^--set {Q_ACC}=1e400: must be finite"):  # float('1e400') is inf
        load_tracker_config(TRACKER_CFG, [f"{Q_ACC}=1e400"])


def test_exponent_numbers_are_numbers_in_config_files(tmp_path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("motion: {classes: {car: {noise: {q_acc: 1e-3, q_jerk: 2E+1}}}}\noutput: {post_nms_iou: .5e-1}\n")
    c = load_tracker_config(cfg)
    assert c.motion.classes["car"].noise.q_acc == 1e-3 and c.motion.classes["car"].noise.q_jerk == 20.0
    assert c.output.post_nms_iou == 0.05
    world = tmp_path / "w.yaml"
    world.write_text("lidar: {max_range: 6.5e1}\ndetector: {}\n")
    assert load_synth_config(world).lidar.max_range == 65.0


@pytest.mark.parametrize("text,value", [
    ("1e-3", 1e-3), ("1E300", 1e300), ("5e+2", 500.0), ("-2.5e-1", -0.25), ("+1.e3", 1000.0), (".5e1", 5.0),
    ("1_000e-3", 1.0), ("1.0e-3", 1e-3), ("0.5", 0.5), ("3", 3), ("-7", -7), ("1_000", 1000),
    ("CTRA", "CTRA"), ("inf", "inf"), ("nan", "nan"), ("e5", "e5"), ("1e", "1e"), ("1e3x", "1e3x"),
    ("1.2.3", "1.2.3"), ("1e3.5", "1e3.5"), ("'1e-3'", "1e-3"),
])
def test_words_stay_words_and_integers_stay_integers(text: str, value) -> None:
    got = parse_override(f"a.b={text}")[1]
    assert got == value and type(got) is type(value)


def test_an_integer_field_keeps_integers_and_names_the_set_argument() -> None:
    assert type(load_synth_config(WORLD_CFG, ["world.n_scenes=2"]).world.n_scenes) is int
    with pytest.raises(ConfigError, match=r"^--set world.n_scenes=2e0: expected an integer, got 2.0$"):
        load_synth_config(WORLD_CFG, ["world.n_scenes=2e0"])


# ----------------------------------------------------------------------------- kept: syntax errors


def test_config_file_and_set_syntax_errors_are_one_line_and_write_nothing(world, tmp_path) -> None:
    out = tmp_path / "res.json"
    broken = tmp_path / "broken.yaml"
    broken.write_text("motion:\n  mode: imm\n  classes: {car: [1, 2}\n")
    assert one_error_line(_track(world, out, "--config", str(broken))).startswith(f"error: {broken}: line 3 invalid YAML")
    assert one_error_line(_track(world, out, "--config", str(tmp_path / "none.yaml"))) == \
        f"error: {tmp_path / 'none.yaml'}: config file not found"
    assert "expected KEY=VALUE" in one_error_line(_track(world, out, "--set", "motion.mode"))
    assert "value is not valid YAML" in one_error_line(_track(world, out, "--set", "motion.mode=[imm"))
    assert "mode is not a section" in one_error_line(_track(world, out, "--set", "motion.mode.x=1"))
    _nothing_written(out)


# ----------------------------------------------------------------------------- 10. an AV2 log without calibration

FRAMES = 20


@pytest.fixture(scope="module")
def log_without_calibration(tmp_path_factory) -> Path:
    """The shipped log's first 20 annotated frames and its ego poses, without the calibration file."""
    if not shipped_log().is_dir():
        pytest.skip("shared AV2 log not present")
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.feather as pf

    src = shipped_log()
    root = tmp_path_factory.mktemp("av2") / src.name
    ann = pf.read_table(str(src / "annotations.feather"))
    first = np.unique(ann.column("timestamp_ns").to_numpy())[:FRAMES]
    ann = ann.filter(pc.is_in(ann.column("timestamp_ns"), value_set=pa.array(first)))
    write_table(root / "annotations.feather", {n: ann.column(n) for n in ann.column_names})
    shutil.copyfile(src / "city_SE3_egovehicle.feather", root / "city_SE3_egovehicle.feather")
    assert not (root / "calibration").exists()
    return root


@pytest.fixture(scope="module")
def av2_run(log_without_calibration, tmp_path_factory):
    """``immmot track`` of that log in a subprocess (the warning as a user's terminal shows it)."""
    folder = tmp_path_factory.mktemp("av2_run")
    out, rrd = folder / "res.json", folder / "rec.rrd"
    r = subprocess.run([sys.executable, "-m", "immmot.app.cli", "track", "--av2-log", str(log_without_calibration),
                        "--simulate-detections", "--out", str(out), "--rrd", str(rrd)],
                       capture_output=True, text=True, timeout=300, env={**os.environ, "CI": "1"}, cwd=folder)
    return r, out, rrd


@needs_log
def test_a_log_without_calibration_is_tracked_with_one_warning_naming_the_file(av2_run,
                                                                              log_without_calibration) -> None:
    r, out, rrd = av2_run
    assert r.returncode == 0, r.stdout + r.stderr
    missing = log_without_calibration / "calibration" / "egovehicle_SE3_sensor.feather"
    warnings = [ln for ln in nonblank_lines(r.stderr) if "calibration" in ln]
    assert len(warnings) == 1 and warnings[0].startswith(f"warning: {missing} not found"), r.stderr
    assert "nominal mount" in warnings[0]
    assert not [ln for ln in nonblank_lines(r.stderr) if ln.startswith("error")]
    assert len(json.loads(out.read_text())["results"]) == FRAMES
    assert rrd.exists() and not list(rrd.parent.glob("*partial*"))
    assert not (log_without_calibration / "calibration").exists()  # nothing written into the log


@needs_log
def test_the_nominal_mount_is_the_shipped_calibration_to_a_centimetre(log_without_calibration) -> None:
    from immmot.data.av2.log import NOMINAL_EGO_T_UP_LIDAR, iter_frames, read_log

    calibrated = read_log(shipped_log())
    assert not calibrated.nominal_mount
    np.testing.assert_allclose(calibrated.ego_T_lidar, NOMINAL_EGO_T_UP_LIDAR, atol=0.011)
    bare = read_log(log_without_calibration)
    assert bare.nominal_mount and "nominal mount" in bare.summary()
    f = next(iter_frames(bare))
    np.testing.assert_allclose(f.lidar_pose, f.ego_pose @ NOMINAL_EGO_T_UP_LIDAR)


@needs_log
def test_the_recording_summary_gives_the_recording_size(av2_run) -> None:
    r, _, rrd = av2_run
    assert r.returncode == 0, r.stdout + r.stderr
    m = re.search(rf"wrote {re.escape(str(rrd))} \((\d+) frames, ([\d.]+) MB,", r.stdout)
    assert m is not None, r.stdout
    files = sorted(rrd.parent.glob("rec*.rrd"))  # the recording and its per-track file
    size = sum(f.stat().st_size for f in files) / 1e6
    assert int(m.group(1)) == FRAMES
    assert size > 0.1 and abs(float(m.group(2)) - size) <= 0.05 + 1e-9, (m.group(0), size)


# ----------------------------------------------------------------------------- 11. numba's first-use compile


@pytest.fixture
def cold_kernel(monkeypatch):
    """The IMM's probability-floor kernel as a fresh dispatcher without an on-disk cache (numba has to
    compile it on first use, as on a fresh machine), and a process in which nothing was warmed."""
    import numba

    from immmot.filter import kernels

    monkeypatch.setitem(kernels._compiled(), "floor", numba.njit(kernels._k_floor))
    monkeypatch.setattr(warmup, "_WARM", [])


@needs_numba
def test_the_warm_up_announces_and_times_a_compile_and_is_silent_when_warm(cold_kernel) -> None:
    cfg = load_tracker_config(TRACKER_CFG)
    lines: list[str] = []
    first = warmup.warm_up([cfg], lines.append)
    assert first.compiled >= 1
    assert lines[0] == "compiling kernels (first run only) ..." and len(lines) == 2
    assert re.fullmatch(r"compiled in \d+\.\d s; later runs load the kernels from numba's cache", lines[1])
    again = warmup.warm_up([cfg], lines.append)
    assert again.compiled == 0 and len(lines) == 2


@needs_numba
def test_the_reported_speed_never_includes_the_compile(world, tmp_path, cold_kernel, monkeypatch) -> None:
    import immmot.app.pipeline as pipeline

    during = Compiles()
    timed = pipeline.run_tracker

    def counted(*args, **kwargs):
        with counting_compiles() as c:
            try:
                return timed(*args, **kwargs)
            finally:
                during.n += c.n

    monkeypatch.setattr(pipeline, "run_tracker", counted)
    out = tmp_path / "res.json"
    r = _track(world, out)
    assert r.exit_code == 0, r.output
    lines = nonblank_lines(r.output)
    i = lines.index("compiling kernels (first run only) ...")
    done = next(k for k, ln in enumerate(lines) if ln.startswith("compiled in "))
    assert i < done < next(k for k, ln in enumerate(lines) if ln.startswith("tracked 40 frames"))
    assert during.n == 0
    assert out.exists()


def test_a_warm_cache_warms_up_silently_and_make_install_runs_it() -> None:
    r = subprocess.run([sys.executable, "-m", "immmot.warmup"], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "CI": "1"})
    assert r.returncode == 0 and r.stdout == "" and r.stderr == "", r.stdout + r.stderr
    recipe = (ROOT / "Makefile").read_text().split("$(VENV)/.installed:", 1)[1].split("\n\n", 1)[0]
    assert "\t$(BIN)/python -m immmot.warmup\n" in recipe + "\n"


# ----------------------------------------------------------------------------- kept: IMMMOT_NUMBA=0


def test_the_numpy_references_give_the_compiled_results_to_the_json_rounding(world, tmp_path) -> None:
    from immmot.data.nuscenes.results import DECIMALS

    compiled, reference = tmp_path / "numba.json", tmp_path / "numpy.json"
    root, detections = world
    child = subprocess.Popen([sys.executable, "-m", "immmot.app.cli", "track", "--dataroot", str(root),
                              "--detections", str(detections), "--out", str(reference)],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env={**os.environ, "CI": "1", "IMMMOT_NUMBA": "0"})
    r = _track(world, compiled)  # meanwhile, in this process: the compiled kernels
    output, _ = child.communicate(timeout=300)
    assert r.exit_code == 0, r.output
    assert child.returncode == 0, output
    assert "compiling" not in output  # nothing to compile on the numpy references
    a, b = (json.loads(f.read_text()) for f in (compiled, reference))
    assert a["meta"] == b["meta"] and a["results"].keys() == b["results"].keys()
    boxes = 0
    for token, rows in a["results"].items():
        other = b["results"][token]
        assert [(x["tracking_id"], x["tracking_name"]) for x in rows] == \
            [(y["tracking_id"], y["tracking_name"]) for y in other], token
        for x, y in zip(rows, other):
            for key, decimals in DECIMALS.items():
                field = {"score": "tracking_score"}.get(key, key)
                if field in x:  # one unit of the last written decimal at most (a rounding boundary)
                    np.testing.assert_allclose(x[field], y[field], rtol=0, atol=1.0001 * 10.0 ** -decimals)
            boxes += 1
    assert boxes > 1000

"""`immmot sweep`: spec parsing, validation before any trial, a grid on a local Ray and on a process pool
(the same table), the trials' scores against the plain pipeline and the fast evaluation, best.yaml
reproducing its trial, an Optuna search, the objective's direction, errors and interrupts.

The world is the one-scene demo world of tests/conftest.py; its only scene is in split synth_val, so
the sweeps here name that split (a sweep's default is the training split). One local Ray instance is
started for the file (module fixture) and shut down after it; the sweep reuses it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from immmot.app import sweep as sw
from immmot.app.cli import app
from immmot.classes import TRACKING_CLASSES
from immmot.config.presets import TRACKER_PRESET, preset
from immmot.config.tree import load_tracker_config
from immmot.errors import ConfigError, InputError
from immmot.eval.nuscenes import ClassMetrics

from conftest import ROOT, nonblank_lines, one_error_line

PNG = b"\x89PNG\r\n\x1a\n"
GRID = ["--grid", "lifecycle.override=dw,count", "--grid", "association.stage1.car.threshold=1.0,1.6"]
FIXED = ["--set", "lifecycle.classes.pedestrian.dw.active=0.4"]  # every trial's, and best.yaml's
GRID_KEYS = ["lifecycle.override", "association.stage1.car.threshold"]


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the file (analytics off), shut down at the end."""
    ray = pytest.importorskip("ray")
    saved = {k: os.environ.get(k) for k in ("CI", "RAY_USAGE_STATS_ENABLED")}
    os.environ["CI"] = "1"
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    term = signal.getsignal(signal.SIGTERM)  # ray.init replaces it
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    signal.signal(signal.SIGTERM, term)
    yield ray
    ray.shutdown()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def data_args(world) -> list[str]:
    root = world.summary.root
    return ["--dataroot", str(root), "--detections", str(world.summary.detections_path), "--split", "synth_val"]


def sweep_cli(world, out: Path, *args: str):
    return CliRunner().invoke(app, ["sweep", *data_args(world), "--out", str(out), "--workers", "2", *args])


@pytest.fixture(scope="module")
def grids(demo_scene, local_ray, tmp_path_factory) -> dict[str, tuple[Path, str]]:
    """The 2 x 2 grid swept on the local Ray and on the process pool: backend -> (out folder, output)."""
    base = tmp_path_factory.mktemp("sweep")
    runs = {}
    for backend in ("ray", "pool"):
        r = sweep_cli(demo_scene, base / backend, "--backend", backend, *GRID, *FIXED)
        assert r.exit_code == 0, r.output
        runs[backend] = (base / backend, r.output)
    return runs


def load(out: Path) -> dict:
    def no_nan(x):
        raise AssertionError(f"sweep.json holds {x} (not strict JSON)")

    return json.loads((out / "sweep.json").read_text(), parse_constant=no_nan)


def same_metrics(a: dict, b: dict) -> bool:
    """Every metric equal (None, the JSON form of a class without ground truth, equal to None)."""
    return a.keys() == b.keys() and all(
        (x is None and y is None) or (x is not None and y is not None and x == y) for x, y in
        ((a[k], b[k]) for k in a))


# ----------------------------------------------------------------------------- parsing (nothing runs)


def test_grid_specs_are_a_cartesian_product():
    axes = sw.parse_grid(["a.b=1,2,3", "c=x,y", "d=[1, 2],[3]"])
    assert [a.key for a in axes] == ["a.b", "c", "d"]
    assert axes[2].values == ("[1, 2]", "[3]")  # commas inside brackets do not split
    points = sw.grid_points(axes)
    assert len(points) == 3 * 2 * 2 and len(set(points)) == 12
    assert points[0] == ("a.b=1", "c=x", "d=[1, 2]") and points[-1] == ("a.b=3", "c=y", "d=[3]")
    assert sw.params_of(points[1]) == {"a.b": 1, "c": "x", "d": [3]}


def test_search_specs():
    f, i, lg, ch = sw.parse_search(["x.y=0.1:0.9", "n=2:20:int", "s=1e-3:1:log", "k=dw|count|confidence"])
    assert (f.kind, f.low, f.high) == ("float", 0.1, 0.9) and isinstance(f.low, float)
    assert (i.kind, i.low, i.high) == ("int", 2, 20)
    assert (lg.kind, lg.low) == ("log", 0.001)
    assert ch.kind == "choice" and ch.choices == ("dw", "count", "confidence")
    v = 0.1 + 1 / 3
    assert sw.params_of([f.override(v)]) == {"x.y": v}  # the --set text reads back the exact float
    assert i.override(7) == "n=7" and ch.override("dw") == "k=dw"


@pytest.mark.parametrize("parse, spec, key", [
    (sw.parse_grid, "lifecycle.override", "lifecycle.override"),
    (sw.parse_grid, "lifecycle.override=", "lifecycle.override"),
    (sw.parse_grid, "a.b=1,,2", "a.b"),
    (sw.parse_grid, "a.b=1,2,1", "a.b"),
    (sw.parse_grid, "a..b=1", "a..b"),
    (sw.parse_search, "a.b=0.5:0.1", "a.b"),
    (sw.parse_search, "a.b=x:1", "a.b"),
    (sw.parse_search, "a.b=1:2:cubic", "a.b"),
    (sw.parse_search, "a.b=0.5:2:int", "a.b"),
    (sw.parse_search, "a.b=0:1:log", "a.b"),
    (sw.parse_search, "a.b=1:2:3:4", "a.b"),
    (sw.parse_search, "a.b=dw|", "a.b"),
    (sw.parse_search, "a.b=7", "a.b"),
])
def test_bad_specs_name_their_key(parse, spec, key):
    with pytest.raises(InputError, match=key.replace(".", r"\.")):
        parse([spec])


def test_a_key_given_twice():
    with pytest.raises(InputError, match="a.b: the key is given twice"):
        sw.parse_grid(["a.b=1", "a.b=2"])
    with pytest.raises(InputError, match="a.b: the key is given twice"):
        sw.parse_search(["a.b=1:2", "a.b=x|y"])


def test_metric_directions():
    # one direction for every metric the evaluation reports, and the ones a user would expect
    assert set(sw.METRIC_DIRECTIONS) == {f.name for f in dataclasses.fields(ClassMetrics)}
    assert {k for k, d in sw.METRIC_DIRECTIONS.items() if d == "min"} == {"amotp", "ml", "ids", "fp", "fn", "frag"}
    ids, car = sw.parse_metric("ids"), sw.parse_metric("amota:car")
    assert ids.direction == "min" and (car.name, car.cls, car.direction) == ("amota", "car", "max")
    trials = [{"number": n, "value": v} for n, v in enumerate([3.0, 1.0, math.nan, 1.0, 2.0])]
    assert [t["number"] for t in sorted(trials, key=lambda t: (ids.better_first(t["value"]), t["number"]))] \
        == [1, 3, 4, 0, 2]  # least first, ties by number, NaN last
    assert [t["number"] for t in sorted(trials, key=lambda t: (car.better_first(t["value"]), t["number"]))] \
        == [0, 4, 1, 3, 2]
    assert sw.parse_metric(" IDS: ") == sw.Metric("ids")
    for bad in ("motp", "amota:cat"):
        with pytest.raises(InputError, match="--metric"):
            sw.parse_metric(bad)


def test_without_ray_the_pool_and_one_line(monkeypatch):
    monkeypatch.setattr(sw, "ray_available", lambda: False)
    said = []
    runner = sw.make_runner(None, 1, None, said.append)
    try:
        assert isinstance(runner, sw.PoolRunner) and runner.workers == 1
    finally:
        runner.close()
    assert len(said) == 1 and "Ray is not installed" in said[0]
    for backend, address in (("ray", None), (None, "10.0.0.1:6379")):
        with pytest.raises(InputError, match="needs Ray"):
            sw.make_runner(backend, 1, address, said.append)
    with pytest.raises(InputError, match="--address"):
        sw.make_runner("pool", 1, "10.0.0.1:6379", said.append)


def test_a_cluster_address_is_checked_first():
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
        with pytest.raises(InputError, match=f"--address {address}: no Ray cluster answers there"):
            sw.check_address(address)
    with pytest.raises(InputError, match="expected HOST:PORT"):
        sw.check_address("cluster-head")


def test_search_without_optuna_is_one_error(monkeypatch, demo_scene, tmp_path):
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna raises ImportError
    with pytest.raises(InputError, match="needs Optuna"):
        sw.run_sweep(tmp_path / "out", sw.SweepData(str(demo_scene.summary.root), str(demo_scene.summary.detections_path),
                                                    split="synth_val"),
                     config=preset(TRACKER_PRESET), search=["lifecycle.classes.car.dw.active=0.1:0.5"], backend="pool")
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- validation before any trial


@pytest.mark.parametrize("args, named", [
    (["--grid", "lifecycle.classes.car.dw.actve=0.3,0.4"], "lifecycle.classes.car.dw.actve"),
    (["--grid", "lifecycle.classes.car.dw.active=0.3,1.4"], "lifecycle.classes.car.dw.active=1.4"),
    (["--search", "lifecycle.overide=dw|count"], "lifecycle.overide"),
    (["--search", "lifecycle.override=dw|cont"], "lifecycle.override=cont"),
    (["--grid", "lifecycle.override=dw,count", "--set", "lifecycle.override=dw"], "lifecycle.override"),
    (["--grid", "lifecycle.override=dw", "--trials", "3"], "--trials"),
    (["--grid", "lifecycle.override=dw", "--search", "x=1:2"], "--grid"),
    (["--grid", "lifecycle.override=dw", "--metric", "amota:cat"], "cat"),
    (["--grid", "lifecycle.override=dw", "--backend", "spark"], "--backend"),
    (["--grid", "lifecycle.override=dw", "--workers", "0"], "--workers"),
])
def test_a_bad_key_or_value_is_one_error_before_any_trial(demo_scene, tmp_path, args, named):
    out = tmp_path / "out"
    r = sweep_cli(demo_scene, out, *([] if "--backend" in args else ["--backend", "pool"]), *args)
    line = one_error_line(r)  # one line: nothing was started (the first trial prints a line before it)
    assert named in line, line
    assert not out.exists() and not list(tmp_path.iterdir())


def test_keys_that_constrain_each_other(demo_scene, tmp_path):
    """A grid point is checked whole: an active threshold below its tentative partner is refused with
    both keys; a search value may need the other key's range to be valid, and is accepted then."""
    pts = ["--grid", "lifecycle.classes.car.dw.active=0.3,0.03", "--grid", "lifecycle.classes.car.dw.tentative=0.02,0.2"]
    line = one_error_line(sweep_cli(demo_scene, tmp_path / "out", "--backend", "pool", *pts))
    assert "lifecycle.classes.car.dw.active=0.03" in line and "lifecycle.classes.car.dw.tentative=0.2" in line
    params = sw.parse_search(["lifecycle.classes.car.dw.active=0.01:0.3", "lifecycle.classes.car.dw.tentative=0.001:0.01"])
    sw.check_overrides(preset(TRACKER_PRESET), [], [p.key for p in params], sw.search_candidates(params), "--search")
    with pytest.raises(ConfigError, match="--search lifecycle.classes.car.dw.active=0.01"):
        sw.check_overrides(preset(TRACKER_PRESET), [], [params[0].key], sw.search_candidates(params[:1]), "--search")


# ----------------------------------------------------------------------------- a grid on Ray and on the pool


def test_the_grid_on_ray_and_on_the_pool_gives_the_same_table(grids):
    docs = {b: load(out) for b, (out, _) in grids.items()}
    for b, d in docs.items():
        assert d["backend"]["name"] == b and d["metric"]["direction"] == "max"
        assert [t["number"] for t in d["trials"]] == [0, 1, 2, 3]
        assert {tuple(t["overrides"]) for t in d["trials"]} == set(sw.grid_points(sw.parse_grid(
            [GRID[1], GRID[3]])))
    ray, pool = docs["ray"]["trials"], docs["pool"]["trials"]
    for a, b in zip(ray, pool):
        assert a["overrides"] == b["overrides"]
        assert same_metrics(a["overall"], b["overall"])
        assert a["per_class"].keys() == b["per_class"].keys() == set(TRACKING_CLASSES)
        assert all(same_metrics(a["per_class"][c], b["per_class"][c]) for c in TRACKING_CLASSES)
    # the swept keys change the tracker: four different outcomes
    assert len({json.dumps(t["overall"], sort_keys=True) for t in ray}) == 4
    tables = {b: (out / "sweep.md").read_text().split("\n| rank |", 1)[1] for b, (out, _) in grids.items()}
    assert tables["ray"] == tables["pool"]


def test_table_order_best_and_outputs(grids):
    out, output = grids["pool"]
    doc = load(out)
    trials = doc["trials"]
    best = max(trials, key=lambda t: (t["overall"]["amota"], -t["number"]))
    assert doc["best"]["number"] == best["number"] and doc["best"]["value"] == best["overall"]["amota"]
    assert all(t["value"] == t["overall"]["amota"] for t in trials)
    md = (out / "sweep.md").read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("| rank")]
    assert [int(r.split("|")[2]) for r in rows] == [t["number"] for t in sorted(
        trials, key=lambda t: (-t["overall"]["amota"], t["number"]))]
    assert all(c in md for c in TRACKING_CLASSES)
    for key in GRID_KEYS:
        assert (out / sw.plot_name(sw.Metric("amota"), key)).read_bytes()[:8] == PNG
    assert (out / sw.MARKER).exists() and not list(out.parent.glob(f".{out.name}.tmp-*"))
    lines = nonblank_lines(output)
    progress = [ln for ln in lines if ln.startswith("trial ")]
    assert len(progress) == 4 and all("amota" in ln and " s, " in ln for ln in progress)
    assert sum(ln.startswith("|") for ln in lines) == 2 + 4  # the table printed at the end: head, rule, 4 rows
    assert all(t["frames"] == 40 and t["fps"] > 0 and t["seconds"] > 0 for t in trials)


def test_scores_match_the_plain_pipeline_and_best_yaml_reproduces_them(grids, demo_scene, tmp_path):
    """Independent of the sweep's workers, caches and transport: the best trial's config, loaded from
    best.yaml, tracked by `immmot track`'s pipeline and scored by the fast evaluation."""
    from immmot.app.pipeline import track
    from immmot.app.sources import NuScenesSource
    from immmot.eval.fast import evaluate

    out, _ = grids["ray"]
    doc = load(out)
    best = next(t for t in doc["trials"] if t["number"] == doc["best"]["number"])
    cfg = load_tracker_config(out / "best.yaml")
    assert cfg == load_tracker_config(preset(TRACKER_PRESET), [FIXED[1], *best["overrides"]])
    assert cfg != load_tracker_config(preset(TRACKER_PRESET))
    header = [ln for ln in (out / "best.yaml").read_text().splitlines() if ln.startswith("#")]
    assert any(f"number {best['number']}" in ln and "amota" in ln for ln in header)
    assert any(str(demo_scene.summary.root) in ln and "synth_val" in ln for ln in header)
    root = demo_scene.summary.root
    res = tmp_path / "results.json"
    src = NuScenesSource(root, "v1.0-synth", "synth_val", demo_scene.summary.detections_path, config_label="best.yaml")
    track(src, cfg, res, echo=lambda s: None)
    summ = evaluate(res, root, "v1.0-synth", "synth_val", tmp_path)
    plain = {f.name: getattr(summ.overall, f.name) for f in dataclasses.fields(summ.overall)}
    assert same_metrics(best["overall"], plain)
    for c in TRACKING_CLASSES:
        m = summ.per_class[c]
        want = {f.name: (None if math.isnan(getattr(m, f.name)) else getattr(m, f.name)) for f in dataclasses.fields(m)}
        assert same_metrics(best["per_class"][c], want), c


def test_an_existing_output_is_kept(grids, demo_scene, tmp_path):
    out, _ = grids["pool"]
    before = (out / "sweep.json").read_text()
    line = one_error_line(sweep_cli(demo_scene, out, "--backend", "pool", *GRID))
    assert "already exists; pass --force" in line
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    line = one_error_line(sweep_cli(demo_scene, mine, "--backend", "pool", "--force", *GRID))
    assert "was not made by `immmot sweep`" in line and (mine / "notes.txt").read_text() == "keep"
    assert (out / "sweep.json").read_text() == before


# ----------------------------------------------------------------------------- an Optuna search


def test_an_optuna_search_on_ray_minimising_ids(demo_scene, local_ray, tmp_path):
    """Three trials in ask/tell batches of two, ids minimised, over a base preset of the user's (best.yaml
    derives from it by a path relative to the output folder) and a fixed --set."""
    user = tmp_path / "presets" / "mine.yaml"
    user.parent.mkdir()
    user.write_text("derive: {from: imm_mot_nuscenes.yaml}\npreprocess: {dbse: {enabled: false}}\n")
    out = tmp_path / "runs" / "search"
    r = sweep_cli(demo_scene, out, "--backend", "ray", "--config", str(user), "--set", "output.post_nms=true",
                  "--search", "lifecycle.classes.car.dw.active=0.1:0.6", "--search",
                  "lifecycle.classes.car.count.max_age=2:20:int", "--search", "lifecycle.override=dw|count",
                  "--trials", "3", "--seed", "3", "--metric", "ids")
    assert r.exit_code == 0, r.output
    doc = load(out)
    assert doc["definition"]["kind"] == "search" and doc["definition"]["sampler"] == "tpe"
    assert doc["metric"] == {"name": "ids", "class": None, "label": "ids", "direction": "min"}
    trials = doc["trials"]
    assert [t["number"] for t in trials] == [0, 1, 2]
    for t in trials:
        p = t["params"]
        assert 0.1 <= p["lifecycle.classes.car.dw.active"] <= 0.6
        assert isinstance(p["lifecycle.classes.car.count.max_age"], int) and 2 <= p["lifecycle.classes.car.count.max_age"] <= 20
        assert p["lifecycle.override"] in ("dw", "count")
        assert t["value"] == t["overall"]["ids"]
    best = min(trials, key=lambda t: (t["overall"]["ids"], t["number"]))
    assert doc["best"]["number"] == best["number"]
    text = (out / "best.yaml").read_text()
    assert "from: ../../presets/mine.yaml" in text
    assert load_tracker_config(out / "best.yaml") == load_tracker_config(
        user, ["output.post_nms=true", *best["overrides"]])


# ----------------------------------------------------------------------------- errors and interrupts


def test_an_error_in_a_trial_names_its_overrides(demo_scene, tmp_path):
    truncated = tmp_path / "det.json"
    truncated.write_text(demo_scene.summary.detections_path.read_text()[:5000])
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["sweep", "--dataroot", str(demo_scene.summary.root), "--detections", str(truncated),
                                 "--split", "synth_val", "--out", str(out), "--backend", "pool", "--workers", "1",
                                 "--grid", "lifecycle.override=dw,count"])
    assert r.exit_code == 2, r.output
    errors = [ln for ln in nonblank_lines(r.output) if ln.startswith("error: ")]
    assert len(errors) == 1 and errors[0].startswith("error: trial 0 (lifecycle.override=dw): ")
    assert str(truncated) in errors[0]
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["det.json"]


def test_ctrl_c_stops_the_pool_and_writes_nothing(demo_scene, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-c", "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
           "from immmot.app.cli import app; app()", "sweep", *data_args(demo_scene), "--out", str(out),
           "--backend", "pool", "--workers", "2", "--grid", "lifecycle.classes.car.dw.active=" +
           ",".join(f"0.{k}" for k in range(10, 40))]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                         env={**os.environ, "CI": "1"})
    lines = []
    for line in p.stdout:  # validated, the pool started and its first trials submitted
        lines.append(line)
        if line.startswith("sweep: "):
            break
    time.sleep(1.0)  # the workers busy with their first trials
    p.send_signal(signal.SIGINT)
    rest, _ = p.communicate(timeout=60)
    assert p.returncode == 130, "".join(lines) + rest
    assert rest.strip().splitlines()[-1] == "interrupted"
    assert not out.exists() and not list(tmp_path.iterdir())
    time.sleep(0.5)
    alive = []
    for proc in Path("/proc").iterdir():  # no pool worker left behind (they carry the parent's command line)
        try:
            if str(out) in (proc / "cmdline").read_bytes().decode(errors="replace"):
                alive.append(proc.name)
        except OSError:
            pass
    assert not alive

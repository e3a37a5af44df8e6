"""``immmot bench accuracy``: the paper's ablations re-run on a synthetic world fixed by seed.

Parts (``--only``), each scored with the nuScenes devkit's tracking metrics on the world's val
split, computed by :mod:`immmot.eval.fast` (tested equal to the devkit's ``TrackingEval``;
``--devkit`` runs the devkit itself):

* ``table3``: the 8 combinations of DBSE / IMM / DW of the paper's table 3
  (``configs/ablation/1_baseline.yaml`` ... ``8_full.yaml``): AMOTA, AMOTP, MOTA, MT, ML,
  TP, FP, FN, IDS.
* ``models`` (the paper's figure 6): per class, the IMM (row 8) against every class tracked
  with one model, CV, CA, CTRV or CTRA (``motion.force_model``), AMOTA per class.
* ``lifecycle`` (the paper's table 8): the paper's per-class mix (row 8) against every class
  on the Damping Window, on max-age (count) and on max-age + confidence decay
  (``lifecycle.override``).
* ``dbse``: FP/(TP+FN) and FN/(TP+FN) per class without and with DBSE (rows 5 and 8, and
  rows 1 and 2), the paper's DBSE analysis.
* ``motion``: one-step prediction error and NIS of each model and of the IMM on the world's
  ground-truth trajectories, by motion regime (:mod:`immmot.bench.motion_accuracy`), when
  that module is present.

With ``train_scenes`` > 0 (``--train-scenes``, default 20) a training world of that many other
scenes (seed ``--train-seed``, default the benchmark seed + 1000; never the evaluated scenes) is
made, ``immmot fit`` estimates the full method's noise on it (R per class, Q of all four models
of every class, the IMM's stay and initial probabilities), and every run is repeated with that
noise laid over its configuration (``<run>+fit``): table 3, figure 6 and table 8 on the
validation world with the paper's noise and with the fitted one, the fit's estimates beside the
preset's, and whether the IMM is ahead of every single model in each case.

Runs that resolve to the same tracker config are tracked and scored once. Runs go to
``--workers`` processes (with ``--devkit`` its evaluation dominates: docs/bench/eval_fast.md
measures one run of the 20-scene world both ways). Output in ``--out``: ``accuracy.json``,
``accuracy.md`` and PNG plots; the folder is written under a temporary name and renamed at
the end, and an existing one is only replaced with ``--force`` if this command made it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

from immmot.classes import TRACKING_CLASSES
from immmot.errors import InputError
from immmot.io.atomic import AtomicFolder

REPO = Path(__file__).resolve().parents[2]
ABLATION_DIR = REPO / "configs" / "ablation"
FULL = ABLATION_DIR / "8_full.yaml"
PARTS = ("table3", "models", "lifecycle", "dbse", "motion")
MARKER = ".immmot-bench-accuracy"
METRICS = ("amota", "amotp", "mota", "mt", "ml", "tp", "fp", "fn", "ids")
SINGLE_MODELS = ("CV", "CA", "CTRV", "CTRA")  # figure 6: every class on one of these
LIFECYCLES = ("dw", "count", "confidence")  # table 8: every class on one of these


@dataclasses.dataclass(frozen=True)
class Run:
    """One tracker configuration to track and score: a config file plus ``--set`` overrides."""

    name: str
    config: Path
    overrides: tuple[str, ...] = ()


def planned_runs(parts: list[str]) -> list[Run]:
    """The runs the parts need, in table order (names are unique)."""
    runs: list[Run] = []
    if {"table3", "dbse", "models", "lifecycle"} & set(parts):
        rows = sorted(ABLATION_DIR.glob("*.yaml"))
        if "table3" not in parts and "dbse" not in parts:
            rows = [FULL]
        runs += [Run(p.stem, p) for p in rows]
    if "models" in parts:
        runs += [Run(f"single_{m}", FULL, (f"motion.force_model={m}",)) for m in SINGLE_MODELS]
    if "lifecycle" in parts:
        runs += [Run(f"lifecycle_{k}", FULL, (f"lifecycle.override={k}",)) for k in LIFECYCLES]
    return runs


def _track_and_score(run: Run, root: str, version: str, split: str, out_dir: str, devkit: bool = False) -> dict:
    """Worker: track the world's split with ``run`` and score it (the fast evaluation, or the devkit):
    :func:`immmot.app.sweep.track_and_score`, the function the sweep's trials run too."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from immmot.app.sweep import track_and_score

    s = track_and_score(root, version, split, Path(root) / "detections.json", run.config, run.overrides,
                        Path(out_dir) / "runs" / run.name, devkit=devkit,
                        meta={"use_lidar": True, "config": str(run.config), "overrides": list(run.overrides)})

    def row(m: dict) -> dict:
        return {k: m[k] for k in METRICS}

    # results.json is removed (tens of MB per run); metrics_summary.json (and the devkit's metrics_details.json) stay
    return {"name": run.name, "config": str(run.config.relative_to(REPO)) if run.config.is_relative_to(REPO)
            else str(run.config), "overrides": list(run.overrides), "fps": s.fps,
            "eval_seconds": s.eval_seconds, "overall": row(s.overall),
            "per_class": {c: row(m) for c, m in s.per_class.items()}}


FIT_SUFFIX = "+fit"
"""Runs with the noise fitted on the training world laid over them are named ``<run>+fit``."""
TRAIN_SEED_OFFSET = 1000
"""The training world's default seed is the benchmark world's plus this: other scenes, never the evaluated ones."""


def run_accuracy(out: Path, *, scenes: int = 20, seed: int = 11, workers: int = 1, quick: bool = False,
                 only: list[str] | None = None, force: bool = False, world: Path | None = None,
                 train_scenes: int = 20, train_seed: int | None = None,
                 devkit: bool = False, echo: Callable[[str], None] = print) -> dict:
    """Run the parts, write ``accuracy.json`` / ``accuracy.md`` / plots into ``out``; returns the JSON."""
    parts = list(only or PARTS)
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise InputError(f"--only: unknown part(s) {', '.join(unknown)}; parts: {', '.join(PARTS)}")
    if quick:
        scenes = 1
    if scenes < 1:
        raise InputError(f"--scenes must be >= 1, got {scenes}")
    out = Path(out)
    t_start = time.perf_counter()
    with AtomicFolder(out, overwrite=force, marker=MARKER, what="benchmark outputs", maker="`immmot bench accuracy`",
                      marker_text="made by immmot bench accuracy; replaced by the next run with --force\n") as folder:
        tmp = folder.tmp
        if train_scenes < 0:
            raise InputError(f"--train-scenes must be >= 0, got {train_scenes}")
        train = None
        if train_scenes and not quick:
            train = (train_scenes, seed + TRAIN_SEED_OFFSET if train_seed is None else train_seed)
            if train[1] == seed:
                raise InputError(f"--train-seed {train[1]} is the benchmark world's own seed: the fit would see "
                                 "the scenes it is evaluated on")
        doc = _run(tmp, parts, scenes, seed, workers, quick, echo, devkit, train)
        doc["seconds"] = time.perf_counter() - t_start
        (tmp / "accuracy.json").write_text(json.dumps(doc, indent=1))
        (tmp / "accuracy.md").write_text(render_markdown(doc))
        _plots(doc, tmp)
        folder.commit()
    echo(render_markdown(doc))
    echo(f"wrote {out}/accuracy.json, accuracy.md and plots in {doc['seconds']:.0f} s")
    return doc


def _fit_on_training_world(tmp: Path, train: tuple[int, int], workers: int, echo: Callable[[str], None]) -> dict:
    """A training world (other seed, every scene in the training split), the fit of the full method's noise on
    it (:func:`immmot.fit.preset.fit`, all four models of every class), its preset written as ``fitted.yaml``."""
    from immmot.config.tree import load_tracker_config
    from immmot.data.nuscenes.reader import iter_frames
    from immmot.data.nuscenes.results import load_detections
    from immmot.fit.preset import fit, provenance, render_preset
    from immmot.synth.pipeline import TRAIN_SPLIT, generate, load_synth_config

    n, train_seed = train
    wcfg = load_synth_config(REPO / "configs" / "synth_demo.yaml",
                             [f"world.n_scenes={n}", f"world.seed={train_seed}", f"train_scenes={n}", "points=false"])
    root = tmp / "train_world"
    t0 = time.perf_counter()
    g = generate(wcfg, root, overwrite=True, workers=workers)
    echo(f"training world: {n} scenes (seed {train_seed}), {g.n_samples} samples in {time.perf_counter() - t0:.0f} s")
    t0 = time.perf_counter()
    dets, _ = load_detections(g.detections_path)
    result = fit(iter_frames(root, wcfg.version, TRAIN_SPLIT, dets), load_tracker_config(FULL), all_models=True,
                 echo=lambda line: echo("  fit: " + line))
    seconds = time.perf_counter() - t0
    (tmp / "fitted.yaml").write_text(render_preset(
        result, "ablation/8_full.yaml",
        provenance(f"synthetic world of `immmot synth --scenes {n} --seed {train_seed} --set train_scenes={n}`",
                   wcfg.version, TRAIN_SPLIT, "configs/ablation/8_full.yaml")))
    shutil.rmtree(root)
    classes = {c: {"matches": f.measurement.matches, "tracks": f.tracks, "steps": f.steps,
                   "r_kept": f.measurement.kept, "models": {m: mf.psds for m, mf in f.models.items()},
                   "p_stay": None if f.transitions is None else f.transitions.p_stay,
                   "initial": None if f.transitions is None else list(f.transitions.imm.initial),
                   "measurement": {k: getattr(f.measurement.noise, k) for k in
                                   ("std_xy", "std_z", "std_w", "std_l", "std_h", "std_vxy", "std_theta")}}
               for c, f in result.classes.items()}
    return {"train_world": {"scenes": n, "seed": train_seed, "samples": g.n_samples, "split": TRAIN_SPLIT},
            "seconds": seconds, "preset": "fitted.yaml", "overrides": result.overrides(), "classes": classes}


def _run(tmp: Path, parts: list[str], scenes: int, seed: int, workers: int, quick: bool,
         echo: Callable[[str], None], devkit: bool = False, train: tuple[int, int] | None = None) -> dict:
    from immmot.synth.pipeline import VAL_SPLIT, generate, load_synth_config

    over = [f"world.n_scenes={scenes}", f"world.seed={seed}", "points=false"]
    if quick:  # one 10 s scene (20 samples): every part runs, in a few minutes on 2 cores
        over.append("world.scene_duration_s=10")
    wcfg = load_synth_config(REPO / "configs" / "synth_demo.yaml", over)
    root = tmp / "world"
    t0 = time.perf_counter()
    g = generate(wcfg, root, overwrite=True, workers=workers)
    echo(f"world: {scenes} scenes (seed {seed}), {g.n_samples} samples in {time.perf_counter() - t0:.0f} s")
    doc: dict = {"world": {"scenes": scenes, "seed": seed, "samples": g.n_samples, "split": VAL_SPLIT,
                           "annotations": g.n_annotations, "detections": g.n_detections},
                 "machine": {"cpus": os.cpu_count(), "load_start": os.getloadavg()[0], "workers": workers},
                 "parts": parts, "runs": {}, "evaluation": "nuScenes devkit" if devkit else "immmot.eval.fast"}
    runs = planned_runs(parts)
    if runs and train is not None:
        doc["fit"] = _fit_on_training_world(tmp, train, workers, echo)
        runs += [Run(r.name + FIT_SUFFIX, r.config, r.overrides + tuple(doc["fit"]["overrides"])) for r in runs]
    if runs:
        echo(f"tracking and scoring {len(runs)} configurations with {workers} worker(s) "
             f"({'the devkit' if devkit else 'the fast evaluation'}) ...")
        with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
            futs = {pool.submit(_track_and_score, r, str(root), wcfg.version, VAL_SPLIT, str(tmp), devkit): r
                    for r in runs}
            for f in futs:
                r = f.result()
                doc["runs"][r["name"]] = r
                echo(f"  {r['name']}: AMOTA {r['overall']['amota']:.3f} ({r['eval_seconds']:.0f} s of evaluation)")
    if "motion" in parts:
        doc["motion"] = _motion_part(scenes, seed, quick, echo)
    shutil.rmtree(root)  # the world is reproducible from (scenes, seed); hundreds of MB
    doc["machine"]["load_end"] = os.getloadavg()[0]
    return doc


def _motion_part(scenes: int, seed: int, quick: bool, echo: Callable[[str], None]) -> dict:
    """One-step accuracy on the synthetic world's trajectories (2 Hz key frames, the world's
    regime labels) and, when the shipped Argoverse 2 log is present, on its real trajectories
    (10 Hz, and thinned to the tracker's 2 Hz; regimes derived from the motion)."""
    from immmot.bench import motion_accuracy as ma
    from immmot.paths import shared_data_dir

    echo("motion-model accuracy on the ground-truth trajectories ...")
    out = {"synthetic": ma.motion_accuracy(ma.synthetic_trajectories(seed=seed, n_scenes=max(scenes, 2)))}
    try:
        logs = sorted(p for p in (shared_data_dir() / "av2").iterdir() if (p / "annotations.feather").is_file())
    except (OSError, InputError):
        logs = []
    if logs and not quick:
        out["av2_10hz"] = ma.motion_accuracy(ma.av2_trajectories(logs[0]))
        out["av2_2hz"] = ma.motion_accuracy(ma.av2_trajectories(logs[0], every=5))
    return out


_MOTION_TITLES = {"synthetic": "synthetic world (2 Hz key frames, the world's regime labels)",
                  "av2_10hz": "Argoverse 2 log (real, 10 Hz, regimes derived from the motion)",
                  "av2_2hz": "Argoverse 2 log (real, thinned to 2 Hz)"}


# ----------------------------------------------------------------------------- tables


def _fmt(v: float, k: str) -> str:
    if v != v:  # NaN
        return "-"
    return f"{v:.3f}" if k in ("amota", "amotp", "mota") else f"{v:.0f}"


def _cells(o: dict) -> str:
    """The METRICS of one run's ``overall`` as markdown cells."""
    return " | ".join(_fmt(o[k], k) for k in METRICS)


def _has(doc: dict, *names: str) -> bool:
    return all(n in doc["runs"] for n in names)


def _fit_table(fit: dict) -> list[str]:
    """The fit's estimates per class beside the base preset's (configs/ablation/8_full.yaml)."""
    from immmot.config.tree import load_tracker_config

    base = load_tracker_config(FULL).motion.classes
    lines = ["## The fitted noise beside the base preset's (fitted / base)", "",
             "| class | matches | tracks | std_xy m | std_theta rad | std_vxy m/s | q_acc CV | q_jerk CA | "
             "q_omega CTRV | q_omega CTRA | p_stay (base: its smallest) |", "|" + "---|" * 11]
    for c, f in fit["classes"].items():
        m, b = f["measurement"], base[c]
        mods = f["models"]

        def q(model: str, key: str) -> str:
            got = mods.get(model, {}).get(key)
            return "-" if got is None else f"{got:.3g} / {getattr(b.model_noise(model)[0], key):.3g}"

        stay = min(b.imm.markov[i][i] for i in range(len(b.imm.models)))
        p = "-" if f["p_stay"] is None else f"{f['p_stay']:.3f} / {stay:.3f}"
        lines.append(f"| {c} | {f['matches']} | {f['tracks']} | {m['std_xy']:.3g} / {b.measurement.std_xy:.3g} | "
                     f"{m['std_theta']:.3g} / {b.measurement.std_theta:.3g} | {m['std_vxy']:.3g} / "
                     f"{b.measurement.std_vxy:.3g} | {q('CV', 'q_acc')} | {q('CA', 'q_jerk')} | "
                     f"{q('CTRV', 'q_omega')} | {q('CTRA', 'q_omega')} | {p} |")
    return lines + [""]


def _reading(runs: dict, sfx: str) -> list[str]:
    """Whether the full method (row 8) is ahead of every single-model configuration, overall and per class."""
    names = [f"single_{m}{sfx}" for m in SINGLE_MODELS]
    full = f"8_full{sfx}"
    if not all(n in runs for n in [full, *names]):
        return []
    best = max(names, key=lambda n: runs[n]["overall"]["amota"])
    ahead = runs[full]["overall"]["amota"] > runs[best]["overall"]["amota"]
    lost = [c for c in TRACKING_CLASSES if c in runs[full]["per_class"]
            and runs[full]["per_class"][c]["amota"] < max(runs[n]["per_class"].get(c, {}).get("amota", float("nan"))
                                                          for n in names)]
    return [f"IMM (row 8) overall AMOTA {runs[full]['overall']['amota']:.3f}, best single-model configuration "
            f"{best.removeprefix('single_').removesuffix(sfx)} {runs[best]['overall']['amota']:.3f}: the IMM is "
            f"{'ahead' if ahead else 'not ahead'} overall; classes where some single model is ahead of it: "
            f"{', '.join(lost) if lost else 'none'}.", ""]


def render_markdown(doc: dict) -> str:
    """All tables of the results, as markdown."""
    w = doc["world"]
    lines = [f"# immmot bench accuracy: {w['scenes']} synthetic scenes (seed {w['seed']}), split {w['split']}, "
             f"{w['samples']} samples", ""]
    runs = doc["runs"]
    fit = doc.get("fit")
    m = doc.get("machine", {})
    if "seconds" in doc:
        train = f" --train-scenes {fit['train_world']['scenes']} --train-seed {fit['train_world']['seed']}" if fit else \
            " --train-scenes 0"
        lines += [f"`immmot bench accuracy --scenes {w['scenes']} --seed {w['seed']}{train} --workers "
                  f"{m.get('workers', '?')}`: {len(runs)} runs in {doc['seconds']:.0f} s on {m.get('cpus', '?')} cpus "
                  f"(load average {m.get('load_start', float('nan')):.1f} at the start, "
                  f"{m.get('load_end', float('nan')):.1f} at the end), scored with {doc.get('evaluation', '?')}.", ""]
    variants = [("", "")] + ([(FIT_SUFFIX, " with the noise fitted on the training world")] if fit else [])
    if fit:
        tw = fit["train_world"]
        lines += [f"Fitted rows (`{FIT_SUFFIX}`): each configuration with the noise `immmot fit` estimated on a "
                  f"training world of {tw['scenes']} other scenes (seed {tw['seed']}, {tw['samples']} samples, "
                  f"split {tw['split']}; the evaluated scenes are never seen), laid over it: R per class, Q per "
                  f"model, the IMM's stay and initial probabilities (`fitted.yaml`; fit {fit['seconds']:.0f} s).", ""]
    head = [k.upper() for k in METRICS]
    for sfx, title in variants:
        rows3 = [n for n in sorted(runs) if n[:1].isdigit() and n.endswith(sfx) and (sfx or FIT_SUFFIX not in n)]
        if "table3" in doc["parts"] and rows3:
            lines += [f"## Table 3: DBSE / IMM / DW{title}", "", "| row | config | " + " | ".join(head) + " |",
                      "|" + "---|" * (len(head) + 2)]
            for n in rows3:
                lines.append(f"| {n.split('_')[0]} | {n} | {_cells(runs[n]['overall'])} |")
            lines.append("")
    for sfx, title in variants:
        if "models" in doc["parts"] and _has(doc, "8_full" + sfx):
            names = ["8_full" + sfx] + [f"single_{m}{sfx}" for m in SINGLE_MODELS if f"single_{m}{sfx}" in runs]
            lines += [f"## Figure 6: AMOTA per class, IMM against one model for every class{title}", "",
                      "| class | " + " | ".join("IMM (row 8)" if n.startswith("8_full") else
                                               n.split("_")[1].removesuffix(sfx) for n in names) + " |",
                      "|" + "---|" * (len(names) + 1)]
            for c in TRACKING_CLASSES:
                vals = [runs[n]["per_class"].get(c, {}).get("amota", float("nan")) for n in names]
                lines.append(f"| {c} | " + " | ".join(_fmt(v, "amota") for v in vals) + " |")
            vals = [runs[n]["overall"]["amota"] for n in names]
            lines += ["| **all** | " + " | ".join(_fmt(v, "amota") for v in vals) + " |", ""]
            lines += _reading(runs, sfx)
    for sfx, title in variants:
        if "lifecycle" in doc["parts"] and _has(doc, "8_full" + sfx):
            names = ["8_full" + sfx] + [f"lifecycle_{k}{sfx}" for k in LIFECYCLES if f"lifecycle_{k}{sfx}" in runs]
            label = {"8_full": "paper's per-class mix (row 8)", "lifecycle_dw": "DW for every class",
                     "lifecycle_count": "max-age (count) for every class",
                     "lifecycle_confidence": "max-age + confidence for every class"}
            lines += [f"## Table 8: lifecycles (IMM and DBSE on){title}", "",
                      "| lifecycle | " + " | ".join(head) + " |", "|" + "---|" * (len(head) + 1)]
            for n in names:
                lines.append(f"| {label[n.removesuffix(sfx)]} | {_cells(runs[n]['overall'])} |")
            lines.append("")
    if fit:
        lines += _fit_table(fit)
    if "dbse" in doc["parts"]:
        pairs = [(a, b) for a, b in (("5_imm_dw", "8_full"), ("1_baseline", "2_dbse")) if _has(doc, a, b)]
        for a, b in pairs:
            lines += [f"## DBSE analysis: {a} (without) vs {b} (with)", "",
                      "| class | FP/(TP+FN) without | with | FN/(TP+FN) without | with |", "|---|---|---|---|---|"]
            for c in TRACKING_CLASSES + ("all",):
                r = [runs[n]["overall"] if c == "all" else runs[n]["per_class"].get(c) for n in (a, b)]
                if any(x is None for x in r):
                    continue
                gt = [x["tp"] + x["fn"] for x in r]
                fp = [x["fp"] / g if g else float("nan") for x, g in zip(r, gt)]
                fn = [x["fn"] / g if g else float("nan") for x, g in zip(r, gt)]
                lines.append(f"| {c} | {fp[0]:.3f} | {fp[1]:.3f} | {fn[0]:.3f} | {fn[1]:.3f} |")
            lines.append("")
    motion = doc.get("motion")
    if motion:
        from immmot.bench import motion_accuracy as ma

        lines += ["## Motion models: one-step prediction on ground-truth trajectories", ""]
        for key, res in motion.items():
            lines += [ma.render_markdown(res, title=_MOTION_TITLES.get(key, key)), ""]
    return "\n".join(lines)


def _plots(doc: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    runs = doc["runs"]
    rows3 = [n for n in sorted(runs) if n[:1].isdigit() and FIT_SUFFIX not in n]
    if rows3:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        fitted = all(n + FIT_SUFFIX in runs for n in rows3)
        wd = 0.4 if fitted else 0.8
        ax.bar(np.arange(len(rows3)) - (wd / 2 if fitted else 0), [runs[n]["overall"]["amota"] for n in rows3], wd,
               color="#4c72b0", label="preset noise")
        if fitted:
            ax.bar(np.arange(len(rows3)) + wd / 2, [runs[n + FIT_SUFFIX]["overall"]["amota"] for n in rows3], wd,
                   color="#dd8452", label="fitted noise")
            ax.legend(fontsize=8)
        ax.set_xticks(range(len(rows3)), rows3, rotation=30, ha="right")
        ax.set_ylabel("AMOTA")
        ax.set_title("Table 3: DBSE / IMM / DW")
        fig.tight_layout()
        fig.savefig(out / "table3_amota.png", dpi=120)
        plt.close(fig)
    names = ["8_full"] + [f"single_{m}" for m in SINGLE_MODELS]
    if all(n in runs for n in names):
        fig, ax = plt.subplots(figsize=(9, 3.8))
        x = np.arange(len(TRACKING_CLASSES))
        wd = 0.8 / len(names)
        for k, n in enumerate(names):
            ax.bar(x + (k - 2) * wd, [runs[n]["per_class"].get(c, {}).get("amota", np.nan) for c in TRACKING_CLASSES],
                   wd, label="IMM" if n == "8_full" else n.split("_")[1])
        ax.set_xticks(x, TRACKING_CLASSES)
        ax.set_ylabel("AMOTA")
        ax.set_title("Figure 6: IMM vs one model per class")
        ax.legend(ncol=5, fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "models_amota.png", dpi=120)
        plt.close(fig)
    motion = doc.get("motion")
    if motion:
        from immmot.bench import motion_accuracy as ma

        for key, res in motion.items():
            ma.plot_position_rmse(res, out / f"motion_rmse_{key}.png", title=_MOTION_TITLES.get(key, key))


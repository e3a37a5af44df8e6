"""`immmot sweep` on a local Ray: a 20-trial Optuna search on the demo world, timed end to end.

    python benchmarks/bench_sweep.py [--trials 20] [--workers N] [--out docs/bench/sweep.md]

Synthesises the demo world (``immmot synth``, the default config, its first two scenes as the
training split), runs ``immmot sweep`` in a fresh process (a local Ray started and stopped by the
command: TPE, seed 0, AMOTA on synth_train, over the car's DW activation threshold and its
association threshold), and writes the wall time, trials per minute, the machine's cores and load,
the best trial, and the best trial against the preset on the held-out scene (synth_val), as markdown.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SEARCH = ["lifecycle.classes.car.dw.active=0.1:0.7", "association.stage1.car.threshold=0.8:1.9"]


def verdict(compared: dict, n_trials: int) -> str:
    """One sentence on the searched split: did the search's best beat the preset's own values?"""
    p, b = (compared[(n, "synth_train")].overall["amota"] for n in ("preset", "best.yaml"))
    if b > p:
        return f"On synth_train the search's best beats the preset by {b - p:.4f} AMOTA."
    return (f"On synth_train the search's best ({b:.4f}) stays below the preset's own values ({p:.4f}): "
            f"{n_trials} trials did not find a point as good (the search starts from random points, not from the "
            "base preset's values).")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "sweep.md")
    a = ap.parse_args()
    os.environ.setdefault("CI", "1")
    from immmot.app.sweep import track_and_score
    from immmot.config.presets import TRACKER_PRESET, preset

    cli = [sys.executable, "-c", "from immmot.app.cli import app; app()"]
    with tempfile.TemporaryDirectory(prefix="immmot-bench-sweep-") as tmp_s:
        tmp = Path(tmp_s)
        world = tmp / "world"
        subprocess.run([*cli, "synth", str(world), "--set", "train_scenes=2"], check=True, stdout=subprocess.DEVNULL)
        search = [x for s in SEARCH for x in ("--search", s)]
        cmd = ["sweep", "--dataroot", str(world), "--detections", str(world / "detections.json"),
               "--out", str(tmp / "sweep"), "--backend", "ray", "--workers", str(a.workers), *search,
               "--trials", str(a.trials), "--seed", "0"]
        load_start = os.getloadavg()[0]
        t0 = time.perf_counter()
        subprocess.run([*cli, *cmd], check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        load_end = os.getloadavg()[0]
        doc = json.loads((tmp / "sweep" / "sweep.json").read_text())
        table = (tmp / "sweep" / "sweep.md").read_text().split("\n| rank |", 1)[1]
        best = next(t for t in doc["trials"] if t["number"] == doc["best"]["number"])
        compared = {(name, split): track_and_score(world, "v1.0-synth", split, world / "detections.json", config)
                    for split in ("synth_train", "synth_val")
                    for name, config in (("preset", preset(TRACKER_PRESET)), ("best.yaml", tmp / "sweep" / "best.yaml"))}
    trial_s = [t["seconds"] for t in doc["trials"]]
    amotas = [t["overall"]["amota"] for t in doc["trials"] if t.get("overall")]
    frames = best["frames"]
    shown = " ".join(f"`{o}`" for o in best["overrides"])
    head, *body = table.split("\n")
    rows = ["| rank |" + head, *body[:6]]  # the header, its rule and the five best trials
    shown_cmd = " ".join(str(c).replace(str(world), "<world>").replace(str(tmp / "sweep"), "<out>") for c in cmd)
    lines = [
        "# Parameter sweep on a local Ray", "",
        f"`python benchmarks/bench_sweep.py --trials {a.trials} --workers {a.workers}`: the demo world "
        "(`immmot synth`, default config: 3 scenes of 20 s; `--set train_scenes=2`: scenes 1-2 are synth_train, "
        f"{frames} key frames, scene 3 is synth_val), then in a fresh process:", "",
        "```", f"immmot {shown_cmd}", "```", "",
        f"Optuna TPE (seed 0), {a.trials} trials in ask/tell batches of {a.workers}, AMOTA on synth_train, each trial "
        "tracked and scored by the fast evaluation in a Ray worker (a local Ray instance started and shut down by "
        "the command).", "",
        "| trials | workers | wall s (command, Ray start included) | trials/minute | trial s (median, min-max) |",
        "|---|---|---|---|---|",
        f"| {len(doc['trials'])} | {doc['backend']['workers']} | {wall:.1f} | {60 * len(doc['trials']) / wall:.1f} | "
        f"{sorted(trial_s)[len(trial_s) // 2]:.1f} ({min(trial_s):.1f}-{max(trial_s):.1f}) |", "",
        f"Machine: {os.cpu_count()} cores, load average {load_start:.2f} before the sweep and {load_end:.2f} after "
        "(a shared machine: other work runs beside it).", "",
        f"Best: trial {best['number']}, {shown}: AMOTA {best['overall']['amota']:.4f} on synth_train (the "
        f"{len(amotas)} trials: {min(amotas):.4f} to {max(amotas):.4f}; only the car's keys are swept, so only its "
        "column moves). The five best trials:", "", *rows, "",
        "The preset against the sweep's `best.yaml`, tracked and scored the same way, on the split searched and on "
        "the held-out scene (synth_val, not seen by the search):", "",
        "| config | split | AMOTA | car AMOTA | AMOTP | MOTA | IDS | FP | FN |", "|---|---|---|---|---|---|---|---|---|",
        *(f"| {n} | {sp} | {s.overall['amota']:.4f} | {s.per_class['car']['amota']:.4f} | {s.overall['amotp']:.4f} | "
          f"{s.overall['mota']:.4f} | {s.overall['ids']:.0f} | {s.overall['fp']:.0f} | {s.overall['fn']:.0f} |"
          for (n, sp), s in compared.items()),
        "", verdict(compared, len(doc["trials"])),
        "Two training scenes are a small sample: a gain there need not carry to other scenes.", ""]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

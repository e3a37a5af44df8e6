"""The official IMM-MOT filter noise (configs/imm_mot_official_noise.yaml) against the default preset.

    python benchmarks/bench_official_noise.py [--world DIR] [--scenes 20] [--seed 11] [--workers 1]
                                              [--out docs/bench/official_noise.md]

Synthesises the benchmark world (``immmot synth DIR --scenes 20 --seed 11``; reused when ``--world DIR``
holds it already), tracks its val split with each preset (``immmot track --config PRESET --out R.json``)
and scores each with the fast evaluation (``immmot eval R.json --fast``), then writes overall AMOTA, AMOTP,
MOTA, IDS and the per-class AMOTA of both as markdown tables (deterministic: no timings). The two presets
differ only in the motion models' Q, R and P0 (each model its own: the official per-model values translated
to this state), so the difference is what the official noise does to this tracker.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PRESETS = (("default (imm_mot_nuscenes.yaml)", "imm_mot_nuscenes.yaml"),
           ("official noise (imm_mot_official_noise.yaml)", "imm_mot_official_noise.yaml"))
OVERALL = (("AMOTA", "amota", "{:.3f}"), ("AMOTP", "amotp", "{:.3f}"), ("MOTA", "mota", "{:.3f}"),
           ("IDS", "ids", "{:.0f}"))


def run(cmd: list[str]) -> None:
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", type=Path, help="a synthetic world (generated there when missing)")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--workers", type=int, default=1, help="immmot track --workers")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "official_noise.md")
    a = ap.parse_args()
    cli = [sys.executable, "-m", "immmot.app.cli"]
    with tempfile.TemporaryDirectory(prefix="immmot-bench-official-noise-") as tmp_s:
        tmp = Path(tmp_s)
        world = a.world or tmp / "world"
        if not (world / "detections.json").is_file():
            run([*cli, "synth", str(world), "--scenes", str(a.scenes), "--seed", str(a.seed)])
        rows = []
        for name, cfg in PRESETS:
            res = tmp / f"{Path(cfg).stem}.json"
            run([*cli, "track", "--dataroot", str(world), "--detections", str(world / "detections.json"),
                 "--config", str(ROOT / "configs" / cfg), "--out", str(res), "--workers", str(a.workers)])
            run([*cli, "eval", str(res), "--dataroot", str(world), "--fast", "--out", str(tmp / res.stem)])
            m = json.loads((tmp / res.stem / "metrics_summary.json").read_text())
            rows.append((name, m, len(json.loads(res.read_text())["results"])))
    classes = sorted(rows[0][1]["label_metrics"]["amota"])
    lines = ["# The official IMM-MOT filter noise against the default preset", "",
             f"`python benchmarks/bench_official_noise.py --scenes {a.scenes} --seed {a.seed}`: the synthetic world of "
             f"`immmot synth --scenes {a.scenes} --seed {a.seed}`, its val split ({rows[0][2]} key frames) tracked "
             "with each preset (`immmot track --config PRESET`) and scored by `immmot eval --fast` (the devkit's "
             "metrics). The presets differ only in the motion models' Q, R and P0: "
             "configs/imm_mot_official_noise.yaml gives each model the official code's values, translated to this "
             "state (see its comments); everything else is the nuScenes preset.", "",
             "| preset | " + " | ".join(h for h, _, _ in OVERALL) + " |", "|---|" + "---|" * len(OVERALL)]
    for name, m, _ in rows:
        lines.append(f"| {name} | " + " | ".join(f.format(m[k]) for _, k, f in OVERALL) + " |")
    lines += ["", "AMOTA per class:", "", "| preset | " + " | ".join(classes) + " |", "|---|" + "---|" * len(classes)]
    for name, m, _ in rows:
        lines.append(f"| {name} | " + " | ".join(f"{m['label_metrics']['amota'][c]:.3f}" for c in classes) + " |")
    lines += [""]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

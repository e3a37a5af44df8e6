"""Scene-parallel tracking (``immmot track --workers N``) against one process, on one world.

    python benchmarks/bench_workers.py [--scenes 20] [--seed 11] [--workers 1,2] [--repeats 3]
                                       [--record-scenes 4] [--out docs/bench/workers.md]

Synthesises the world (``immmot synth``), then runs ``immmot track`` on its val split once per
worker count and repeat, alternating the counts (so that a change of machine load falls on all
of them), and checks that every run's results are byte-identical to the first. Then the same
with one recording per scene (``--rrd-per-scene``, no points) on a world of ``--record-scenes``
scenes (same seed). Wall time of the whole command
(start-up, reading, kernel loading, tracking, writing) is what a user waits for; the tracking
loop's own time is the speed line ``immmot track`` prints. Writes a markdown page.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _track(cli: list[str], world: Path, out: Path, workers: int, *extra: str) -> tuple[float, str]:
    t0 = time.perf_counter()
    r = subprocess.run([*cli, "track", "--dataroot", str(world), "--detections", str(world / "detections.json"),
                        "--out", str(out), "--workers", str(workers), "--force", *extra],
                       check=True, capture_output=True, text=True)
    return time.perf_counter() - t0, r.stdout


def _series(cli: list[str], world: Path, tmp: Path, counts: list[int], repeats: int, *extra: str,
            rec: bool = False) -> tuple[dict[int, list[float]], dict[int, str], bool]:
    times: dict[int, list[float]] = {w: [] for w in counts}
    lines: dict[int, str] = {}
    digest = None
    same = True
    for _ in range(repeats):
        for w in counts:
            out = tmp / f"results-{w}.json"
            more = ["--rrd", str(tmp / f"rec-{w}"), "--rrd-per-scene", "--no-points"] if rec else []
            dt, text = _track(cli, world, out, w, *extra, *more)
            times[w].append(dt)
            lines[w] = next((ln for ln in text.splitlines() if ln.startswith("tracked ")), "")
            h = hashlib.sha256(out.read_bytes()).hexdigest()
            same &= digest is None or h == digest
            digest = digest or h
    return times, lines, same


def _table(title: str, times: dict[int, list[float]], lines: dict[int, str], same: bool) -> list[str]:
    base = statistics.median(times[min(times)])
    rows = [f"### {title}", "",
            "| workers | wall s (median) | runs | vs 1 worker | frames/s overall (its speed line) |",
            "|---|---|---|---|---|"]
    for w, ts in times.items():
        m = statistics.median(ts)
        fps = re.search(r"(\d+) frames/s overall", lines[w])
        rows.append(f"| {w} | {m:.2f} | {', '.join(f'{t:.2f}' for t in ts)} | {base / m:.2f}x | "
                    f"{fps.group(1) if fps else '-'} |")
    rows += ["", f"Results byte-identical across every run: **{'yes' if same else 'NO'}**.", ""]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--record-scenes", type=int, default=4)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "workers.md")
    a = ap.parse_args()
    os.environ.setdefault("CI", "1")
    counts = [int(w) for w in a.workers.split(",")]
    cli = [sys.executable, "-m", "immmot.app.cli"]
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="immmot-bench-workers-") as tmp_s:
        tmp = Path(tmp_s)
        made = subprocess.run([*cli, "synth", str(tmp / "world"), "--scenes", str(a.scenes), "--seed", str(a.seed),
                               "--set", "points=false", "--workers", "2"], check=True, capture_output=True, text=True)
        samples = int(re.search(r"(\d+) samples", made.stdout).group(1))
        res = _series(cli, tmp / "world", tmp, counts, a.repeats)
        subprocess.run([*cli, "synth", str(tmp / "recworld"), "--scenes", str(a.record_scenes), "--seed",
                        str(a.seed), "--set", "points=false"], check=True, stdout=subprocess.DEVNULL)
        rec = _series(cli, tmp / "recworld", tmp, counts, a.repeats, rec=True)
    lines = ["# Scene-parallel tracking", "",
             f"`python benchmarks/bench_workers.py --scenes {a.scenes} --seed {a.seed} --workers {a.workers} "
             f"--repeats {a.repeats} --record-scenes {a.record_scenes}`: `immmot track` of a synthetic world's val "
             "split with the default preset, one command per run, the worker counts alternating; wall time of the "
             "whole command (start-up, reading, tracking, writing the results).", "",
             f"Machine: {os.cpu_count()} cpus, load average {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at "
             "the end.", ""]
    lines += _table(f"Results only: {a.scenes} scenes, {samples} samples", *res)
    lines += _table(f"With one recording per scene (`--rrd-per-scene --no-points`): {a.record_scenes} scenes",
                    *rec)
    a.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

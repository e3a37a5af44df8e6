"""Cost of the Rerun recording (viewer.logger.RerunSink): speed, file size, memory.

Not a test: run it on a quiet machine and read the figures.

    python benchmarks/bench_viewer.py                     # speed + size on the demo world
    python benchmarks/bench_viewer.py --memory            # + RSS over a 40-scene run (synthesised once, ~1-2 min)

Speed, on the demo world (3 scenes x 40 key frames, ~30k LiDAR points per frame):

* ``in memory``: frames loaded beforehand (points included), so only the tracker and the
  sink are timed: tracker alone vs tracker + full recording (points and ghost boxes).
  Targets: >= 60 frames/s with the recording, and at most 3x the time without it.
* ``from disk``: what ``immmot track`` does: reading the dataroot (points only when
  recording), tracking, recording. Each variant runs ``--repeat`` times; the median is
  reported (and the best).

Memory: RSS at every scene start of a 40-scene run tracked from disk with the full
recording, with the file's footer (default; Rerun keeps its chunk index in memory until the
file is closed), with one recording per scene (``--rrd-per-scene``: each file is closed at its
scene's end) and without a footer (``footer=False``); flat means no growth with the number of
scenes (the slope is fitted over the scenes after the first five).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
os.environ.setdefault("CI", "1")  # Rerun analytics off

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from immmot.config import load_tracker_config  # noqa: E402
from immmot.data.nuscenes_reader import iter_frames  # noqa: E402
from immmot.data.results_io import load_detections  # noqa: E402
from immmot.run import run_tracker  # noqa: E402
from immmot.synth.pipeline import VAL_SPLIT, generate, load_synth_config  # noqa: E402
from viewer.logger import RerunSink  # noqa: E402

TRACKER_CFG = ROOT / "configs" / "imm_mot_nuscenes.yaml"
WORLD_CFG = ROOT / "configs" / "synth_demo.yaml"


def rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def world(path: Path, n_scenes: int | None) -> tuple[Path, Path]:
    """A synthetic world at ``path`` (made once; reused when it is already there)."""
    if not (path / "detections.json").is_file():
        over = [] if n_scenes is None else [f"world.n_scenes={n_scenes}"]
        t0 = time.perf_counter()
        print(f"synthesising {path} ({n_scenes or 'demo'} scenes) ...", flush=True)
        generate(load_synth_config(WORLD_CFG, over), path, overwrite=True)
        print(f"  done in {time.perf_counter() - t0:.0f} s", flush=True)
    return path, path / "detections.json"


def frames_of(root: Path, dets, points: bool):
    return iter_frames(root, "v1.0-synth", VAL_SPLIT, dets, load_points=points)


def timed(fn, repeat: int) -> tuple[list[float], list[float], list[float]]:
    """Wall seconds, main-thread CPU seconds and whole-process CPU seconds of each run."""
    import resource

    wall, main, proc = [], [], []
    for _ in range(repeat):
        r0, c0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.thread_time(), time.perf_counter()
        fn()
        r1, c1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.thread_time(), time.perf_counter()
        wall.append(t1 - t0)
        main.append(c1 - c0)
        proc.append((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
    return wall, main, proc


def speed(root: Path, det_path: Path, out_dir: Path, repeat: int) -> None:
    cfg = load_tracker_config(TRACKER_CFG)
    dets, _ = load_detections(det_path)
    frames = list(frames_of(root, dets, True))
    n = len(frames)
    pts = np.mean([len(f.points) for f in frames])
    print(f"\ndemo world: {n} frames, {pts:.0f} LiDAR points per frame; {repeat} runs each (median, best)")
    rrd = out_dir / "bench.rrd"
    sinks: list[RerunSink] = []

    def with_sink(frames_iter, **kw):
        sink = RerunSink(rrd, force=True, **kw)
        sinks.append(sink)
        run_tracker(frames_iter, cfg, [sink])

    rows = [
        ("in memory: tracker only", lambda: run_tracker(frames, cfg, [])),
        ("in memory: tracker + full recording", lambda: with_sink(frames)),
        ("in memory: tracker + recording --no-points --no-ghosts", lambda: with_sink(frames, points=False,
                                                                                       ghosts=False)),
        ("from disk: tracking, no recording (no points read)", lambda: run_tracker(frames_of(root, dets, False),
                                                                                   cfg, [])),
        ("from disk: tracking + full recording", lambda: with_sink(frames_of(root, dets, True))),
    ]
    res, cpu = {}, {}
    for name, fn in rows:
        fn()  # warm-up (imports, caches)
        sinks.clear()
        wall, main, proc = timed(fn, repeat)
        med, best = statistics.median(wall), min(wall)
        res[name] = (med, best)
        cpu[name] = (1e3 * statistics.median(main) / n, 1e3 * statistics.median(proc) / n)
        extra = ""
        if sinks:
            sink_ms = 1e3 * statistics.median([s.seconds for s in sinks]) / n
            extra = f"   sink wall {sink_ms:5.2f} ms/frame, .rrd {rrd.stat().st_size / n / 1e3:.0f} kB/frame"
        print(f"  {name:58s} {n / med:6.1f} frames/s (best {n / best:6.1f})   CPU ms/frame: main thread "
              f"{cpu[name][0]:5.2f}, all threads {cpu[name][1]:5.2f}{extra}", flush=True)
    for label, (m, b) in (("median", (0, 0)), ("best", (1, 1))):
        base, full = res["in memory: tracker only"][m], res["in memory: tracker + full recording"][b]
        fps = n / full
        print(f"\n  full recording, in memory ({label} runs): {fps:.1f} frames/s (target >= 60: "
              f"{'met' if fps >= 60 else 'NOT met'}), {full / base:.2f}x the time of tracking alone "
              f"(target <= 3: {'met' if full / base <= 3 else 'NOT met'})")
    disk0, disk1 = res["from disk: tracking, no recording (no points read)"][0], \
        res["from disk: tracking + full recording"][0]
    print(f"  full recording, from disk (median): {n / disk1:.1f} frames/s, {disk1 / disk0:.2f}x a run without it")
    t_main = cpu["in memory: tracker only"][0]
    s_main = cpu["in memory: tracker + full recording"][0] - t_main
    s_bg = cpu["in memory: tracker + full recording"][1] - cpu["in memory: tracker + full recording"][0] - \
        (cpu["in memory: tracker only"][1] - t_main)
    bound = 1e3 / max(t_main + s_main, s_bg)
    print(f"  CPU per frame: tracker {t_main:.2f} ms; recording {s_main:.2f} ms on the tracking thread + "
          f"{s_bg:.2f} ms on Rerun's writer threads -> {bound:.0f} frames/s when two cores are free")


def memory(root: Path, det_path: Path, out_dir: Path, footer: bool = True, per_scene: bool = False) -> None:
    cfg = load_tracker_config(TRACKER_CFG)
    dets, _ = load_detections(det_path)
    rrd = out_dir / ("bench40_scenes" if per_scene else "bench40.rrd")
    sink = RerunSink(rrd, force=True, footer=footer, per_scene=per_scene)
    samples: list[tuple[int, float]] = []

    class Probe:
        scene = None

        def on_frame(self, r) -> None:
            if r.frame.scene != self.scene:
                self.scene = r.frame.scene
                samples.append((len(samples), rss_mb()))

        def close(self) -> None:
            samples.append((len(samples), rss_mb()))

    t0 = time.perf_counter()
    st = run_tracker(frames_of(root, dets, True), cfg, [sink, Probe()])
    dt = time.perf_counter() - t0
    rss = np.array([m for _, m in samples])
    k = np.arange(len(rss))
    tail = slice(5, None) if len(rss) > 10 else slice(None)
    slope = np.polyfit(k[tail], rss[tail], 1)[0] if len(rss[tail]) > 1 else float("nan")
    size = sum(f.stat().st_size for f in sink.files)
    mode = ", one recording per scene" if per_scene else ("" if footer else ", footer=False")
    print(f"\n{st.scenes}-scene run from disk with the full recording{mode}: "
          f"{st.frames} frames in {dt:.1f} s "
          f"({st.frames / dt:.1f} frames/s), .rrd {size / 1e6:.0f} MB in {len(sink.files)} file(s) "
          f"({size / st.frames / 1e3:.0f} kB/frame)")
    print(f"  RSS at scene starts (MB): first {rss[0]:.0f}, scene 5 {rss[min(5, len(rss) - 1)]:.0f}, "
          f"median {np.median(rss):.0f}, max {rss.max():.0f}, at close {rss[-1]:.0f}")
    print(f"  growth after scene 5: {slope:+.2f} MB per scene ({'flat' if abs(slope) < 1.0 else 'growing'}; "
          f"{'each file closed at its scene end' if per_scene else 'Rerun keeps the chunk index for the footer until close' if footer else 'no footer index'})")
    print("  per scene: " + " ".join(f"{m:.0f}" for m in rss))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", type=Path, default=Path(tempfile.gettempdir()) / "immmot_bench_world",
                    help="demo world (synthesised there if missing)")
    ap.add_argument("--memory", action="store_true", help="also measure RSS over a 40-scene run")
    ap.add_argument("--memory-world", type=Path, default=Path(tempfile.gettempdir()) / "immmot_bench_world40")
    ap.add_argument("--scenes", type=int, default=40, help="scenes of the memory world")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None, help="folder for the .rrd files (default: a temp folder)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} (busy machines give lower figures)")
        speed(*world(args.world, None), out, args.repeat)
        if args.memory:
            for footer, per_scene in ((True, False), (True, True), (False, False)):
                memory(*world(args.memory_world, args.scenes), out, footer=footer, per_scene=per_scene)


if __name__ == "__main__":
    main()

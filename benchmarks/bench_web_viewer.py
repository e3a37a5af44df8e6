"""Cost of opening a recording in the web viewer (``immmot view REC --web``) in headless
Chromium without a GPU (WebGL on SwiftShader): load time, the browser's memory, file size.

Not a test: run it on a quiet machine and read the figures.

    python benchmarks/bench_web_viewer.py RECORDING [--out docs/bench/viewer_web.md] [--after-s 30]

Measured from the navigation to the viewer URL (a :class:`viewer.app.WebServer` on free ports):

* ``app started``: the viewer's canvas shows (wasm compiled, app running, no data needed);
* ``file sent``: the HTTP server has sent the recording's last byte;
* ``loaded``: the viewer itself says nothing is loading any more (``viewer_state()``: no
  loading source) and its recording holds the file's whole ``frame`` timeline;
* ``drawn``: two animation frames painted after that, i.e. the views drawn with all data.
  (Not "screenshots stop changing": the default layout plays the timeline, so the screen
  keeps changing while the cursor moves.)

Memory: the resident set summed over Chromium's processes (all of them, and the renderer +
GPU processes alone) and their proportional set (PSS: shared pages split between the
processes that map them, so the sum does not count them twice), sampled every second: the
peak while loading and the peak over ``--after-s`` seconds after ``drawn``; also the page's
JavaScript heap (``performance.memory``, Chromium only; wasm memory is not part of it).
Then the UI's frame rate over that window (animation frames per second).

File: size, and kB per frame (frames = distinct times of the ``frame`` timeline, read with
``rerun.chunk.RrdReader``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("CI", "1")  # Rerun analytics off

import psutil  # noqa: E402
import rerun  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from browser import CHROMIUM, ViewerPage, browser_missing, frame_numbers, open_page  # noqa: E402
from viewer.app import WebServer  # noqa: E402

MB = 1e6


def chromium_processes() -> list[psutil.Process]:
    """Chromium's processes started from this one (through Playwright's driver)."""
    out = []
    for p in psutil.Process().children(recursive=True):
        try:
            if "chrom" in p.name().lower():
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


def _kind(p: psutil.Process) -> str:
    args = p.cmdline()
    kind = next((a.split("=", 1)[1] for a in args if a.startswith("--type=")), "browser")
    return "render+gpu" if kind in ("renderer", "gpu-process") else "other"


@dataclass
class Sample:
    t: float
    rss_all: float
    rss_render_gpu: float
    pss_all: float


@dataclass
class MemorySampler:
    """Samples Chromium's memory every ``every_s`` seconds in a thread."""

    every_s: float = 1.0
    samples: list[Sample] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def sample(self) -> Sample:
        rss_all = rss_rg = pss_all = 0.0
        for p in chromium_processes():
            try:
                info = p.memory_full_info()
                kind = _kind(p)
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                continue
            rss_all += info.rss
            pss_all += getattr(info, "pss", info.rss)
            if kind == "render+gpu":
                rss_rg += info.rss
        return Sample(time.monotonic(), rss_all / MB, rss_rg / MB, pss_all / MB)

    def run(self) -> None:
        while not self._stop.is_set():
            self.samples.append(self.sample())
            self._stop.wait(self.every_s)

    def start(self) -> MemorySampler:
        threading.Thread(target=self.run, name="memory", daemon=True).start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def peak(self, t0: float, t1: float) -> Sample:
        """The per-column peaks of the samples taken in [t0, t1]."""
        inside = [s for s in self.samples if t0 <= s.t <= t1] or [self.sample()]
        return Sample(t1, max(s.rss_all for s in inside), max(s.rss_render_gpu for s in inside),
                      max(s.pss_all for s in inside))


@dataclass
class Timings:
    app_started: float
    file_sent: float
    loaded: float
    drawn: float


def when_sent(srv: WebServer, stop: threading.Event, every_s: float = 0.05) -> list[float]:
    """Watches (in a thread) for the HTTP server to finish sending the recording; the list
    receives the monotonic time it did."""
    out: list[float] = []

    def watch() -> None:
        while not stop.is_set() and not out:
            if srv.served().get(srv.file.name, 0) >= 1:
                out.append(time.monotonic())
            stop.wait(every_s)

    threading.Thread(target=watch, name="sent", daemon=True).start()
    return out


def load(page: ViewerPage, srv: WebServer, frames: list[int], timeout_s: float) -> tuple[float, Timings]:
    """Navigate to the viewer and time the load (seconds from the navigation)."""
    want = (frames[0], frames[-1])
    stop = threading.Event()
    sent = when_sent(srv, stop)
    t0 = time.monotonic()
    page.page.goto(srv.viewer_url, timeout=timeout_s * 1000)
    page.wait_for_canvas(timeout_s)
    t_app = time.monotonic()
    page.wait_until(lambda s: not s.loading and any(r.timelines.get("frame") == want for r in s.recordings),
                    timeout_s=timeout_s, every_s=0.25)
    t_loaded = time.monotonic()
    page.page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))")
    t_drawn = time.monotonic()
    deadline = time.monotonic() + 30
    while not sent and time.monotonic() < deadline:
        time.sleep(0.05)
    stop.set()
    if not sent:
        raise RuntimeError("the viewer says it has loaded, but the HTTP server never finished sending the file")
    return t0, Timings(t_app - t0, sent[0] - t0, t_loaded - t0, t_drawn - t0)


def ui_frame_rate(page: ViewerPage, seconds: float) -> float:
    """Animation frames per second painted over ``seconds``."""
    js = """(ms) => new Promise(resolve => {
        let n = 0; const t0 = performance.now();
        function tick(t) { n += 1; if (t - t0 < ms) requestAnimationFrame(tick); else resolve(n / ((t - t0) / 1000)); }
        requestAnimationFrame(tick);
    })"""
    return float(page.page.evaluate(js, seconds * 1000))


def js_heap_mb(page: ViewerPage) -> float | None:
    used = page.page.evaluate("() => performance.memory ? performance.memory.usedJSHeapSize : null")
    return used / MB if used else None


def chromium_version() -> str:
    try:
        return subprocess.run([str(CHROMIUM), "--version"], capture_output=True, text=True, timeout=30).stdout.strip()
    except OSError:
        return "?"


def table(rows: list[tuple[str, str]]) -> list[str]:
    return ["| what | value |", "| --- | --- |", *(f"| {k} | {v} |" for k, v in rows)]


def report(path: Path, frames: list[int], t: Timings, during: Sample, after: Sample, heap: float | None,
           fps: float, after_s: float, load_before: tuple[float, float, float], load_after: tuple[float, ...]) -> str:
    size = path.stat().st_size
    rows = [
        ("file", f"`{path.name}`: {size / MB:.1f} MB, {len(frames)} frames ({frames[0]} - {frames[-1]}),"
                 f" {size / 1e3 / len(frames):.0f} kB per frame"),
        ("app started (canvas shown)", f"{t.app_started:.1f} s"),
        ("file sent by the HTTP server", f"{t.file_sent:.1f} s"),
        ("loaded (viewer: nothing loading, whole frame timeline)", f"{t.loaded:.1f} s"),
        ("drawn (2 animation frames after loaded)", f"{t.drawn:.1f} s"),
        ("peak RSS while loading: all Chromium processes", f"{during.rss_all:.0f} MB"),
        ("peak RSS while loading: renderer + GPU processes", f"{during.rss_render_gpu:.0f} MB"),
        ("peak PSS while loading: all Chromium processes", f"{during.pss_all:.0f} MB"),
        (f"peak RSS over {after_s:.0f} s after drawn: all / renderer + GPU",
         f"{after.rss_all:.0f} MB / {after.rss_render_gpu:.0f} MB"),
        (f"peak PSS over {after_s:.0f} s after drawn: all", f"{after.pss_all:.0f} MB"),
        ("JS heap after that (performance.memory, excludes wasm memory)",
         f"{heap:.0f} MB" if heap is not None else "n/a"),
        (f"UI frame rate over {after_s:.0f} s after drawn", f"{fps:.1f} frames/s"),
    ]
    head = [
        "# Web viewer: load time and browser memory",
        "",
        f"`python benchmarks/bench_web_viewer.py {path.name}`, {dt.datetime.now().isoformat(timespec='minutes')};"
        f" {platform.machine()} with {os.cpu_count()} CPUs, no GPU: {chromium_version()}, headless,"
        f" WebGL on SwiftShader (`renderer=webgl`), 1600x1000; rerun-sdk {rerun.__version__}.",
        f"Load average (1, 5, 15 min) before: {', '.join(f'{x:.2f}' for x in load_before)};"
        f" after: {', '.join(f'{x:.2f}' for x in load_after)}.",
        "Times are from the navigation to the viewer URL. MB = 10^6 bytes, kB = 10^3 bytes.",
        "",
    ]
    return "\n".join(head + table(rows)) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "viewer_web.md")
    ap.add_argument("--after-s", type=float, default=30.0, help="seconds watched after the load")
    ap.add_argument("--timeout-s", type=float, default=1200.0, help="give up on the load after this")
    args = ap.parse_args(argv)
    why = browser_missing()
    if why:
        print(f"cannot run: {why}", file=sys.stderr)
        return 2
    frames = frame_numbers(args.recording)
    if not frames:
        print(f"{args.recording}: no frame timeline", file=sys.stderr)
        return 2
    load_before = os.getloadavg()
    with WebServer(args.recording, web_port=0, data_port=0) as srv, open_page() as page:
        mem = MemorySampler().start()
        t0, timings = load(page, srv, frames, args.timeout_s)
        print(f"loaded in {timings.loaded:.1f} s, drawn at {timings.drawn:.1f} s; watching {args.after_s:.0f} s",
              flush=True)
        t_drawn = t0 + timings.drawn
        fps = ui_frame_rate(page, args.after_s)
        time.sleep(max(0.0, t_drawn + args.after_s - time.monotonic()))
        heap = js_heap_mb(page)
        mem.stop()
        during, after = mem.peak(t0, t0 + timings.loaded), mem.peak(t_drawn, t_drawn + args.after_s)
    text = report(args.recording, frames, timings, during, after, heap, fps, args.after_s, load_before,
                  os.getloadavg())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Screenshots of what a user sees, for the README: the demo recording in the web viewer
(headless Chromium, WebGL on SwiftShader), the default layout and an inspector layout.

    python benchmarks/screenshots.py recordings/demo.rrd [--blueprint inspect.rbl NAME] --out docs/images

Each ``--blueprint FILE NAME`` also serves that blueprint with the recording and writes
``NAME.png``; the default layout is ``default_view.png``. Waits until the viewer reports the
recording loaded (every frame of the ``frame`` timeline), then a few seconds more.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
os.environ.setdefault("CI", "1")

from browser import open_page  # noqa: E402

from viewer._common import recording_files  # noqa: E402
from viewer.app import WebServer  # noqa: E402


def shoot(recording: Path, out: Path, extra: list[Path], settle_s: float = 8.0) -> None:
    with WebServer(recording, extra_files=extra, web_port=0, data_port=0) as srv:
        with open_page(srv.viewer_url) as page:
            page.wait_for_canvas()
            page.wait_until(lambda st: not st.loading and st.recordings
                            and any(tl == "frame" and hi > lo for r in st.recordings for tl, (lo, hi) in r.timelines.items()),
                            timeout_s=600)
            time.sleep(settle_s)
            page.screenshot(out)
    print(f"wrote {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--blueprint", nargs=2, action="append", default=[], metavar=("RBL", "NAME"))
    ap.add_argument("--skip-default", action="store_true")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    if not a.skip_default:
        shoot(a.recording, a.out / "default_view.png", [])
    side = recording_files(a.recording)[1:]  # the per-track file: the series the inspector plots
    for rbl, name in a.blueprint:
        shoot(a.recording, a.out / f"{name}.png", [*side, Path(rbl)])


if __name__ == "__main__":
    main()

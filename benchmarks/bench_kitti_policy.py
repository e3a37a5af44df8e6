"""The KITTI output policy per class: the presets before it, the shipped presets and alternatives, on 0001.

    python benchmarks/bench_kitti_policy.py [--kitti DIR] [--seqs 0001] [--out docs/bench/kitti_policy.md]

For each class whose detections are shipped (Car, Pedestrian, Cyclist), tracks the sequences with
that class's preset (``configs/kitti_<class>.yaml``) under a few settings of its lifecycle output
section (``--set`` overrides, so the rest of the preset is the same in every row):

* **before**: the preset as it was before the output policy (``min_hits: 3``, ``punish_num`` 2 for
  Car and 1 for Pedestrian and Cyclist, the policy off);
* **after**: the shipped preset;
* **AB3DMOT's rule** carried over: ``min_hits: 3``, reported while ``time_since_update < max_age = 2``
  (``coast_frames: 1``, the last detection's score) and every track in the first 3 frames;
* the shipped preset with other ``coast_frames`` (0, 1, 2 with ``coast_score_decay: 0.3``), the
  alternatives the choice was made against.

Each run is scored with the project's KITTI evaluation (:mod:`immmot.eval.kitti`, the code of
``immmot eval --kitti``): the 3D-MOT protocol at 3D IoU 0.25 (sAMOTA, AMOTA; MOTA, recall, IDS, FP, FN
at the best threshold) and HOTA (DetA, AssA) on the image boxes. Also counted: the boxes written
and the reported rows that were coasted or early (``FrameReport.track_output_coasted`` /
``track_output_early``). The labels, calibration and detections are those of
``immmot.paths.shared_data_dir() / "kitti"`` unless ``--kitti`` names another folder of that layout.
Writes one markdown page (atomically).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from immmot.app.sources import KittiSource, kitti_config  # noqa: E402
from immmot.data.kitti.reader import TRACKING_CLASS_OF  # noqa: E402
from immmot.data.kitti.txt import read_kitti_tracking  # noqa: E402
from immmot.errors import InputError  # noqa: E402
from immmot.eval.kitti import evaluate  # noqa: E402
from immmot.io.atomic import write_text  # noqa: E402
from immmot.paths import shared_data_dir  # noqa: E402
from immmot.run import run_tracker  # noqa: E402

IOU = 0.25
BEFORE_PUNISH = {"Car": 2, "Pedestrian": 1, "Cyclist": 1}
"""``punish_num`` of the presets before the output policy (``min_hits`` was 3 in all three)."""
OFF = {"coast_frames": 0, "coast_score_decay": 1.0, "report_first_frames": 0, "report_score": "null"}


def settings(cls: str) -> list[tuple[str, dict]]:
    """(row name, lifecycle overrides relative to the class's shipped preset)."""
    rows = [("before", {"dw.min_hits": 3, "output.punish_num": BEFORE_PUNISH[cls],
                        **{f"output.{k}": v for k, v in OFF.items()}}),
            ("after (shipped preset)", {}),
            ("AB3DMOT's rule", {"dw.min_hits": 3, "output.punish_num": 0, "output.coast_frames": 1,
                                "output.coast_score_decay": 1.0, "output.report_first_frames": 3,
                                "output.report_score": "null"})]
    for n in (0, 1, 2):
        rows.append((f"after, coast_frames {n}" + (", decay 0.3" if n else ""),
                     {"output.coast_frames": n, "output.coast_score_decay": 0.3 if n else 1.0}))
    return rows


class Count:
    """Reported, coasted and early rows of every report."""

    def __init__(self) -> None:
        self.reported = self.coasted = self.early = 0

    def on_frame(self, report) -> None:
        self.reported += int(report.track_output.sum())
        self.coasted += int(report.track_output_coasted.sum())
        self.early += int(report.track_output_early.sum())

    def close(self) -> None:
        pass


def run(source: KittiSource, cls: str, sets: list[str], work: Path) -> dict:
    """Track ``source`` with the class's preset and ``sets``; both metric families and the counts."""
    cfg = kitti_config([cls], None, sets)
    writer, count = source.results_writer(), Count()
    run_tracker(source.frames(False), cfg, [writer, count])
    results, labels, n_frames = {}, {}, {}
    for seq in source.sequences:
        path = work / f"{seq.name}.txt"
        path.write_text("".join(f"{ln}\n" for ln in writer.lines(seq.name)))
        results[seq.name] = read_kitti_tracking(path, results=True, what="results")
        labels[seq.name], n_frames[seq.name] = seq.labels, seq.n_frames
    ev = evaluate(results, labels, classes=[cls], n_frames=n_frames, iou_thresholds=[IOU])
    p, h = ev.protocol[cls][IOU], ev.hota[cls]
    return {"sAMOTA": p.samota, "AMOTA": p.amota, "MOTA": p.best.mota, "recall": p.best.recall,
            "IDS": p.best.ids, "FP": p.best.fp, "FN": p.best.fn, "HOTA": h["HOTA"], "DetA": h["DetA"],
            "AssA": h["AssA"], "boxes": writer.written, "coasted": count.coasted, "early": count.early}


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


COLUMNS = ("sAMOTA", "AMOTA", "MOTA", "recall", "IDS", "FP", "FN", "HOTA", "DetA", "AssA", "boxes", "coasted",
           "early")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", type=Path, default=None, help="KITTI folder (detection/, calib/, label_02/)")
    ap.add_argument("--seqs", default="0001")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "kitti_policy.md")
    a = ap.parse_args()
    root = a.kitti or shared_data_dir() / "kitti"
    seqs = [s for s in a.seqs.split(",") if s]
    t0 = time.perf_counter()
    lines = ["# KITTI output policy per class (benchmarks/bench_kitti_policy.py)", "",
             f"Sequence{'s' if len(seqs) > 1 else ''} {', '.join(seqs)} of the shipped KITTI data (real PointRCNN "
             "detections), each class "
             "tracked with its own preset, `configs/kitti_<class>.yaml`, under the lifecycle output settings "
             "named in the first column (the rest of the preset as shipped; the script's docstring defines "
             "each row). Metrics: the project's KITTI evaluation, `immmot eval --kitti`: the 3D-MOT protocol "
             f"at 3D IoU {IOU} (sAMOTA and AMOTA over 40 recall points of the per-track mean score; MOTA, "
             "recall, IDS, FP, FN at the best of those thresholds) and HOTA, DetA, AssA on the image boxes "
             "(every box, no threshold). `boxes`: result lines written (boxes in the image); `coasted` / "
             "`early`: reported rows without a detection in their frame / reported by the early rule only.",
             "", "The presets were chosen on these figures (by sAMOTA at IoU 0.25 and HOTA together); "
             "one sequence is little data, above all for Pedestrian (three people) and Cyclist (none "
             "labelled: only its false positives count).", ""]
    with tempfile.TemporaryDirectory() as tmp:
        for cls in ("Car", "Pedestrian", "Cyclist"):
            try:
                source = KittiSource(root / "detection", calib=root / "calib", labels=root / "label_02",
                                     split="val", seqs=seqs, classes=[cls])
            except InputError as exc:  # a class whose detections are not shipped: say so, go on
                lines += [f"## {cls}", "", f"not run: {exc}", ""]
                continue
            c = TRACKING_CLASS_OF[cls]
            lines += [f"## {cls}", "", "| setting | " + " | ".join(COLUMNS) + " |",
                      "|---|" + "---:|" * len(COLUMNS)]
            for name, over in settings(cls):
                sets = [f"lifecycle.classes.{c}.{k}={v}" for k, v in over.items()]
                m = run(source, cls, sets, Path(tmp))
                lines.append(f"| {name} | " + " | ".join(_fmt(m[k]) for k in COLUMNS) + " |")
                print(f"{cls:<11} {name:<32} " + " ".join(f"{k} {_fmt(m[k])}" for k in COLUMNS), flush=True)
            lines.append("")
    lines += [f"Run time {time.perf_counter() - t0:.0f} s.", ""]
    write_text(a.out, "\n".join(lines), overwrite=True)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

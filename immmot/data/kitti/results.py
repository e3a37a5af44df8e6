"""KITTI tracking results: the reported boxes of every frame as KITTI result lines, per sequence.

``OUT/<seq>.txt`` for every sequence (empty sequences give empty files), KITTI
tracking results format, 18 fields::

    frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rot_y score

every box the tracker reports (``FrameReport.outputs()``: confirmed tracks, and the coasted and
early rows of the class's output policy with their scores; all scores: the
evaluation sweeps its own threshold), truncation and occlusion ``-1`` (unknown), the image box
the projection of the 3D box through P2 clipped to the image, ``alpha`` from ``rot_y`` and the
position (:mod:`immmot.data.kitti.calib`). A box with no part in front of the camera or
whose image misses the frame is not written (KITTI labels only objects in the image; counted
as ``hidden``). The folder is written by the
tracking pipeline (:mod:`immmot.app.pipeline`) under a temporary name and swapped in whole;
an existing folder is replaced only with ``--force`` and only when it holds :data:`MARKER`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from immmot.data.kitti.calib import KITTI_IMAGE_SIZE, image_boxes, observation_angle
from immmot.data.kitti.reader import KITTI_CLASS_OF_LABEL
from immmot.data.kitti.txt import format_tracking_line, zup_to_camera
from immmot.report import FrameReport

MARKER = ".immmot-kitti"
"""The file that marks a results folder as written by :class:`KittiResults` (replaced only then)."""


class KittiResults:
    """Reported boxes of every frame -> KITTI tracking result lines, per sequence (a folder of them)."""

    kind = "folder"  # the pipeline's ResultsWriter protocol
    marker = MARKER

    def __init__(self, P2: dict[str, np.ndarray], image_size: tuple[int, int] = KITTI_IMAGE_SIZE) -> None:
        self.P2 = P2
        self.image_size = image_size
        # per sequence, per frame with written boxes: (frame, track ids, the line's other fields)
        self.rows: dict[str, list[tuple[int, np.ndarray, list[tuple]]]] = {s: [] for s in P2}
        self.written = 0
        self.hidden = 0

    def on_frame(self, report: FrameReport) -> None:
        r = report.outputs()
        if not len(r):
            return
        seq, f = report.frame.scene, report.frame.index
        box = np.asarray(report.track_box)[r]
        score = np.clip(np.nan_to_num(np.asarray(report.track_output_score)[r], nan=0.0), 0.0, 1.0)
        ids = np.asarray(report.track_id)[r]
        labels = np.asarray(report.track_label)[r]
        h, w, l, x, y, z, ry = zup_to_camera(box)  # noqa: E741
        bb, vis = image_boxes(self.P2[seq], h, w, l, x, y, z, ry, self.image_size)
        alpha = observation_angle(x, z, ry)
        order = [i for i in np.argsort(ids, kind="stable") if vis[i]]
        self.hidden += len(r) - len(order)
        if not order:
            return
        self.written += len(order)
        self.rows[seq].append((f, ids[order], [(KITTI_CLASS_OF_LABEL[int(labels[i])], alpha[i], bb[i], h[i], w[i],
                                                l[i], x[i], y[i], z[i], ry[i], score[i]) for i in order]))

    def close(self) -> None:
        pass

    def merge(self, other: KittiResults, id_offset: int = 0) -> None:
        """Append the frames of ``other`` (a run over later sequences) with its track ids shifted by ``id_offset``."""
        for seq, rows in other.rows.items():
            if rows:
                self.rows[seq] += [(f, ids + id_offset, fields) for f, ids, fields in rows]
        self.written += other.written
        self.hidden += other.hidden

    def lines(self, seq: str) -> list[str]:
        """The result lines of one sequence, in frame order, ids ascending within a frame."""
        return [format_tracking_line(f, int(i), *fields) for f, ids, row in self.rows[seq]
                for i, fields in zip(ids, row)]

    def write(self, folder: Path) -> None:
        """One ``<seq>.txt`` per sequence into ``folder`` (empty sequences give empty files)."""
        folder.mkdir(parents=True, exist_ok=True)
        for seq in self.rows:
            with open(folder / f"{seq}.txt", "w", encoding="utf-8") as f:
                f.write("".join(line + "\n" for line in self.lines(seq)))

"""A track's life story as text: born, matched and missed, model switches, promotions and
demotions, the ground truth it followed, id switches, death and its reason.

The recording carries one per plotted track (``tracks/<id>/story``); ``immmot explain``
prints it, the inspector shows it beside the track's plots. Pure numpy and text: the
logger hands over the per-frame arrays of one track, nothing here knows about Rerun.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def frame_ranges(frames: np.ndarray | list[int], limit: int = 12) -> str:
    """``[3, 4, 5, 9, 11, 12]`` -> ``"3-5, 9, 11-12"`` (at most ``limit`` runs, then "...")."""
    f = np.asarray(frames, np.int64).tolist()  # a few dozen frames: plain Python beats numpy here
    if not f:
        return "none"
    if any(b <= a for a, b in zip(f, f[1:])):
        f = sorted(set(f))
    runs: list[list[int]] = [[f[0], f[0]]]
    for x in f[1:]:
        if x == runs[-1][1] + 1:
            runs[-1][1] = x
        else:
            runs.append([x, x])
    txt = [f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:limit]]
    if len(runs) > limit:
        txt.append(f"... ({len(runs) - limit} more runs)")
    return ", ".join(txt)


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """Row index runs ``(first, last)`` where ``mask`` is true."""
    m = np.asarray(mask, bool)
    if not m.any():
        return []
    d = np.diff(np.r_[0, m.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), (np.flatnonzero(d == -1) - 1).tolist()))


@dataclass(slots=True)
class TrackLife:
    """The per-frame record of one track over its scene (rows in frame order)."""

    track_id: int
    class_name: str
    scene: str
    frame_no: np.ndarray  # (R,) frames the track was alive at the end of
    status: list[str]  # (R,) lifecycle status names
    reported: np.ndarray  # (R,) bool
    matched: np.ndarray  # (R,) bool: updated by a detection this frame
    score: np.ndarray  # (R,) lifecycle score (nan for count-based classes)
    det_raw: np.ndarray  # (R,) raw score of the detection that updated it (nan if none)
    det_dbse: np.ndarray  # (R,)
    mu: np.ndarray  # (R, M) model probabilities after the update
    model_names: tuple[str, ...]
    gt: list[str]  # (R,) ground-truth instance matched (display matching), "" if none
    events: list[tuple[int, str, str]] = field(default_factory=list)  # (frame, kind, reason)
    died: tuple[int, str] | None = None  # (frame, reason) when it died in the scene
    id_switches: list[tuple[int, str, int]] = field(default_factory=list)  # (frame, gt instance, other track)
    thresholds: tuple[float, float] | None = None  # (active, tentative) lifecycle thresholds


def _reason(kind: str, why: str) -> str:
    """The lifecycle's reason text without its leading kind ("demoted: DW 0.29 < ..." -> "DW 0.29 < ...")."""
    for head in (f"{kind}: ", f"{kind} "):
        if why.startswith(head):
            return why[len(head):]
    return why


def _model_story(life: TrackLife) -> str:
    if life.mu.shape[1] < 2:
        return f"One motion model ({life.model_names[0] if life.model_names else '?'}): no switching."
    arg = np.argmax(life.mu, axis=1)
    cut = np.flatnonzero(np.diff(arg) != 0) + 1
    parts = []
    for rows in np.split(np.arange(len(arg)), cut):
        m = life.model_names[int(arg[rows[0]])]
        a, b = int(life.frame_no[rows[0]]), int(life.frame_no[rows[-1]])
        peak = float(life.mu[rows, arg[rows[0]]].max())
        parts.append(f"{m} {a}-{b} (up to {peak:.2f})" if a != b else f"{m} {a} ({peak:.2f})")
    head = "Most likely model: " + ", then ".join(parts[:8])
    if len(parts) > 8:
        head += f", ... ({len(parts) - 8} more changes)"
    return head + "."


def _gt_story(life: TrackLife) -> list[str]:
    gt = np.asarray(life.gt, object)
    has = gt != ""
    if not has.any():
        if life.reported.any():
            return ["Ground truth: never matched while reported (every reported frame is a false positive: "
                    f"{frame_ranges(life.frame_no[life.reported])})."]
        return ["Ground truth: none matched (the track was never reported)."]
    out = []
    for inst in dict.fromkeys(gt[has].tolist()):
        rows = np.flatnonzero(gt == inst)
        out.append(f"Ground truth: followed object {inst[:8]} in frames {frame_ranges(life.frame_no[rows])} "
                   f"({len(rows)} frames).")
    fp = life.reported & ~has
    if fp.any():
        out.append(f"Reported without a ground-truth match (false positive) in frames "
                   f"{frame_ranges(life.frame_no[fp])}.")
    for f, inst, other in life.id_switches:
        out.append(f"Id switch at frame {f}: object {inst[:8]} came to this track from track {other}.")
    return out


def story_markdown(life: TrackLife) -> str:
    """The story of one track, in Markdown (headline, then one line per aspect)."""
    fr = life.frame_no
    first, last = int(fr[0]), int(fr[-1])
    lines = [f"# Track {life.track_id} ({life.class_name}), scene {life.scene}", ""]
    born = [e for e in life.events if e[1] == "born"]
    raw0, dbse0 = life.det_raw[0], life.det_dbse[0]
    score_txt = f" from a detection with score {raw0:.2f} (DBSE {dbse0:.2f})" if np.isfinite(raw0) else ""
    lines.append(f"* **Born** at frame {born[0][0] if born else first}{score_txt}"
                 + (f": {_reason('born', born[0][2])}." if born else "."))
    alive = len(fr)
    hits = int(np.count_nonzero(life.matched))
    lines.append(f"* **Alive** frames {first}-{last} ({alive} frames): matched in {hits} "
                 f"({frame_ranges(fr[life.matched])}), missed in {alive - hits} ({frame_ranges(fr[~life.matched])}).")
    lines.append(f"* **Reported** in {int(np.count_nonzero(life.reported))} frames "
                 f"({frame_ranges(fr[life.reported])}).")
    changes = [e for e in life.events if e[1] in ("confirmed", "promoted", "demoted")]
    for f, kind, why in changes[:10]:
        lines.append(f"* **{kind.capitalize()}** at frame {f}: {_reason(kind, why)}.")
    if len(changes) > 10:
        lines.append(f"* ... {len(changes) - 10} more promotions and demotions.")
    sc = life.score[np.isfinite(life.score)]
    if len(sc) and life.thresholds is not None:
        lines.append(f"* **Lifecycle score** {sc.min():.2f}-{sc.max():.2f} (active threshold {life.thresholds[0]:.2f}, "
                     f"tentative {life.thresholds[1]:.2f}).")
    lines.append(f"* {_model_story(life)}")
    lines += [f"* {t}" for t in _gt_story(life)]
    if life.died is not None:
        lines.append(f"* **Died** at frame {life.died[0]}: {_reason('died', life.died[1])}.")
    else:
        lines.append(f"* **Alive** at the end of the scene (frame {last}).")
    return "\n".join(lines) + "\n"


def markdown_to_text(md: str) -> str:
    """The story for a terminal: Markdown emphasis and headings dropped."""
    out = []
    for line in md.splitlines():
        line = line.replace("**", "")
        if line.startswith("# "):
            line = line[2:]
        elif line.startswith("* "):
            line = "  " + line[2:]
        out.append(line)
    return "\n".join(out).rstrip() + "\n"

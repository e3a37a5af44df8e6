"""Colours used everywhere in a recording (3D boxes, series, legends): one place, one palette.

The semantic colours (the seven classes, the four IMM models, the ground-truth match
statuses, the two association stages and the preprocessing outcomes) are twenty colours
picked greedily for the largest smallest CIELAB distance among themselves, under the
constraint that every one has a WCAG contrast ratio of at least 2.3 against both the
light theme's white and the dark theme's near-black background: no two categories share
a hue, and none vanishes in either theme (no white or near-white boxes or series).
``tests/test_viewer_style.py`` checks both properties.
"""

from __future__ import annotations

import numpy as np

from immmot.classes import TRACKING_CLASSES
from immmot.state import MODEL_NAMES

RGB = tuple[int, int, int]

# class colours (index = label), used by the AnnotationContext and for explicit track colours
CLASS_RGB: dict[str, RGB] = {
    "bicycle": (225, 90, 195),     # pink
    "bus": (120, 30, 180),         # purple
    "car": (30, 180, 240),         # sky blue
    "motorcycle": (165, 180, 0),   # yellow-green
    "pedestrian": (240, 150, 0),   # orange
    "trailer": (105, 90, 30),      # olive brown
    "truck": (0, 180, 135),        # teal
}
CLASS_COLORS = np.array([CLASS_RGB[c] for c in TRACKING_CLASSES], np.uint8)  # (7, 3)

# IMM models: the same colour for the ghost boxes and for the model-probability series
MODEL_RGB: dict[str, RGB] = {
    "CV": (0, 105, 240),     # blue
    "CA": (15, 105, 0),      # dark green
    "CTRV": (240, 135, 135),  # salmon
    "CTRA": (150, 30, 75),   # maroon
}

# ground-truth match status (display-only matching, viewer.gt_match)
GT_TP_RGB: RGB = (0, 195, 0)        # green
GT_FN_RGB: RGB = (255, 0, 45)       # red
GT_IDSW_RGB: RGB = (240, 0, 255)    # magenta
GT_FP_RGB: RGB = (255, 0, 120)      # hot pink
# association stages and preprocessing outcomes
STAGE_RGB: dict[int, RGB] = {1: (150, 45, 0), 2: (180, 150, 225)}  # brown, lavender
FUSED_RGB: RGB = (45, 0, 255)       # deep blue
FILTERED_RGB: RGB = (150, 165, 150)  # grey-green
SUPPRESSED_RGB: RGB = (90, 75, 105)  # dusky purple

SEMANTIC_RGB: dict[str, RGB] = {
    **{f"class {c}": v for c, v in CLASS_RGB.items()},
    **{f"model {m}": v for m, v in MODEL_RGB.items()},
    "gt TP": GT_TP_RGB, "gt FN": GT_FN_RGB, "gt IDSW": GT_IDSW_RGB, "false positive": GT_FP_RGB,
    "stage 1": STAGE_RGB[1], "stage 2": STAGE_RGB[2], "fused prediction": FUSED_RGB,
    "score-filtered": FILTERED_RGB, "NMS-suppressed": SUPPRESSED_RGB,
}
"""Every colour that stands for a category: pairwise distinct and readable in both themes."""

# neutral colours (not categories): the ego car and the LiDAR points
EGO_RGB: RGB = (110, 110, 120)
LIDAR_RGB: RGB = (95, 115, 140)         # points above the ground
LIDAR_GROUND_RGB: RGB = (140, 140, 140)  # ground points

# plot series (their own views; neutral where they are not a category)
DW_SERIES_RGB: tuple[RGB, RGB, RGB] = ((70, 90, 120), GT_TP_RGB, CLASS_RGB["pedestrian"])  # score, active, tentative
DET_SCORE_RGB: tuple[RGB, RGB] = ((140, 140, 140), (0, 105, 240))  # raw, DBSE
STATS_PALETTE: tuple[RGB, ...] = ((0, 105, 240), (0, 195, 0), (240, 150, 0), (255, 0, 45), (120, 30, 180),
                                  (0, 180, 135), (225, 90, 195), (105, 90, 30))

COLOUR_WORD: dict[RGB, str] = {
    (0, 105, 240): "blue", (0, 195, 0): "green", (240, 150, 0): "orange", (255, 0, 45): "red",
    (120, 30, 180): "purple", (0, 180, 135): "teal", (225, 90, 195): "pink", (105, 90, 30): "olive",
    (70, 90, 120): "slate", (140, 140, 140): "grey", (15, 105, 0): "dark green", (240, 135, 135): "salmon",
    (150, 30, 75): "maroon",
}
"""Words for the series colours, for the colour keys in view titles (the plots' legends are off)."""


def colour_key(names: tuple[str, ...] | list[str], colours: tuple[RGB, ...] | list[RGB]) -> str:
    """``"TP green, FP blue"``: series names with their colour words."""
    return ", ".join(f"{n} {COLOUR_WORD.get(tuple(c), '')}".strip() for n, c in zip(names, colours))


def stats_colours(n: int) -> list[RGB]:
    return [STATS_PALETTE[i % len(STATS_PALETTE)] for i in range(n)]


LIGHT_BACKGROUND: RGB = (255, 255, 255)
DARK_BACKGROUND: RGB = (13, 16, 20)


def model_colors(model_names: tuple[str, ...] = MODEL_NAMES) -> list[RGB]:
    return [MODEL_RGB.get(m, (128, 128, 128)) for m in model_names]


def pack_rgba(rgb: np.ndarray, alpha: int = 255) -> np.ndarray:
    """(n, 3|4) uint8 -> (n,) uint32 0xRRGGBBAA, the Rerun colour layout (no per-row Python)."""
    rgb = np.asarray(rgb, np.uint32)
    a = rgb[:, 3] if rgb.shape[1] == 4 else np.uint32(alpha)
    return (rgb[:, 0] << 24) | (rgb[:, 1] << 16) | (rgb[:, 2] << 8) | a


def pack1(rgb: tuple[int, ...], alpha: int = 255) -> int:
    r, g, b = rgb[:3]
    a = rgb[3] if len(rgb) == 4 else alpha
    return (int(r) << 24) | (int(g) << 16) | (int(b) << 8) | int(a)


CLASS_PACKED = pack_rgba(CLASS_COLORS)


# ------------------------------------------------------------------ colour science for the checks


def _linear(rgb: np.ndarray) -> np.ndarray:
    c = np.asarray(rgb, np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def relative_luminance(rgb) -> float:
    """WCAG relative luminance of an sRGB colour."""
    return float(_linear(np.asarray(rgb)[:3]) @ np.array([0.2126, 0.7152, 0.0722]))


def contrast_ratio(a, b) -> float:
    """WCAG contrast ratio (1 to 21) of two sRGB colours."""
    la, lb = relative_luminance(a), relative_luminance(b)
    return (max(la, lb) + 0.05) / (min(la, lb) + 0.05)


def cielab(rgb) -> np.ndarray:
    """CIELAB (D65) of sRGB colours, (..., 3)."""
    lin = _linear(np.asarray(rgb)[..., :3])
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16.0 / 116.0)
    return np.stack([116.0 * f[..., 1] - 16.0, 500.0 * (f[..., 0] - f[..., 1]), 200.0 * (f[..., 1] - f[..., 2])],
                    axis=-1)


# ------------------------------------------------------------------ points coloured by height (``points="full"``)


def _height_lut(n: int = 256) -> np.ndarray:
    """A turbo-like ramp (blue, cyan, green, yellow, red) as packed colours."""
    anchors = np.array([[48, 18, 59], [40, 150, 240], [30, 220, 120], [240, 220, 40], [230, 60, 20]], np.float64)
    x = np.linspace(0.0, 1.0, len(anchors))
    t = np.linspace(0.0, 1.0, n)
    rgb = np.stack([np.interp(t, x, anchors[:, k]) for k in range(3)], axis=1).astype(np.uint8)
    return pack_rgba(rgb)


HEIGHT_LUT = _height_lut()
HEIGHT_RANGE = (-2.0, 3.0)  # metres relative to the ego origin (ground level in nuScenes)


def height_colors(z: np.ndarray, ground: float) -> np.ndarray:
    """Packed colours of points by height above ``ground``, clipped to HEIGHT_RANGE."""
    lo, hi = HEIGHT_RANGE
    k = (len(HEIGHT_LUT) - 1) / (hi - lo)
    t = np.multiply(z, np.float32(k), dtype=np.float32)
    t -= np.float32((ground + lo) * k)
    np.clip(t, -1.0, float(len(HEIGHT_LUT)), out=t)  # keeps the int16 cast in range
    with np.errstate(invalid="ignore"):  # NaN heights: colour 0
        return HEIGHT_LUT.take(t.astype(np.int16), mode="clip")

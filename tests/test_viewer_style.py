"""The recording's palette: every category colour distinct from every other and readable in both themes."""

from __future__ import annotations

import itertools

import numpy as np

from viewer import style as S


def test_category_colours_are_pairwise_distinct():
    names = list(S.SEMANTIC_RGB)
    lab = S.cielab(np.array([S.SEMANTIC_RGB[n] for n in names], np.float64))
    worst = min((float(np.linalg.norm(lab[i] - lab[j])), names[i], names[j])
                for i, j in itertools.combinations(range(len(names)), 2))
    assert worst[0] >= 30.0, worst  # CIE76 distance: far beyond "just noticeable" (~2.3)
    assert len(set(S.SEMANTIC_RGB.values())) == len(S.SEMANTIC_RGB)


def test_every_drawn_colour_is_readable_on_the_light_and_the_dark_theme():
    drawn = {**S.SEMANTIC_RGB, "ego": S.EGO_RGB, "lidar": S.LIDAR_RGB, "lidar ground": S.LIDAR_GROUND_RGB,
             **{f"dw {k}": c for k, c in enumerate(S.DW_SERIES_RGB)},
             **{f"det {k}": c for k, c in enumerate(S.DET_SCORE_RGB)},
             **{f"stats {k}": c for k, c in enumerate(S.STATS_PALETTE)}}
    for name, rgb in drawn.items():
        for bg in (S.LIGHT_BACKGROUND, S.DARK_BACKGROUND):
            assert S.contrast_ratio(rgb, bg) >= 2.0, (name, rgb, bg)


def test_contrast_and_lab_against_known_values():
    assert abs(S.contrast_ratio((0, 0, 0), (255, 255, 255)) - 21.0) < 1e-9
    np.testing.assert_allclose(S.cielab(np.array([255.0, 255.0, 255.0])), [100.0, 0.0, 0.0], atol=0.05)
    np.testing.assert_allclose(S.cielab(np.array([255.0, 0.0, 0.0])), [53.24, 80.09, 67.20], atol=0.1)


def test_series_colours_have_words_for_the_view_titles():
    for rgb in (*S.DW_SERIES_RGB, *S.DET_SCORE_RGB, *S.STATS_PALETTE, *S.MODEL_RGB.values()):
        assert tuple(rgb) in S.COLOUR_WORD, rgb

"""The life-story text of a track, on hand-made lives whose story is known."""

from __future__ import annotations

import numpy as np

from viewer.story import TrackLife, frame_ranges, markdown_to_text, runs_of, story_markdown


def test_frame_ranges_and_runs():
    assert frame_ranges([3, 4, 5, 9, 11, 12]) == "3-5, 9, 11-12"
    assert frame_ranges([7, 3, 4]) == "3-4, 7"
    assert frame_ranges([]) == "none"
    assert frame_ranges(list(range(0, 40, 2)), limit=3).endswith("(17 more runs)")
    assert runs_of(np.array([0, 1, 1, 0, 1], bool)) == [(1, 2), (4, 4)]
    assert runs_of(np.zeros(3, bool)) == []


def _life(**kw) -> TrackLife:
    n = 6
    base = dict(track_id=40, class_name="car", scene="scene-0001", frame_no=np.arange(10, 10 + n),
                status=["tentative", "active", "active", "active", "active", "tentative"],
                reported=np.array([0, 1, 1, 1, 1, 0], bool), matched=np.array([1, 1, 1, 0, 1, 0], bool),
                score=np.linspace(0.2, 0.6, n), det_raw=np.array([0.5, 0.6, 0.7, np.nan, 0.6, np.nan]),
                det_dbse=np.array([0.55, 0.65, 0.75, np.nan, 0.65, np.nan]),
                mu=np.array([[0.7, 0.1, 0.1, 0.1]] * 3 + [[0.1, 0.1, 0.7, 0.1]] * 3),
                model_names=("CV", "CA", "CTRV", "CTRA"), gt=["", "a1b2c3d4e5", "a1b2c3d4e5", "", "a1b2c3d4e5", ""],
                events=[(10, "born", "born tentative: det score 0.500"), (11, "promoted", "DW 0.31 >= active 0.30")],
                died=(15, "DW 0.049 < tentative 0.050"), id_switches=[(12, "a1b2c3d4e5", 12)], thresholds=(0.3, 0.05))
    base.update(kw)
    return TrackLife(**base)


def test_story_tells_birth_hits_models_ground_truth_and_death():
    md = story_markdown(_life())
    assert md.startswith("# Track 40 (car), scene scene-0001")
    assert "**Born** at frame 10 from a detection with score 0.50 (DBSE 0.55): tentative: det score 0.500." in md
    assert "(6 frames): matched in 4 (10-12, 14), missed in 2 (13, 15)" in md
    assert "**Reported** in 4 frames (11-14)" in md
    assert "**Promoted** at frame 11: DW 0.31 >= active 0.30" in md
    assert "Most likely model: CV 10-12 (up to 0.70), then CTRV 13-15 (up to 0.70)." in md
    assert "followed object a1b2c3d4 in frames 11-12, 14 (3 frames)" in md
    assert "false positive) in frames 13" in md
    assert "Id switch at frame 12: object a1b2c3d4 came to this track from track 12." in md
    assert "**Died** at frame 15: DW 0.049 < tentative 0.050." in md
    txt = markdown_to_text(md)
    assert "**" not in txt and txt.startswith("Track 40 (car)")


def test_story_of_a_track_alive_at_the_end_that_never_matched_ground_truth():
    md = story_markdown(_life(died=None, gt=[""] * 6, id_switches=[]))
    assert "Alive** at the end of the scene (frame 15)" in md
    assert "never matched while reported (every reported frame is a false positive: 11-14)" in md

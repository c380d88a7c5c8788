import math

import pytest

from puffin4m.geometry.terms import load_vocabulary, photographic_terms

R = math.radians


@pytest.mark.parametrize(
    "degrees, term",
    [
        (-50, "large counterclockwise Dutch angle"),
        (-45, "large counterclockwise Dutch angle"),
        (-20.0001, "large counterclockwise Dutch angle"),
        (-20, "small counterclockwise Dutch angle"),
        (-5.0001, "small counterclockwise Dutch angle"),
        (-5, "near level shot"),
        (0, "near level shot"),
        (5, "near level shot"),
        (5.0001, "small clockwise Dutch angle"),
        (20, "small clockwise Dutch angle"),
        (20.0001, "large clockwise Dutch angle"),
        (45, "large clockwise Dutch angle"),
        (60, "large clockwise Dutch angle"),
    ],
)
def test_roll_bins_follow_table_a1(degrees, term):
    assert photographic_terms(R(degrees), 0.0, R(60))["roll"] == term


@pytest.mark.parametrize(
    "degrees, term",
    [
        (-30, "large tilt-down"),
        (-20, "small tilt-down"),
        (-5, "near straight-on shot"),
        (5, "near straight-on shot"),
        (20, "small tilt-up"),
        (21, "large tilt-up"),
    ],
)
def test_pitch_bins(degrees, term):
    assert photographic_terms(0.0, R(degrees), R(60))["pitch"] == term


@pytest.mark.parametrize(
    "degrees, term",
    [
        (10, "close-up"),
        (20, "close-up"),
        (34.999, "close-up"),
        (35, "medium shot"),
        (65, "wide-angle"),
        (89.99, "wide-angle"),
        (90, "ultra wide-angle"),
        (105, "ultra wide-angle"),
        (120, "ultra wide-angle"),
    ],
)
def test_vfov_bins(degrees, term):
    assert photographic_terms(0.0, 0.0, R(degrees))["vfov"] == term


def test_nan_is_an_error():
    with pytest.raises(ValueError, match="NaN"):
        photographic_terms(float("nan"), 0.0, 1.0)


def test_content_vocabulary_swaps_only_the_roll_words():
    paper, content = load_vocabulary("paper"), load_vocabulary("content")
    assert paper.term("roll", R(30)) == "large clockwise Dutch angle"
    assert content.term("roll", R(30)) == "large counterclockwise Dutch angle"
    assert paper.words("pitch") == content.words("pitch")
    assert paper.words("vfov") == content.words("vfov")


def test_vocabulary_from_a_file_is_validated(tmp_path):
    path = tmp_path / "bad.toml"
    bins = '[{interval = "[0, 5]", term = "a"}, {interval = "[5, 9]", term = "b"}]'
    path.write_text(f"roll = {bins}\npitch = {bins}\nvfov = {bins}\n")
    with pytest.raises(ValueError, match="tile"):
        load_vocabulary(str(path))
    path.write_text("roll = []\npitch = []\nvfov = []\n")
    with pytest.raises(ValueError, match="no bins"):
        load_vocabulary(str(path))

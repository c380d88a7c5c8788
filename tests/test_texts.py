import math

import pytest

from puffin4m.text import formats

R = math.radians


def test_camera_sentence_is_the_design_reference():
    assert (
        formats.camera_sentence(R(10), R(20), R(60))
        == "The camera parameters (roll, pitch, and field-of-view) are: 0.1745, 0.3491, 1.0472."
    )


def test_thinking_answer_is_the_design_reference():
    assert (
        formats.thinking_answer(" cues ", R(10), R(20), R(60))
        == "<think>cues</think><answer>0.1745, 0.3491, 1.0472</answer>"
    )


def test_a_rounded_zero_has_no_sign():
    assert formats.radians_text(-0.00001) == "0.0000"
    assert formats.radians_text(-0.00005) == "-0.0001"


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_angles_are_errors(value):
    with pytest.raises(ValueError):
        formats.camera_sentence(value, 0.0, 1.0)


def test_reasoning_with_tags_is_refused():
    with pytest.raises(ValueError, match="tags"):
        formats.thinking_answer("<think>x</think>", 0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    "roll, pitch, vfov", [(R(-45), R(44.99), R(20)), (0.0, 0.0, R(105)), (-0.78539, 0.0001, 1.5)]
)
def test_camera_texts_parse_back_to_the_numbers(roll, pitch, vfov):
    numbers = formats.parse_camera_sentence(formats.camera_sentence(roll, pitch, vfov))
    assert numbers == pytest.approx((roll, pitch, vfov), abs=5e-5)
    reasoning, numbers = formats.parse_thinking_answer(
        formats.thinking_answer("why", roll, pitch, vfov)
    )
    assert reasoning == "why" and numbers == pytest.approx((roll, pitch, vfov), abs=5e-5)


def test_puffin_parsers_read_our_texts():
    """The regular expressions of Puffin's scripts/camera/utils/text.py (base and cot modes)."""
    import re

    number = r"([+-]?\d+(?:\.\d+)?)"
    base = re.compile(r"are:\s*" + r"\s*,\s*".join([number] * 3) + r"[\.\s]*$")
    cot = re.compile(r"<answer>\s*" + r"\s*,\s*".join([number] * 3) + r"\s*</answer>")
    assert base.search(formats.camera_sentence(R(-10), R(5), R(90))).groups() == (
        "-0.1745",
        "0.0873",
        "1.5708",
    )
    assert cot.search(formats.thinking_answer("x", R(-10), R(5), R(90))).groups() == (
        "-0.1745",
        "0.0873",
        "1.5708",
    )


@pytest.mark.parametrize(
    "initial, target, deviation",
    [
        (0.0, R(90), R(90)),
        (R(350), R(10), R(20)),
        (R(10), R(350), R(340)),
        (R(30), R(30), 0.0),
        (0.0, 2 * math.pi - 1e-7, 0.0),  # would print as 6.2832 = 2 pi: wraps to 0
        (R(720 + 45), R(45), 0.0),
        (-R(90), R(90), R(180)),
    ],
)
def test_yaw_deviation_wraps_to_0_2pi(initial, target, deviation):
    value = formats.yaw_deviation(initial, target)
    assert 0.0 <= value < 2 * math.pi
    assert value == pytest.approx(deviation, abs=1e-6)
    camera, yaw = formats.parse_cross_view_target(formats.cross_view_target(0.1, -0.2, 1.0, value))
    assert camera == pytest.approx((0.1, -0.2, 1.0)) and yaw == pytest.approx(deviation, abs=5e-5)
    assert yaw < 2 * math.pi


def test_cross_view_target_is_the_design_reference():
    assert formats.cross_view_target(R(10), R(20), R(60), R(90) - 2 * math.pi) == (
        "The camera parameters (roll, pitch, and field-of-view) are: 0.1745, 0.3491, 1.0472. "
        "The deviation of the camera yaw angle is 1.5708."
    )


@pytest.mark.parametrize(
    "initial, target, offset",
    [(R(350), R(10), R(20)), (R(10), R(350), R(-20)), (0.0, R(15), R(15)), (R(5), R(5), 0.0)],
)
def test_yaw_offset_is_signed_and_short(initial, target, offset):
    assert formats.yaw_offset(initial, target) == pytest.approx(offset)


def test_guidance_answer_parses_back():
    text = formats.guidance_answer(0.0, R(-10), R(70), yaw_change=R(-15), pitch_change=R(12))
    camera, yaw, pitch = formats.parse_guidance_answer(text)
    assert camera == pytest.approx((0.0, R(-10), R(70)), abs=5e-5)
    assert (yaw, pitch) == pytest.approx((R(-15), R(12)), abs=5e-5)


def test_parsers_name_what_is_missing():
    with pytest.raises(ValueError, match="camera sentence"):
        formats.parse_camera_sentence("no numbers here")
    with pytest.raises(ValueError, match="yaw deviation"):
        formats.parse_cross_view_target(formats.camera_sentence(0.0, 0.0, 1.0))

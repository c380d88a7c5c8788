"""The camera text formats shared with Puffin's released training code (docs/conventions.md).

Numbers are radians with 4 decimals, as Puffin's loaders parse them:

- camera sentence: `The camera parameters (roll, pitch, and field-of-view) are: 0.1745, 0.3491, 1.0472.`
- camera sentence of a distorted view (a pinhole view's is the one above, unchanged):
  `The lens distortion (model and k1) is: simple_radial, -0.1500.`, then the camera sentence
  (the model's name in camera.LENS_MODELS and GeoCalib's focal-normalised k1, 4 decimals);
  the camera sentence stays last, where Puffin's parser looks for its three numbers
- thinking answer: `<think>...</think><answer>0.1745, 0.3491, 1.0472</answer>`
- cross-view target: the camera sentence, then `The deviation of the camera yaw angle is 1.5708.`
  (yaw difference wrapped to [0, 2 pi))
- photographic-guidance answer: the camera sentence of the initial view, then
  `The deviation of the camera yaw and pitch angles of the target view are: 0.1745, -0.0873.`
  (signed offsets from the initial view to the best one, in the order the guidance prompt asks
  for them; this sentence is puffin4m's, as Puffin's release does not show its own)

Every formatter has a parser back to numbers, so a test (or a training loader) can check that
the text says what the labels say.
"""

from __future__ import annotations

import math
import re
from typing import NamedTuple

TAU = 2.0 * math.pi
_NUMBER = r"([+-]?\d+(?:\.\d+)?)"
_LIST = r"\s*,\s*".join([_NUMBER] * 3)
_CAMERA = re.compile(
    r"The camera parameters \(roll, pitch, and field-of-view\) are:\s*" + _LIST + r"\s*\."
)
_ANSWER = re.compile(r"<think>(.*?)</think>\s*<answer>\s*" + _LIST + r"\s*</answer>", re.S)
_LENS = re.compile(
    r"The lens distortion \(model and k1\) is:\s*([a-z_]+)\s*,\s*" + _NUMBER + r"\s*\."
)
_YAW = re.compile(r"The deviation of the camera yaw angle is\s*" + _NUMBER + r"\s*\.")
_GUIDANCE = re.compile(
    r"The deviation of the camera yaw and pitch angles of the target view are:"
    r"\s*" + _NUMBER + r"\s*,\s*" + _NUMBER + r"\s*\."
)


class CameraNumbers(NamedTuple):
    roll: float
    pitch: float
    vfov: float


def radians_text(value: float) -> str:
    """A radian value with 4 decimals; never '-0.0000' (a rounded zero has no sign)."""
    if math.isnan(value) or math.isinf(value):
        raise ValueError(f"not a finite angle: {value}")
    text = f"{value:.4f}"
    return "0.0000" if text == "-0.0000" else text


def _numbers(roll: float, pitch: float, vfov: float) -> str:
    return ", ".join(radians_text(v) for v in (roll, pitch, vfov))


def camera_sentence(roll: float, pitch: float, vfov: float) -> str:
    """`The camera parameters (roll, pitch, and field-of-view) are: r, p, v.`"""
    return f"The camera parameters (roll, pitch, and field-of-view) are: {_numbers(roll, pitch, vfov)}."


def lens_sentence(lens: str, k1: float) -> str:
    """`The lens distortion (model and k1) is: <model>, <k1>.`"""
    return f"The lens distortion (model and k1) is: {lens}, {radians_text(k1)}."


def camera_text(
    roll: float, pitch: float, vfov: float, lens: str = "pinhole", k1: float = 0.0
) -> str:
    """The camera sentence, after the lens sentence unless the view is a pinhole (so the three
    numbers still end the text, as Puffin's parser reads them)."""
    sentence = camera_sentence(roll, pitch, vfov)
    return sentence if lens == "pinhole" else f"{lens_sentence(lens, k1)} {sentence}"


def thinking_answer(reasoning: str, roll: float, pitch: float, vfov: float) -> str:
    """`<think>reasoning</think><answer>r, p, v</answer>`; the reasoning must not hold tags."""
    reasoning = reasoning.strip()
    if re.search(r"</?(think|answer)>", reasoning):
        raise ValueError("the reasoning text already contains <think>/<answer> tags")
    return f"<think>{reasoning}</think><answer>{_numbers(roll, pitch, vfov)}</answer>"


def wrap_yaw(delta: float) -> float:
    """A yaw difference in [0, 2 pi), such that its 4-decimal text is below 2 pi too."""
    wrapped = math.fmod(delta, TAU)
    if wrapped < 0.0:
        wrapped += TAU
    return 0.0 if round(wrapped, 4) >= TAU else wrapped


def yaw_deviation(initial_yaw: float, target_yaw: float) -> float:
    """How far the camera turns right from the initial view to the target, in [0, 2 pi)."""
    return wrap_yaw(target_yaw - initial_yaw)


def yaw_offset(initial_yaw: float, target_yaw: float) -> float:
    """The signed turn from the initial view to the target, in [-pi, pi]: > 0 turns right."""
    return math.remainder(target_yaw - initial_yaw, TAU)


def cross_view_target(roll: float, pitch: float, vfov: float, yaw_delta: float) -> str:
    """The target view's camera sentence and its yaw deviation (wrapped to [0, 2 pi))."""
    return (
        f"{camera_sentence(roll, pitch, vfov)} The deviation of the camera yaw angle is "
        f"{radians_text(wrap_yaw(yaw_delta))}."
    )


def guidance_answer(
    roll: float, pitch: float, vfov: float, *, yaw_change: float, pitch_change: float
) -> str:
    """The initial view's camera sentence, then the signed yaw and pitch changes to the best view."""
    return (
        f"{camera_sentence(roll, pitch, vfov)} The deviation of the camera yaw and pitch "
        f"angles of the target view are: {radians_text(yaw_change)}, "
        f"{radians_text(pitch_change)}."
    )


def _search(pattern: re.Pattern, text: str, what: str) -> re.Match:
    match = pattern.search(text)
    if match is None:
        raise ValueError(f"no {what} in {text[:120]!r}")
    return match


def parse_camera_sentence(text: str) -> CameraNumbers:
    """(roll, pitch, vfov) from the first camera sentence in the text."""
    return CameraNumbers(*map(float, _search(_CAMERA, text, "camera sentence").groups()))


def parse_lens_sentence(text: str) -> tuple[str, float]:
    """(model, k1) from the lens sentence in the text; ("pinhole", 0.0) when it has none."""
    match = _LENS.search(text)
    return ("pinhole", 0.0) if match is None else (match.group(1), float(match.group(2)))


def parse_thinking_answer(text: str) -> tuple[str, CameraNumbers]:
    """(reasoning, (roll, pitch, vfov)) from a thinking answer."""
    reasoning, *numbers = _search(_ANSWER, text, "<think>/<answer> pair").groups()
    return reasoning.strip(), CameraNumbers(*map(float, numbers))


def parse_cross_view_target(text: str) -> tuple[CameraNumbers, float]:
    """((roll, pitch, vfov), yaw deviation) from a cross-view target text."""
    yaw = float(_search(_YAW, text, "yaw deviation sentence").group(1))
    return parse_camera_sentence(text), yaw


def parse_guidance_answer(text: str) -> tuple[CameraNumbers, float, float]:
    """((roll, pitch, vfov), yaw change, pitch change) from a photographic-guidance answer."""
    yaw_change, pitch_change = map(float, _search(_GUIDANCE, text, "guidance sentence").groups())
    return parse_camera_sentence(text), yaw_change, pitch_change

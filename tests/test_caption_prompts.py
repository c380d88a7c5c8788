"""Prompt templates (prompts/*.j2) and the training texts made from them."""

import math

import pytest

from puffin4m.text import formats
from puffin4m.text.prompts import PROMPTS_ENV, load_prompt, prompt_names
from puffin4m.text.tasks import cross_view_texts, photography_texts, single_view_texts

R = math.radians
LABEL = {
    "view_id": "v_000",
    "roll": R(10),
    "pitch": R(20),
    "vfov": R(60),
    "yaw": R(30),
    "roll_term": "small clockwise Dutch angle",
    "pitch_term": "small tilt-up",
    "vfov_term": "medium shot",
}
CAMERA = "The camera parameters (roll, pitch, and field-of-view) are: 0.1745, 0.3491, 1.0472."
EXPECTED = {
    "caption",
    "distill",
    "reasoning",
    "generation",
    "understanding",
    "understanding_thinking",
    "reasoning_merge",
    "cross_view_generation",
    "spatial_imagination",
    "photographic_guidance",
    "aesthetic_viewpoint_creativity",
    "aesthetic_subject_emphasis",
    "aesthetic_compositional_balance",
    "aesthetic_spatial_harmonisation",
}


def test_every_prompt_has_a_template_that_says_where_its_wording_comes_from():
    assert set(prompt_names()) == EXPECTED
    for name in EXPECTED:
        source = load_prompt(name).source
        assert source.startswith("{#-") and "Variables:" in source, name


def test_the_caption_prompt_is_the_papers():
    assert load_prompt("caption").render() == "Describe this image in 3-4 sentences."


def test_reasoning_prompt_lists_the_terms_in_order():
    text = load_prompt("reasoning").render(
        roll_term="near level shot", pitch_term="large tilt-down", vfov_term="wide-angle"
    )
    assert "{" not in text and "<think>" in text
    assert text.index("near level shot") < text.index("large tilt-down") < text.index("wide-angle")


def test_rendering_demands_exactly_the_templates_variables():
    prompt = load_prompt("distill")
    assert prompt.variables == {"caption"}
    with pytest.raises(Exception, match="caption"):
        prompt.render()
    with pytest.raises(TypeError, match="no variables"):
        prompt.render(caption="x", captoin="typo")


def test_the_hash_versions_the_template_text(tmp_path, monkeypatch):
    (tmp_path / "caption.j2").write_text("Describe this image.")
    monkeypatch.setenv(PROMPTS_ENV, str(tmp_path))
    changed = load_prompt("caption")
    monkeypatch.delenv(PROMPTS_ENV)
    assert changed.render() == "Describe this image."
    assert changed.hash != load_prompt("caption").hash and len(changed.hash) == 12


def test_single_view_texts_with_all_captions():
    found = single_view_texts(
        LABEL,
        {"caption": "A long caption.", "distill": "A hall.", "reasoning": "The horizon tilts."},
    )
    assert found["generation"].prompt == f"A hall. {CAMERA}"
    assert found["generation"].sources == ("distill",) and found["generation"].answer is None
    assert found["understanding"].answer == f"A hall. {CAMERA}"
    assert formats.parse_thinking_answer(found["understanding_thinking"].answer) == (
        "The horizon tilts.",
        pytest.approx((R(10), R(20), R(60)), abs=5e-5),
    )
    merge = found["reasoning_merge"]
    assert merge.prompt.endswith(f"spatial reasoning. A hall. {CAMERA}")
    assert merge.answer == "The horizon tilts." and merge.missing == ()
    assert all(t.template_hash == load_prompt(t.template).hash for t in found.values())


def test_without_captions_nothing_is_invented():
    found = single_view_texts(LABEL, {})
    assert found["generation"].prompt is None and found["generation"].missing == ("caption",)
    assert found["understanding"].prompt.startswith("Describe the image in detail.")
    assert found["understanding"].answer is None
    assert found["understanding_thinking"].answer is None
    assert found["reasoning_merge"].missing == ("caption", "reasoning")
    assert found["reasoning_merge"].prompt is None and found["reasoning_merge"].answer is None


def test_cross_view_texts_carry_the_target_camera_and_yaw_deviation():
    initial = dict(LABEL, roll=0.0, pitch=0.0, yaw=R(350))
    target = dict(LABEL, yaw=R(80))
    found = cross_view_texts(initial, target, {"caption": "A door."})
    camera, yaw = formats.parse_cross_view_target(found["world_exploration"].prompt)
    assert camera == pytest.approx((R(10), R(20), R(60)), abs=5e-5)
    assert yaw == pytest.approx(R(90), abs=5e-5)
    assert found["world_exploration"].prompt.startswith("A door. The camera parameters")
    assert found["spatial_imagination"].answer == "A door."
    assert found["spatial_imagination"].prompt.startswith("Given the initial view")
    alone = cross_view_texts(initial, target, {})["world_exploration"]
    assert alone.prompt.startswith("The camera parameters") and alone.missing == ("caption",)


def test_photography_texts_hold_the_turn_to_the_best_view():
    initial = dict(LABEL, roll=0.0, yaw=R(355))
    best = dict(initial, pitch=R(8), yaw=R(10))
    (guidance,) = photography_texts(initial, best).values()
    camera, yaw, pitch = formats.parse_guidance_answer(guidance.answer)
    assert camera == pytest.approx((0.0, R(20), R(60)), abs=5e-5)
    assert (yaw, pitch) == pytest.approx((R(15), R(-12)), abs=5e-5)

"""Prompt templates (prompts/*.j2) and the training texts made from them."""

import math
from pathlib import Path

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
    "chat_generation",
    "chat_understanding",
    "chat_cross_view_generation",
    "chat_text",
}
REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference"

# Every prompt the paper gives, word for word (its "Prompt Design" paragraph and its appendix
# paragraph on prompt templates, where "\n" is a line break).
PAPER = {
    "caption": "Describe this image in 3-4 sentences",
    "distill": "Here is a detailed image description: <caption>. Rewrite it into a much shorter, "
    "vivid, and visually rich sentence (one or two sentences) that captures only the "
    "most essential elements and atmosphere of the scene. Ensure the description is "
    "concise, clear, and optimized for use with a text-to-image generation model",
    "understanding": "Describe the image in detail. Then reason its spatial distribution and "
    "estimate its camera parameters (roll, pitch, and field-of-view)",
    "understanding_thinking": "Reason the spatial distribution of this image in a thinking mode, "
    "and then estimate its camera parameters (roll, pitch, and "
    "field-of-view)",
    "reasoning_merge": "Given a scene description and corresponding camera parameters, merge "
    "them into a coherent prompt and generate an accurate visualization that "
    "highlights visual cues for spatial reasoning",
    "spatial_imagination": "Given the initial view and the camera parameters of the target view "
    "with the deviation yaw angle, how would you describe the target "
    "image to build a replica of the scene?",
    "photographic_guidance": "Estimate the camera parameters (roll, pitch, and field-of-view) of "
    "this image. And then predict the deviation camera yaw angle and "
    "pitch angle of the target view with high photographic aesthetics.",
    "chat_generation": "User: Generate an image: <caption>\n Assistant:",
    "chat_understanding": "User: <image><question>\n Assistant:",
    "chat_cross_view_generation": "User: Generate a target image given an initial view: "
    "<image><caption>\n Assistant:",
    "chat_text": "User: <caption><question>\n Assistant:",
}
# each template rendered with the paper's placeholders: the paper's words, plus (where noted)
# the final period Puffin's released code gives a question and the text around a question
RENDERED = {
    "caption": ({}, PAPER["caption"]),
    "distill": ({"caption": "<caption>"}, PAPER["distill"]),
    "understanding": ({}, PAPER["understanding"] + "."),
    "understanding_thinking": ({}, PAPER["understanding_thinking"] + "."),
    "reasoning_merge": (
        {"description": "<description>", "camera": "<camera>"},
        f"<description> <camera> {PAPER['reasoning_merge']}.",
    ),
    "spatial_imagination": ({"camera": "<camera>"}, f"{PAPER['spatial_imagination']} <camera>"),
    "photographic_guidance": ({}, PAPER["photographic_guidance"]),
    "chat_generation": ({"prompt": "<caption>"}, PAPER["chat_generation"]),
    "chat_understanding": ({"prompt": "<question>"}, PAPER["chat_understanding"]),
    "chat_cross_view_generation": ({"prompt": "<caption>"}, PAPER["chat_cross_view_generation"]),
    "chat_text": ({"prompt": "<caption><question>"}, PAPER["chat_text"]),
}
RELEASE = {"generation", "cross_view_generation"}  # formats of Puffin's released code
OWN = {
    "reasoning",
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
    assert {n for n in EXPECTED if load_prompt(n).wording == "paper"} == set(PAPER)
    assert {n for n in EXPECTED if load_prompt(n).wording == "release"} == RELEASE
    assert {n for n in EXPECTED if load_prompt(n).wording == "own"} == OWN


@pytest.mark.parametrize("name", sorted(RENDERED))
def test_every_paper_wording_is_used_word_for_word(name):
    variables, expected = RENDERED[name]
    assert load_prompt(name).render(**variables) == expected


@pytest.mark.skipif(not REFERENCE.is_dir(), reason="the paper's LaTeX is not here")
def test_the_pinned_wordings_are_the_papers():
    latex = " ".join(p.read_text() for p in REFERENCE.glob("*.txt"))
    latex = " ".join(latex.replace("\\textbackslash n", "\0").split()).replace("\0", "\n")
    for name, words in PAPER.items():
        assert words in latex, name


def test_a_template_that_does_not_say_where_its_wording_comes_from_is_refused(
    tmp_path, monkeypatch
):
    (tmp_path / "caption.j2").write_text("{#- A caption prompt. Variables: none. -#}\nDescribe.")
    monkeypatch.setenv(PROMPTS_ENV, str(tmp_path))
    with pytest.raises(ValueError, match="Wording: "):
        load_prompt("caption")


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
    (tmp_path / "caption.j2").write_text("{#- Wording: puffin4m's own. -#}\nDescribe this image.")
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
    assert merge.prompt.startswith(f"A hall. {CAMERA} Given a scene description")
    assert merge.answer == "The horizon tilts." and merge.missing == ()
    assert all(t.template_hash == load_prompt(t.template).hash for t in found.values())
    assert all(t.chat_template_hash == load_prompt(t.chat_template).hash for t in found.values())


def test_each_text_is_given_in_the_papers_chat_template():
    found = single_view_texts(LABEL, {"distill": "A hall.", "reasoning": "The horizon tilts."})
    assert found["generation"].chat == f"User: Generate an image: A hall. {CAMERA}\n Assistant:"
    assert found["understanding"].chat == (
        f"User: <image>{found['understanding'].prompt}\n Assistant:"
    )
    assert found["reasoning_merge"].chat == f"User: {found['reasoning_merge'].prompt}\n Assistant:"
    cross = cross_view_texts(dict(LABEL, yaw=0.0), LABEL, {"caption": "A door."})
    assert cross["world_exploration"].chat == (
        "User: Generate a target image given an initial view: <image>"
        f"{cross['world_exploration'].prompt}\n Assistant:"
    )
    assert cross["spatial_imagination"].chat.startswith("User: <image>Given the initial view")
    (guidance,) = photography_texts(LABEL, LABEL).values()
    assert guidance.chat == f"User: <image>{guidance.prompt}\n Assistant:"
    assert single_view_texts(LABEL, {})["generation"].chat is None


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

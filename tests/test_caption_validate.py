"""Answer checks: what a model says is kept only when it is complete, not a refusal, and (for
reasoning) names the right term of every parameter in order."""

import pytest

from puffin4m.geometry.terms import load_vocabulary
from puffin4m.text.passes import PASSES, judge
from puffin4m.text.validate import reasoning_problem, reasoning_text, term_mentions

VOCABULARY = load_vocabulary("paper")
LABEL = {
    "view_id": "v",
    "roll_term": "small counterclockwise Dutch angle",
    "pitch_term": "near straight-on shot",
    "vfov_term": "ultra wide-angle",
}
EXPECTED = {"roll": LABEL["roll_term"], "pitch": LABEL["pitch_term"], "vfov": LABEL["vfov_term"]}
GOOD = (
    "The horizon rises to the left, a small counter-clockwise Dutch angle. The floor and "
    "ceiling are balanced, as in a near straight-on shot. The room bends at the borders, an "
    "ultra wide-angle view."
)


def response(content, finish_reason="stop", **message):
    return {
        "model": "m",
        "choices": [
            {
                "finish_reason": finish_reason,
                "message": {"role": "assistant", "content": content, **message},
            }
        ],
    }


@pytest.mark.parametrize(
    "answer, reason",
    [
        (response("   "), "empty answer"),
        (response(None), "empty answer"),
        (response("A room with a", "length"), "truncated"),
        (response("I'm sorry, but I can't describe this image."), "refusal"),
        (response("As an AI, I cannot see images."), "refusal"),
        (response(None, refusal="policy"), "refusal"),
        ({"choices": []}, "no choices"),
        ({"error": "x"}, "no choices"),
    ],
)
def test_unusable_answers_are_rejected_with_a_reason(answer, reason):
    verdict = judge(PASSES["caption"], answer, LABEL, VOCABULARY)
    assert verdict.text is None and reason in verdict.reason


def test_a_good_caption_is_kept_stripped():
    verdict = judge(PASSES["caption"], response("  A kitchen.\n"), LABEL, VOCABULARY)
    assert (verdict.text, verdict.reason, verdict.raw) == ("A kitchen.", None, "  A kitchen.\n")


def test_reasoning_is_taken_from_inside_think():
    verdict = judge(PASSES["reasoning"], response(f"<think>\n{GOOD}\n</think>"), LABEL, VOCABULARY)
    assert verdict.reason is None and verdict.text == GOOD
    assert reasoning_text("<think>a <answer>1</answer>") == "a 1"


@pytest.mark.parametrize(
    "text, problem",
    [
        (GOOD, None),
        (
            GOOD.replace("counter-clockwise", "clockwise"),
            "wrong roll term 'small clockwise Dutch angle'",
        ),
        (GOOD.replace("ultra wide-angle", "wide-angle"), "wrong field of view term 'wide-angle'"),
        (GOOD.replace("near straight-on shot", "level view"), "leaves out the pitch term"),
        (
            "The view is a near straight-on shot. It has a small counterclockwise Dutch angle and an "
            "ultra wide angle lens.",
            "not in the order",
        ),
    ],
)
def test_reasoning_must_name_each_term_in_order(text, problem):
    found = reasoning_problem(text, EXPECTED, VOCABULARY)
    assert found == problem if problem is None else problem in found


def test_the_longest_term_wins():
    assert term_mentions("An Ultra Wide-Angle shot", VOCABULARY) == [("vfov", "ultra wide-angle")]

"""Checks of what a model answers: nothing empty, truncated, refused or wrong reaches a shard.

Each check returns a reason (a short sentence) or None; a rejected answer is retried within the
attempt cap, then recorded as failed with its reason and its raw text.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache

from puffin4m.geometry.terms import PARAMETERS, Vocabulary

_REFUSAL = re.compile(
    r"^\W*(i'?m sorry|i am sorry|sorry, (but )?i|i can(no|')t|i am (not able|unable)|"
    r"i'?m (not able|unable)|as an ai\b|i (will not|won'?t) )",
    re.I,
)
_THINK = re.compile(r"<think>(.*?)(?:</think>|$)", re.S | re.I)
_TAG = re.compile(r"</?(think|answer)>", re.I)
PARAMETER_NAMES = {"roll": "roll", "pitch": "pitch", "vfov": "field of view"}


@dataclass(frozen=True)
class Answer:
    """The first choice of a chat-completions response."""

    content: str | None
    finish_reason: str | None
    refusal: str | None
    model: str | None


def answer_of(response: dict) -> Answer:
    """The first choice of a response; ValueError when there is none to read."""
    choices = response.get("choices") if isinstance(response, dict) else None
    if not isinstance(choices, list) or not choices or not isinstance(choices[0], dict):
        raise ValueError("response has no choices")
    message = choices[0].get("message") or {}
    content = message.get("content")
    if isinstance(content, list):  # some servers return content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    return Answer(
        content, choices[0].get("finish_reason"), message.get("refusal"), response.get("model")
    )


def answer_problem(answer: Answer) -> str | None:
    """Why an answer is unusable whatever was asked: empty, truncated or a refusal."""
    if answer.refusal:
        return f"refusal: {answer.refusal.strip()[:80]!r}"
    if not isinstance(answer.content, str) or not answer.content.strip():
        return "empty answer"
    if answer.finish_reason == "length":
        return "truncated (finish_reason 'length')"
    if _REFUSAL.match(answer.content):
        return f"refusal: {answer.content.strip()[:80]!r}"
    return None


def reasoning_text(content: str) -> str:
    """The reasoning inside <think>...</think> (or the whole text when the tags are missing),
    without any leftover tags."""
    match = _THINK.search(content)
    inner = match.group(1) if match else content
    return " ".join(_TAG.sub(" ", inner).split())


def _normalise(text: str) -> str:
    """Lower case, hyphens and runs of spaces as one space: 'Wide-angle' == 'wide  angle'."""
    return re.sub(r"[\s\-]+", " ", text.lower()).replace("counter clockwise", "counterclockwise")


@cache
def _term_finder(terms: tuple[tuple[str, str], ...]) -> tuple[re.Pattern, dict]:
    """A pattern matching any of the (parameter, term) pairs, longest first, and the pair of
    each normalised term."""
    owner = {_normalise(t): (p, t) for p, t in terms}
    alternatives = "|".join(re.escape(t) for t in sorted(owner, key=len, reverse=True))
    return re.compile(rf"\b({alternatives})\b"), owner


def term_mentions(text: str, vocabulary: Vocabulary) -> list[tuple[str, str]]:
    """(parameter, term) of every photographic term in the text, in reading order; the longest
    term wins where one contains another ('ultra wide-angle' is not also 'wide-angle')."""
    pattern, owner = _term_finder(tuple((p, t) for p in PARAMETERS for t in vocabulary.words(p)))
    return [owner[m.group(1)] for m in pattern.finditer(_normalise(text))]


def reasoning_problem(text: str, expected: dict[str, str], vocabulary: Vocabulary) -> str | None:
    """Why a reasoning text does not tie each parameter to its term, in the order roll, pitch,
    field of view: a term missing, a wrong term named, or the order changed."""
    mentions = term_mentions(text, vocabulary)
    for parameter in PARAMETERS:
        named = {t for p, t in mentions if p == parameter}
        wrong = sorted(named - {expected[parameter]})
        if wrong:
            return (
                f"names the wrong {PARAMETER_NAMES[parameter]} term {wrong[0]!r} "
                f"(expected {expected[parameter]!r})"
            )
        if not named:
            return f"leaves out the {PARAMETER_NAMES[parameter]} term {expected[parameter]!r}"
    first = [
        next(i for i, (p, _) in enumerate(mentions) if p == parameter) for parameter in PARAMETERS
    ]
    if first != sorted(first):
        return "terms not in the order roll, pitch, field of view"
    return None

"""What is asked of the model for each view: the caption, distill and reasoning passes of the
caption stage, and the four scoring passes of the aesthetic stage.

- caption: the crop and `prompts/caption.j2`; the answer is the scene caption.
- distill: text only, `prompts/distill.j2` with the caption pass's text; one or two sentences.
- reasoning: the crop and `prompts/reasoning.j2` with the view's three photographic terms; the
  answer is reasoning inside <think>, which must name each term, in the order roll, pitch, FoV.
- viewpoint_creativity, subject_emphasis, compositional_balance, spatial_harmonisation: the
  crop and `prompts/aesthetic_<criterion>.j2`; the answer must hold one integer score from 1 to
  10 (`parse_score`), kept as that integer's text.

`build_request` makes the request of one view; its `check` turns a response into the text to
keep, or the reason to reject it. A view's request ends as a `Result` (its cache record, or
why there is none), or the view is `Skipped` (its request could not be built).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from puffin4m.geometry.terms import PARAMETERS, Vocabulary
from puffin4m.text import validate
from puffin4m.text.prompts import load_prompt
from puffin4m.vlm.requests import chat_data, data_key

CRITERIA = (
    "viewpoint_creativity",
    "subject_emphasis",
    "compositional_balance",
    "spatial_harmonisation",
)
LOWEST, HIGHEST = 1, 10
_OUT_OF_TEN = re.compile(r"\s*(?:/|out\s+of)\s*10\b", re.I)
_NUMBER = re.compile(r"\d+(?:[.,]\d+)?")


def parse_score(text: str) -> int | None:
    """The score of an answer: its one integer from 1 to 10 ('7', 'Score: 7.', '7/10',
    '7 out of 10'); None when it holds no number, a fraction, a number out of range or several
    numbers (the answer is then rejected and asked again)."""
    numbers = _NUMBER.findall(_OUT_OF_TEN.sub(" ", text))
    if len(numbers) != 1 or not numbers[0].isdigit():
        return None
    score = int(numbers[0])
    return score if LOWEST <= score <= HIGHEST else None


@dataclass(frozen=True)
class Pass:
    name: str
    sends_image: bool
    input_pass: str | None  # the earlier pass whose text this one takes as input
    template_prefix: str = ""  # the template is prompts/<template_prefix><name>.j2

    @property
    def template(self) -> str:
        return self.template_prefix + self.name


CAPTION_PASSES = (
    Pass("caption", True, None),
    Pass("distill", False, "caption"),
    Pass("reasoning", True, None),
)
SCORING_PASSES = tuple(Pass(criterion, True, None, "aesthetic_") for criterion in CRITERIA)
PASSES = {p.name: p for p in CAPTION_PASSES + SCORING_PASSES}
PASS_ORDER = tuple(p.name for p in CAPTION_PASSES)  # each after the pass it takes input from


@dataclass(frozen=True)
class Verdict:
    """A response judged: `text` when accepted, else `reason`; `raw` is the answer as given."""

    text: str | None
    reason: str | None
    raw: str | None = None
    finish_reason: str | None = None
    model: str | None = None


@dataclass(frozen=True)
class Request:
    """One pass's request for one view: the body as sent (canonical JSON), its key, and the
    check its answers must pass."""

    view_id: str
    pass_name: str
    model: str
    data: bytes
    key: str
    template_hash: str
    check: Callable[[dict], Verdict]

    @property
    def body(self) -> dict:
        return json.loads(self.data)


@dataclass(frozen=True)
class Result:
    """Where one view's request ended: its cache record, or its status and the reason there is
    no record (`failed`: errors up to the attempt cap; `pending`: not answered yet)."""

    view_id: str
    pass_name: str
    key: str
    template_hash: str
    record: dict | None
    reason: str | None
    cached: bool  # no request was sent for this view in this run
    status_without_record: str = "failed"
    attempts_without_record: int = 0

    @property
    def status(self) -> str:
        return self.record["status"] if self.record else self.status_without_record

    @property
    def attempts(self) -> int:
        return self.record["attempts"] if self.record else self.attempts_without_record


@dataclass(frozen=True)
class Skipped:
    """A view whose request could not be built: its crop is unreadable (failed) or its input
    text is missing (failed or pending, as that input is)."""

    view_id: str
    pass_name: str
    status: str
    reason: str


def result_of(
    request: Request,
    record: dict | None,
    reason: str | None = None,
    cached: bool = True,
    status: str = "failed",
    attempts: int = 0,
) -> Result:
    return Result(
        request.view_id,
        request.pass_name,
        request.key,
        request.template_hash,
        record,
        reason,
        cached,
        status,
        attempts,
    )


def _variables(pass_: Pass, label: Mapping, input_text: str | None) -> dict:
    if pass_.name == "distill":
        return {"caption": input_text}
    if pass_.name == "reasoning":
        return {f"{p}_term": label[f"{p}_term"] for p in PARAMETERS}
    return {}


def judge(pass_: Pass, response: dict, label: Mapping, vocabulary: Vocabulary) -> Verdict:
    """Accept or reject one response to a pass's request about the view `label`."""
    try:
        answer = validate.answer_of(response)
    except ValueError as error:
        return Verdict(None, str(error))
    keep = dict(raw=answer.content, finish_reason=answer.finish_reason, model=answer.model)
    problem = validate.answer_problem(answer)
    if problem:
        return Verdict(None, problem, **keep)
    text = answer.content.strip()
    if pass_.name == "reasoning":
        text = validate.reasoning_text(text)
        expected = {p: label[f"{p}_term"] for p in PARAMETERS}
        problem = validate.reasoning_problem(text, expected, vocabulary)
    elif pass_ in SCORING_PASSES:
        score = parse_score(text)
        problem = None if score is not None else "no single integer score from 1 to 10"
        text = str(score)
    return Verdict(None, problem, **keep) if problem else Verdict(text, None, **keep)


def build_request(
    pass_: Pass,
    label: Mapping,
    image: Path | None,
    model: str,
    params: dict,
    vocabulary: Vocabulary,
    input_text: str | None = None,
    prompts: str | Path | None = None,
) -> Request:
    """The request of one pass for one view (`image`: the crop, for passes that send it)."""
    prompt = load_prompt(pass_.template, prompts)
    text = prompt.render(**_variables(pass_, label, input_text))
    data = chat_data(model, text, params, image if pass_.sends_image else None)

    def check(response: dict) -> Verdict:
        return judge(pass_, response, label, vocabulary)

    return Request(label["view_id"], pass_.name, model, data, data_key(data), prompt.hash, check)

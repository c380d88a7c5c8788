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

import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from puffin4m.engine.config import AestheticConfig, CaptionConfig
from puffin4m.geometry.terms import PARAMETERS, Vocabulary
from puffin4m.text import validate
from puffin4m.text.prompts import load_prompt
from puffin4m.vlm.answers import as_input
from puffin4m.vlm.cache import ResponseCache
from puffin4m.vlm.requests import Request, Skipped, Verdict, chat_data, data_key

CRITERIA = (
    "viewpoint_creativity",
    "subject_emphasis",
    "compositional_balance",
    "spatial_harmonisation",
)
LOWEST, HIGHEST = 1, 10
# the scorer of photography groups without a model (puffin4m.stages.aesthetic), and what its
# labels measure, said wherever they are used
OFFLINE_SCORER = "offline:image-statistics-v1"
OFFLINE_MEASURES = (
    "image statistics (grey-histogram entropy, centred edge energy, edge balance, camera "
    "levelness), not aesthetics"
)


def scorer_measures(scorer: str) -> str:
    """What a scorer's photographic-guidance labels measure."""
    if scorer == OFFLINE_SCORER:
        return OFFLINE_MEASURES
    return f"aesthetic scores by the vision-language model {scorer}"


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


@dataclass(frozen=True)
class ViewRequests:
    """Builds the request of any pass for any view of one output folder."""

    render_folder: Path
    settings: CaptionConfig | AestheticConfig
    models: Mapping[str, str]
    vocabulary: Vocabulary
    prompts: Path | None

    def input_pass(self, pass_name: str) -> str | None:
        return PASSES[pass_name].input_pass

    def build(self, pass_name: str, label: dict, input_text: str | None = None) -> Request:
        return build_request(
            PASSES[pass_name],
            label,
            self.render_folder / label["file"],
            self.models[pass_name],
            self.settings.params(pass_name),
            self.vocabulary,
            input_text,
            self.prompts,
        )

    def item(self, pass_name: str, label: dict, given: dict | None = None) -> Request | Skipped:
        """The request of one pass for one view, or Skipped: the crop is unreadable, or the
        pass's input (`given`: the input pass's record, or its status and reason) is not ok."""
        input_pass = PASSES[pass_name].input_pass
        if input_pass is not None and (given is None or given["status"] != "ok"):
            return Skipped(
                label["view_id"],
                pass_name,
                given["status"] if given else "pending",
                f"needs the {input_pass} pass: " + (given["reason"] if given else "no answer yet"),
            )
        try:
            return self.build(pass_name, label, given["text"] if input_pass else None)
        except OSError as error:
            return Skipped(label["view_id"], pass_name, "failed", f"cannot read the crop: {error}")

    def input_of(self, pass_name: str, label: dict, cache: ResponseCache) -> dict | None:
        """The cache record of a pass's input for one view (None: not answered)."""
        item = self.item(PASSES[pass_name].input_pass, label)
        return as_input(item) if isinstance(item, Skipped) else cache.get(item.key)

    def items(
        self, pass_name: str, labels: Sequence[dict], cache: ResponseCache
    ) -> Iterator[Request | Skipped]:
        """The item of every view, built lazily, inputs taken from the cache."""
        for label in labels:
            given = self.input_of(pass_name, label, cache) if PASSES[pass_name].input_pass else None
            yield self.item(pass_name, label, given)

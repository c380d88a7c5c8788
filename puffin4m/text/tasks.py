"""The training texts of each Puffin task for one sample: its prompt and its answer.

Pure functions of label rows (OUT/render/labels.parquet), a view's captions (pass name -> text,
only the passes that succeeded: `Layout.captions`) and the prompt templates.
Numbers are in the formats of docs/conventions.md (`text.formats`). A text that needs a caption the
view does not have is None, and its task names the missing pass: nothing is invented.

| task                   | image input  | prompt                                   | answer                  |
|------------------------|--------------|------------------------------------------|-------------------------|
| generation             |              | description + camera sentence            | the view (image)        |
| understanding          | the view     | understanding.j2                         | description + camera    |
| understanding_thinking | the view     | understanding_thinking.j2                | thinking answer         |
| reasoning_merge        |              | merge instruction + description + camera | reasoning               |
| world_exploration      | initial view | description (if any) + cross-view target | target view (image)     |
| spatial_imagination    | initial view | instruction + cross-view target          | target description      |
| photographic_guidance  | initial view | photographic_guidance.j2                 | camera + yaw/pitch turn |

The description is the distilled caption, or the caption when no distilled one exists.

Each text also comes in the paper's chat template (`chat`: the whole instruction a training
loader tokenizes before the answer; `<image>` stands for the image's tokens):

| chat template              | the paper's form                                     | tasks                   |
|----------------------------|------------------------------------------------------|-------------------------|
| chat_generation            | `User: Generate an image: <caption>\n Assistant:`    | generation              |
| chat_understanding         | `User: <image><question>\n Assistant:`               | understanding (both modes), spatial_imagination, photographic_guidance |
| chat_cross_view_generation | `User: Generate a target image given an initial view: <image><caption>\n Assistant:` | world_exploration |
| chat_text                  | `User: <caption><question>\n Assistant:`             | reasoning_merge         |
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from puffin4m.geometry.camera import row_lens
from puffin4m.text import formats
from puffin4m.text.prompts import load_prompt

DESCRIPTION_PASSES = ("distill", "caption")  # first found is the scene description
CHAT_TEMPLATES = {
    "generation": "chat_generation",
    "understanding": "chat_understanding",
    "understanding_thinking": "chat_understanding",
    "reasoning_merge": "chat_text",
    "world_exploration": "chat_cross_view_generation",
    "spatial_imagination": "chat_understanding",
    "photographic_guidance": "chat_understanding",
}


@dataclass(frozen=True)
class TaskText:
    """A task's prompt and answer for one sample, with the templates they came from.

    `chat` is the prompt in the paper's chat template (None with the prompt); `answer` is None
    when the task's answer is an image, or when a caption it needs is missing; `missing` names
    the caption passes whose absence left a text None, and `sources` the caption passes it was
    made from; `wording` says where the prompt template's words come from (paper, release,
    own)."""

    prompt: str | None
    answer: str | None
    template: str
    template_hash: str
    chat: str | None
    chat_template: str
    chat_template_hash: str
    wording: str
    sources: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()


def description(captions: Mapping[str, str]) -> tuple[str | None, tuple[str, ...]]:
    """(scene description, (pass it came from,)), or (None, ()) without captions."""
    for name in DESCRIPTION_PASSES:
        if captions.get(name):
            return captions[name], (name,)
    return None, ()


def _camera(label: Mapping) -> str:
    """The camera sentence, with the lens sentence for a distorted view."""
    return formats.camera_text(label["roll"], label["pitch"], label["vfov"], **row_lens(label))


def _cross_view(initial: Mapping, target: Mapping) -> str:
    return formats.cross_view_target(
        target["roll"],
        target["pitch"],
        target["vfov"],
        formats.yaw_deviation(initial["yaw"], target["yaw"]),
    )


def chat_text(
    task: str, prompt_text: str | None, prompts: str | Path | None = None
) -> tuple[str | None, str, str]:
    """(the prompt in the task's chat template or None, chat template name, its hash)."""
    chat = load_prompt(CHAT_TEMPLATES[task], prompts)
    rendered = None if prompt_text is None else chat.render(prompt=prompt_text)
    return rendered, chat.name, chat.hash


def _task(
    task: str,
    template: str,
    variables: Mapping | None,
    answer: str | None,
    sources=(),
    missing=(),
    prompts: str | Path | None = None,
) -> TaskText:
    """Render a task's template (None variables: its input is missing, no prompt)."""
    prompt = load_prompt(template, prompts)
    text = None if variables is None else prompt.render(**variables)
    return TaskText(
        text,
        answer,
        template,
        prompt.hash,
        *chat_text(task, text, prompts),
        prompt.wording,
        tuple(sources),
        tuple(missing),
    )


def single_view_texts(
    label: Mapping, captions: Mapping[str, str], prompts: str | Path | None = None
) -> dict[str, TaskText]:
    """Generation, understanding (base and thinking) and the text-to-text reasoning merge."""
    camera = _camera(label)
    scene, scene_source = description(captions)
    reasoning = captions.get("reasoning")
    no_scene = () if scene else ("caption",)
    no_reasoning = () if reasoning else ("reasoning",)
    with_scene = {"description": scene, "camera": camera} if scene else None
    merged = bool(scene and reasoning)  # the merge needs both its input and its answer
    thinking = (
        formats.thinking_answer(reasoning, label["roll"], label["pitch"], label["vfov"])
        if reasoning
        else None
    )
    return {
        "generation": _task(
            "generation", "generation", with_scene, None, scene_source, no_scene, prompts
        ),
        "understanding": _task(
            "understanding",
            "understanding",
            {},
            f"{scene} {camera}" if scene else None,
            scene_source,
            no_scene,
            prompts,
        ),
        "understanding_thinking": _task(
            "understanding_thinking",
            "understanding_thinking",
            {},
            thinking,
            ("reasoning",) if reasoning else (),
            no_reasoning,
            prompts,
        ),
        "reasoning_merge": _task(
            "reasoning_merge",
            "reasoning_merge",
            with_scene if merged else None,
            reasoning if merged else None,
            scene_source + (("reasoning",) if reasoning else ()),
            no_scene + no_reasoning,
            prompts,
        ),
    }


def cross_view_texts(
    initial: Mapping,
    target: Mapping,
    target_captions: Mapping[str, str],
    prompts: str | Path | None = None,
) -> dict[str, TaskText]:
    """World exploration (cross-view generation) and spatial imagination for a pair of views of
    one panorama; the target's captions describe the view to imagine."""
    camera = _cross_view(initial, target)
    scene, scene_source = description(target_captions)
    no_scene = () if scene else ("caption",)
    return {
        "world_exploration": _task(
            "world_exploration",
            "cross_view_generation",
            {"description": scene, "camera": camera},
            None,
            scene_source,
            no_scene,
            prompts,
        ),
        "spatial_imagination": _task(
            "spatial_imagination",
            "spatial_imagination",
            {"camera": camera},
            scene,
            scene_source,
            no_scene,
            prompts,
        ),
    }


def photography_texts(
    initial: Mapping, best: Mapping, prompts: str | Path | None = None
) -> dict[str, TaskText]:
    """Photographic guidance: from the initial view, the yaw and pitch turn to the best view."""
    answer = formats.guidance_answer(
        initial["roll"],
        initial["pitch"],
        initial["vfov"],
        yaw_change=formats.yaw_offset(initial["yaw"], best["yaw"]),
        pitch_change=best["pitch"] - initial["pitch"],
    )
    return {
        "photographic_guidance": _task(
            "photographic_guidance", "photographic_guidance", {}, answer, prompts=prompts
        )
    }

"""What one training sample says: the json member of a shard sample (docs/architecture.md).

The layout is described by `schemas/sample.schema.json`; tests validate built samples against
it. Angles are radians, with degrees beside them for people; the texts are in the formats of
docs/conventions.md; captions are present only when a model made them (never invented).
"""

from __future__ import annotations

import dataclasses
import math

from puffin4m.geometry.camera import row_lens
from puffin4m.text import formats, tasks
from puffin4m.text.passes import scorer_measures
from puffin4m.text.prompts import load_prompt

CAPTION_FIELDS = ("caption", "distill", "reasoning")  # the caption stage's passes


def camera_block(row: dict) -> dict:
    """Camera of a label row: radians, pixels, and the same angles in degrees; its lens when
    the row has the lens columns (a run with lens distortion)."""
    angles = {k: float(row[k]) for k in ("roll", "pitch", "yaw", "vfov")}
    block = {
        **angles,
        "width": int(row["width"]),
        "height": int(row["height"]),
        "focal": float(row["focal"]),
        "cx": row["width"] / 2.0,
        "cy": row["height"] / 2.0,
        "degrees": {k: math.degrees(v) for k, v in angles.items()},
    }
    if "lens" in row:
        block["lens"] = {
            "model": row["lens"],
            "k1": float(row["k1"]),
            "corner_distortion": float(row["corner_distortion"]),
        }
    return block


def caption_block(captions: dict | None) -> dict:
    """The model texts of a view (pass -> text), or all None with status 'absent'."""
    found = {k: (captions or {}).get(k) for k in CAPTION_FIELDS}
    return {**found, "status": "ok" if any(found.values()) else "absent"}


def task_block(task_texts: dict) -> dict:
    """Prompt and answer of each training task, with the template and its hash."""
    return {task: dataclasses.asdict(text) for task, text in task_texts.items()}


def _panorama_block(row: dict, panorama: dict) -> dict:
    return {
        "id": row["pano_id"],
        "source": panorama.get("source"),
        "license": panorama.get("license"),
        "width": panorama.get("width"),
        "height": panorama.get("height"),
    }


def _terms_block(row: dict) -> dict:
    terms = {
        "roll": row["roll_term"],
        "pitch": row["pitch_term"],
        "vfov": row["vfov_term"],
        "vocabulary": row["vocabulary"],
    }
    if "distortion_term" in row:
        terms["distortion"] = row["distortion_term"]
    return terms


def cross_view(row: dict, panorama: dict, captions: dict | None = None) -> dict:
    """The json of a cross-view sample (init.jpg -> jpg): the target camera, the initial
    camera, the yaw deviation, and the target text of docs/conventions.md."""
    initial = {k: row[f"init_{k}"] for k in ("roll", "pitch", "yaw", "vfov")}
    init_focal = row["height"] / (2.0 * math.tan(initial["vfov"] / 2.0))
    return {
        "task": "cross_view",
        "view_id": row["pair_id"],
        "camera": camera_block(row),
        "init_camera": camera_block(
            {**initial, "width": row["width"], "height": row["height"], "focal": init_focal}
        ),
        "yaw_deviation": float(row["yaw_deviation"]),
        "terms": _terms_block(row),
        "panorama": {**_panorama_block(row, panorama), "view_index": int(row["pair_index"])},
        "texts": {
            "camera_sentence": formats.camera_sentence(row["roll"], row["pitch"], row["vfov"]),
            "cross_view_target": formats.cross_view_target(
                row["roll"], row["pitch"], row["vfov"], row["yaw_deviation"]
            ),
            "thinking_answer": None,
        },
        "captions": caption_block(captions),
        "tasks": task_block(tasks.cross_view_texts(initial, row, captions or {})),
    }


def single_view(row: dict, panorama: dict, captions: dict | None = None) -> dict:
    """The json of a single-view sample from its label row and its panorama's ingest row."""
    caption = caption_block(captions)
    camera_text = formats.camera_text(row["roll"], row["pitch"], row["vfov"], **row_lens(row))
    thinking = (
        formats.thinking_answer(caption["reasoning"], row["roll"], row["pitch"], row["vfov"])
        if caption["reasoning"]
        else None
    )
    return {
        "task": "single",
        "view_id": row["view_id"],
        "camera": camera_block(row),
        "terms": _terms_block(row),
        "upsampling_factor": float(row["upsampling_factor"]),
        "panorama": {**_panorama_block(row, panorama), "view_index": int(row["view_index"])},
        "texts": {"camera_sentence": camera_text, "thinking_answer": thinking},
        "captions": caption,
        "tasks": task_block(tasks.single_view_texts(row, captions or {})),
    }


def _guidance_task(row: dict) -> dict:
    """The photographic-guidance task of an aesthetic label row, in the layout of task_block."""
    chat, chat_template, chat_hash = tasks.chat_text("photographic_guidance", row["prompt"])
    return {
        "prompt": row["prompt"],
        "answer": row["answer"],
        "template": row["template"],
        "template_hash": row["template_hash"],
        "chat": chat,
        "chat_template": chat_template,
        "chat_template_hash": chat_hash,
        "wording": load_prompt(row["template"]).wording,
        "sources": [],
        "missing": [],
    }


def photography(row: dict, panorama: dict, captions: dict | None = None) -> dict:
    """The json of a photographic-guidance sample (jpg: the initial view, best.jpg: the view
    the scorer preferred): the initial camera, the pitch and yaw turn to the best view, and the
    guidance prompt and answer. The scorer is named, with what its labels measure, so a
    heuristic is never taken for a model."""
    focal = row["height"] / (2.0 * math.tan(row["vfov"] / 2.0))
    return {
        "task": "photography",
        "view_id": row["group_id"],
        "camera": camera_block({**row, "focal": focal}),
        "guidance": {
            **{
                k: row[k]
                for k in ("pitch_offset", "yaw_offset", "best_member", "initial_is_best", "scorer")
            },
            "measures": scorer_measures(row["scorer"]),
        },
        "terms": _terms_block(row),
        "panorama": {**_panorama_block(row, panorama), "view_index": 0},
        "texts": {
            "camera_sentence": formats.camera_sentence(row["roll"], row["pitch"], row["vfov"]),
            "guidance_answer": row["answer"],
            "thinking_answer": None,
        },
        "captions": caption_block(captions),
        "tasks": {"photographic_guidance": _guidance_task(row)},
    }


def sequence_step_text(step: dict) -> str:
    """A trajectory view's text, in the cross-view style: its camera sentence, then (from the
    second view on) the yaw deviation from the view before it, wrapped to [0, 2 pi)."""
    sentence = formats.camera_sentence(step["roll"], step["pitch"], step["vfov"])
    if step["member"] == 0:
        return sentence
    return formats.cross_view_target(step["roll"], step["pitch"], step["vfov"], step["yaw_step"])


def sequence(row: dict, panorama: dict, captions: dict | None = None) -> dict:
    """The json of a camera-trajectory sample (00.jpg, 01.jpg, ...: its views in order): the
    first view's camera, and per view its absolute camera, its pose relative to the view
    before it and its text."""
    steps = row["steps"]
    return {
        "task": "sequence",
        "view_id": row["sequence_id"],
        "camera": camera_block(steps[0]),
        "terms": _terms_block(steps[0]),
        "panorama": {**_panorama_block(row, panorama), "view_index": 0},
        "texts": {
            "camera_sentence": formats.camera_sentence(row["roll"], row["pitch"], row["vfov"]),
            "thinking_answer": None,
        },
        "captions": caption_block(captions),
        "tasks": {},
        "steps": [
            {
                "member": step["member"],
                "image": f"{step['member']:02d}.jpg",
                "camera": camera_block(step),
                "relative": {
                    "yaw": float(step["yaw_step"]),
                    "pitch": float(step["pitch_step"]),
                    "roll": float(step["roll_step"]),
                    "yaw_deviation": formats.wrap_yaw(step["yaw_step"]),
                    "rotation": [float(v) for v in step["relative_rotation"]],
                },
                "terms": _terms_block(step),
                "text": sequence_step_text(step),
            }
            for step in steps
        ],
    }

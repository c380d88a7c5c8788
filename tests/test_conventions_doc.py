"""docs/conventions.md states the conventions with numbers, example texts, the term table and the
list of templates; these tests recompute each of them with the code, so the page cannot drift
from what puffin4m does."""

from __future__ import annotations

import math
import re
from pathlib import Path

import geocalib_reference as geocalib
import numpy as np

import puffin4m
from puffin4m.geometry.camera import (
    camera_to_world,
    corner_distortion,
    direction_to_equirect,
    equirect_to_direction,
    focal_from_vfov,
    gravity_in_camera,
    k1_from_hat,
    pixel_rays,
)
from puffin4m.geometry.perspective_fields import (
    camera_map,
    horizon_segment,
    latitude_field,
    up_field,
)
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.outputs.samples import sequence_step_text
from puffin4m.text import formats
from puffin4m.text.prompts import load_prompt, prompt_names

DOC = (Path(__file__).resolve().parents[1] / "docs" / "conventions.md").read_text(encoding="utf-8")
PROMPTS = Path(puffin4m.__file__).resolve().parent / "prompts"
# the camera the page works through (degrees and pixels) and the panorama it looks into
REFERENCE_INPUTS = {
    "width": 512,
    "height": 512,
    "vfov_deg": 60,
    "roll_deg": 10,
    "pitch_deg": 20,
    "yaw_deg": 30,
    "pano_width": 2048,
    "pano_height": 1024,
}


def _after(marker: str) -> str:
    """The page's text after the HTML comment that starts with `marker`."""
    start = DOC.find(f"<!-- {marker}")
    assert start >= 0, f"docs/conventions.md has no '<!-- {marker}' marker"
    return DOC[DOC.index("-->", start) + 3 :]


def _fenced_after(marker: str) -> str:
    match = re.match(r"\s*```[a-z]*\n(.*?)\n```", _after(marker), re.S)
    assert match, f"no fenced block right after the {marker!r} marker"
    return match.group(1)


def _table_after(marker: str) -> list[list[str]]:
    """Body rows (header and rule dropped) of the table right after the marker, cells stripped."""
    lines = _after(marker).lstrip("\n").splitlines()
    rows = []
    for line in lines:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
    assert len(rows) > 2, f"no table right after the {marker!r} marker"
    return rows[2:]


def _reference_block() -> dict[str, str]:
    values = {}
    for line in _fenced_after("reference-values").splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        key, value = (part.strip() for part in line.split("=", 1))
        assert key not in values, f"{key} is given twice"
        values[key] = value
    return values


def _text(value) -> str:
    """The page's spelling of a value: 4 decimals, tuples in parentheses, strings as they are."""
    if isinstance(value, str):
        return value
    if isinstance(value, (tuple, list, np.ndarray)):
        return "(" + ", ".join(_text(v) for v in value) + ")"
    text = f"{float(value):.4f}"
    return "0.0000" if text == "-0.0000" else text


def _expected(inputs: dict[str, int]) -> dict[str, object]:
    """Every output of the reference block, computed by the package for the block's inputs."""
    w, h, pano_w, pano_h = (inputs[k] for k in ("width", "height", "pano_width", "pano_height"))
    roll, pitch, yaw, vfov = (
        math.radians(inputs[k]) for k in ("roll_deg", "pitch_deg", "yaw_deg", "vfov_deg")
    )
    focal = float(focal_from_vfov(vfov, h))
    rotation = camera_to_world(roll, pitch, yaw)
    latitude = np.degrees(latitude_field(roll, pitch, vfov, w, h))
    up = up_field(roll, pitch, vfov, w, h)
    stored = camera_map(roll, pitch, vfov, w, h, dtype=np.float32)
    stored16 = camera_map(roll, pitch, vfov, w, h)
    column_0 = equirect_to_direction(0.0, pano_h / 2.0 - 0.5, pano_w, pano_h)

    def terms(vocabulary: str) -> str:
        found = load_vocabulary(vocabulary).terms(roll, pitch, vfov)
        return ", ".join(found[p] for p in ("roll", "pitch", "vfov"))

    return {
        "focal_px": focal,
        "R_row_0": rotation[0],
        "R_row_1": rotation[1],
        "R_row_2": rotation[2],
        "gravity_in_camera": gravity_in_camera(roll, pitch),
        "ray(0, 0)": pixel_rays(w, h, focal)[0, 0],
        "latitude_deg(256, 256)": latitude[256, 256],
        "latitude_deg(256, 0)": latitude[0, 256],
        "latitude_deg(256, 511)": latitude[511, 256],
        "up(256, 256)": up[256, 256],
        "stored_map(256, 256)": stored[:, 256, 256],
        "stored_map_float16(256, 256)": stored16[:, 256, 256].astype(np.float64),
        "horizon": horizon_segment(roll, pitch, vfov, w, h),
        "pano_uv(forward)": direction_to_equirect(np.array([0.0, 0.0, 1.0]), pano_w, pano_h),
        "pano_uv(up)": direction_to_equirect(np.array([0.0, -1.0, 0.0]), pano_w, pano_h),
        "pano_uv(view_centre)": direction_to_equirect(rotation @ [0.0, 0.0, 1.0], pano_w, pano_h),
        "lon_deg(column_0)": math.degrees(math.atan2(column_0[0], column_0[2])),
        "terms(paper)": terms("paper"),
        "terms(content)": terms("content"),
        "up(256, 256)@-roll": up_field(-roll, pitch, vfov, w, h)[256, 256],
        "latitude_deg(256, 0)@-pitch": math.degrees(
            latitude_field(roll, -pitch, vfov, w, h)[0, 256]
        ),
        "latitude_deg(256, 256)@unscaled": math.degrees(stored[2, 256, 256]),
        "half_pixel_deg": math.degrees(0.5 / focal),
        "yaw_deviation(-90)": formats.wrap_yaw(math.radians(-90.0)),
    }


def test_reference_camera_is_the_one_the_page_describes():
    block = _reference_block()
    inputs = {k: int(block[k]) for k in REFERENCE_INPUTS}
    assert inputs == REFERENCE_INPUTS


def test_reference_values_on_the_page_are_what_the_code_computes():
    block = _reference_block()
    expected = _expected({k: int(block[k]) for k in REFERENCE_INPUTS})
    stated = {k: v for k, v in block.items() if k not in REFERENCE_INPUTS}
    assert sorted(stated) == sorted(expected), "the page and this test name different values"
    for key, value in stated.items():
        assert value == _text(expected[key]), (
            f"{key}: the page says {value}, the code {_text(expected[key])}"
        )
    assert stated["latitude_deg(256, 256)"] == "20.0000"  # the principal point sees the pitch


def test_example_texts_on_the_page_are_what_the_formatters_write():
    roll, pitch, vfov = (math.radians(d) for d in (10.0, 20.0, 60.0))
    examples = {
        "camera_sentence": formats.camera_sentence(roll, pitch, vfov),
        "thinking_answer": formats.thinking_answer("The horizon ...", roll, pitch, vfov),
        "cross_view_target": formats.cross_view_target(roll, pitch, vfov, math.pi / 2.0),
        "guidance_answer": formats.guidance_answer(
            0.0,
            math.radians(10.0),
            vfov,
            yaw_change=math.radians(10.0),
            pitch_change=math.radians(-5.0),
        ),
    }
    for name, text in examples.items():
        assert _fenced_after(f"text-example: {name}") == text, name
    assert formats.parse_cross_view_target(_fenced_after("text-example: cross_view_target")) == (
        (0.1745, 0.3491, 1.0472),
        1.5708,
    )


def test_term_table_on_the_page_is_the_paper_vocabulary():
    def interval(b) -> str:
        return f"{'[' if b.lower_closed else '('}{b.lower:g}, {b.upper:g}{']' if b.upper_closed else ')'}"

    vocabulary = load_vocabulary("paper")
    rows = [[p, interval(b), b.term] for p in ("roll", "pitch", "vfov") for b in vocabulary.bins[p]]
    assert _table_after("term-table") == rows


def test_template_table_on_the_page_lists_every_template_and_its_variables():
    listed = {}
    for name, _purpose, variables in _table_after("template-list"):
        names = re.findall(r"`([^`]+)`", variables)
        assert names or variables == "none", f"{name}: variables {variables!r}"
        listed[name.strip("`").removesuffix(".j2")] = frozenset(names)
    assert sorted(listed) == prompt_names(PROMPTS)
    for name, variables in listed.items():
        assert load_prompt(name, PROMPTS).variables == variables, name


def _fenced_values(marker: str) -> dict[str, str]:
    values = {}
    for line in _fenced_after(marker).splitlines():
        key, value = (part.strip() for part in line.split("=", 1))
        values[key] = value
    return values


def test_lens_reference_values_on_the_page_are_what_the_code_computes():
    roll, pitch, vfov = (math.radians(d) for d in (10.0, 20.0, 60.0))
    width = height = 512
    focal = float(focal_from_vfov(vfov, height))
    k1 = float(k1_from_hat(-0.2, focal, height))
    g = gravity_in_camera(roll, pitch)
    expected = {"k1": k1}
    for lens in ("simple_radial", "simple_divisional"):
        args = (roll, pitch, vfov, width, height, lens, k1)
        expected |= {
            f"{lens}: ray(0, 0)": pixel_rays(width, height, focal, lens, k1)[0, 0],
            f"{lens}: corner_distortion": corner_distortion(lens, k1, width, height, focal),
            f"{lens}: latitude_deg(0, 0)": math.degrees(latitude_field(*args)[0, 0]),
            f"{lens}: up(0, 0)": up_field(*args)[0, 0],
            f"{lens}: geocalib_latitude_deg(0, 0)": math.degrees(
                geocalib.get_latitude_field(g, width, height, focal, lens, k1)[0, 0]
            ),
            f"{lens}: geocalib_up(0, 0)": geocalib.get_up_field(g, width, height, focal, lens, k1)[
                0, 0
            ],
        }
    stated = _fenced_values("lens-reference-values")
    assert sorted(stated) == sorted(expected)
    for key, value in stated.items():
        assert value == _text(expected[key]), f"{key}: the page says {value}"


def test_lens_camera_text_on_the_page_is_what_the_formatter_writes():
    roll, pitch, vfov = (math.radians(d) for d in (10.0, 20.0, 60.0))
    text = formats.camera_text(roll, pitch, vfov, "simple_radial", -0.15)
    assert _fenced_after("text-example: lens_camera_text") == text
    assert formats.parse_lens_sentence(text) == ("simple_radial", -0.15)


def test_distortion_term_table_on_the_page_is_the_paper_vocabulary():
    def interval(b) -> str:
        return f"{'[' if b.lower_closed else '('}{b.lower:g}, {b.upper:g}{']' if b.upper_closed else ')'}"

    bins = load_vocabulary("paper").bins["distortion"]
    assert _table_after("distortion-term-table") == [[interval(b), b.term] for b in bins]


def test_sequence_step_text_on_the_page_is_what_the_sample_writes():
    step = {
        "member": 1,
        "roll": 0.0,
        "pitch": math.radians(10.0),
        "vfov": math.radians(60.0),
        "yaw_step": math.radians(15.0),
    }
    assert _fenced_after("text-example: sequence_step") == sequence_step_text(step)

"""Puffin-Und and Puffin-Gen: benchmarks rendered from held-out panoramas only.

Cameras are stratified over the term cells (roll x pitch x vfov terms, 5 x 5 x 4 = 100 with the
paper's vocabulary): every cell gets n // cells samples and n % cells seeded cells one more,
each drawn uniformly inside the cell's bounds clipped to the render sampling ranges. Sample i
goes to the panoramas in a scene-balanced round robin (scene types in turn, then panoramas
within the scene in turn); a view with too many missing pixels, or a panorama that fails to
decode, passes the sample on to the next panorama in that order. What no panorama can fill is
reported per cell as the shortfall.

Layout of DEST (it appears whole, atomically; a build is a pure function of OUT and the seed),
as the released evaluation scripts of Puffin and GeoCalib read it:
  images/<stem>.jpg               the crops (Gen: the reference views, e.g. for FID); nothing
                                  else, as Puffin's understanding script reads every file there
  images.csv                      fname (<stem>.jpg, in images/), roll, pitch, vfov, width,
                                  height (radians): what GeoCalib's benchmark scripts read
  cameras.csv                     the same columns; Und: the same rows as images.csv, read by
                                  Puffin's scorer; Gen: fname <stem>.png, the files Puffin's
                                  generation script writes, which its scorer reads from there
  caption/caption_src/<stem>.json Gen only: {"caption": ..., "caption_absent": ..., ...}:
                                  the caption of the panorama's captioned view nearest in
                                  direction (if inside the view), then the camera sentence
  camera/<stem>.pt                Gen only: the camera map as Puffin's generation script loads
                                  it: a float32 (3, h, w) torch tensor (up_x, up_y, latitude) in
                                  radians, unscaled (the script divides by pi/2); needs torch,
                                  the `puffin` extra
  benchmark.json                  cells requested and filled, shortfall, failures, provenance
Puffin's generation script pairs caption_src/*.json and camera/*.pt by sorted name: the stems
are zero-padded numbers, so both sort alike.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from puffin4m.engine import tables
from puffin4m.engine.atomic import atomic_directory
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.layout import Layout
from puffin4m.geometry.camera import Camera
from puffin4m.geometry.perspective_fields import perspective_field
from puffin4m.geometry.terms import PARAMETERS, Vocabulary, load_vocabulary
from puffin4m.imaging.panorama_io import PanoramaError, encode_jpeg, read_panorama
from puffin4m.imaging.renderer import render_views
from puffin4m.outputs.puffin import require_torch, tensor_file
from puffin4m.stages import render as render_stage
from puffin4m.text import formats

CAMERA_COLUMNS = ("fname", "roll", "pitch", "vfov", "width", "height")
GENERATED_SUFFIX = ".png"  # what Puffin's generation script saves each generated image as
DEFAULT_COUNTS = {"und": 1000, "gen": 650}  # the paper's benchmark sizes
TITLES = {"und": "Puffin-Und", "gen": "Puffin-Gen"}
MAX_ATTEMPTS = 8  # panoramas tried per sample before it counts as shortfall
SCENE_COLUMN = "scene"  # ingest metadata column the samples are balanced over, when present
CAPTION_PASSES = ("distill", "caption")  # caption passes a Gen prompt takes, by preference


@dataclass(frozen=True)
class Cell:
    """One term cell: its terms and its sampling bounds in radians (low, high) per parameter."""

    index: int
    terms: tuple[str, str, str]  # roll, pitch, vfov
    bounds: tuple[tuple[float, float], ...]

    @property
    def empty(self) -> bool:
        """The cell lies outside the sampling ranges."""
        return any(low >= high for low, high in self.bounds)


@dataclass(frozen=True)
class Sample:
    stem: str
    cell: Cell
    camera: Camera


def term_cells(vocabulary: Vocabulary, ranges: dict[str, tuple[float, float]]) -> list[Cell]:
    """Every combination of roll, pitch and vfov bins, bounds clipped to the sampling ranges."""
    per_parameter = []
    for name in PARAMETERS:
        low, high = ranges[name]
        per_parameter.append(
            [
                (b.term, (max(math.radians(b.lower), low), min(math.radians(b.upper), high)))
                for b in vocabulary.bins[name]
            ]
        )
    return [
        Cell(index, tuple(term for term, _ in combo), tuple(bound for _, bound in combo))
        for index, combo in enumerate(itertools.product(*per_parameter))
    ]


def cell_counts(total: int, cells: int, rng: np.random.Generator) -> np.ndarray:
    """total // cells per cell, and one more in total % cells cells chosen by rng."""
    counts = np.full(cells, total // cells)
    counts[rng.permutation(cells)[: total % cells]] += 1
    return counts


def plan_samples(
    cells: list[Cell],
    counts: np.ndarray,
    width: int,
    height: int,
    yaw_range: tuple[float, float],
    rng: np.random.Generator,
) -> list[Sample]:
    """counts[i] cameras uniform inside cell i, in cell order; empty cells get none."""
    digits = max(4, len(str(int(counts.sum()) - 1)))
    samples = []
    for cell, count in zip(cells, counts):
        if cell.empty:
            continue
        roll, pitch, vfov = (rng.uniform(low, high, count) for low, high in cell.bounds)
        yaw = rng.uniform(*yaw_range, count) % (2.0 * math.pi)
        for k in range(count):
            stem = f"{len(samples):0{digits}d}"
            camera = Camera(
                float(roll[k]), float(pitch[k]), float(yaw[k]), float(vfov[k]), width, height
            )
            samples.append(Sample(stem, cell, camera))
    return samples


def scene_rotation(pano_scenes: dict[str, str], rng: np.random.Generator) -> list[list[str]]:
    """Panoramas grouped by scene type (sorted), each group in a seeded order."""
    groups: dict[str, list[str]] = {}
    for pano_id in sorted(pano_scenes):
        groups.setdefault(pano_scenes[pano_id], []).append(pano_id)
    return [[group[i] for i in rng.permutation(len(group))] for _, group in sorted(groups.items())]


def candidate(rotation: list[list[str]], position: int) -> str:
    """The panorama at a position of the scene-balanced round robin."""
    scene = rotation[position % len(rotation)]
    return scene[(position // len(rotation)) % len(scene)]


def nearest_caption(
    camera: Camera, captioned: list[tuple[str, Camera, str]]
) -> tuple[str, str] | None:
    """(view id, caption) of the captioned view whose optical axis is nearest the camera's,
    if that axis lies inside the camera's vertical field of view; else None."""
    if not captioned:
        return None
    axes = np.stack([view.rotation[:, 2] for _, view, _ in captioned])
    angles = np.arccos(np.clip(axes @ camera.rotation[:, 2], -1.0, 1.0))
    best = int(np.argmin(angles))
    if angles[best] > camera.vfov / 2.0:
        return None
    return captioned[best][0], captioned[best][2]


def caption_document(camera: Camera, caption: tuple[str, str] | None) -> dict:
    """The caption_src JSON of one Gen sample: scene caption (when known) + camera sentence."""
    sentence = formats.camera_sentence(camera.roll, camera.pitch, camera.vfov)
    return {
        "caption": sentence if caption is None else f"{caption[1].strip()} {sentence}",
        "caption_absent": caption is None,
        "caption_source": None if caption is None else caption[0],
        "width": camera.width,
        "height": camera.height,
    }


# ---- I/O edge: reading OUT, rendering, writing DEST -------------------------------------------


def heldout_scenes(layout: Layout) -> dict[str, str]:
    """Held-out usable panoramas -> scene type ('' when the ingest table has no scene column)."""
    heldout = layout.heldout_ids()
    table = layout.ingest_table().filter(pc.field("status") == "ok")
    ids = table["pano_id"].to_pylist()
    scenes = (
        table[SCENE_COLUMN].to_pylist() if SCENE_COLUMN in table.schema.names else [""] * len(ids)
    )
    return {pano_id: scene or "" for pano_id, scene in zip(ids, scenes) if pano_id in heldout}


def captioned_views(layout: Layout) -> dict[str, list[tuple[str, Camera, str]]]:
    """Per panorama, its rendered views with an ok caption (the distilled one when there is
    one, as Puffin's generation prompts are); {} before the caption stage has run."""
    captions = layout.captions()
    if not captions:
        return {}
    labels = tables.read_table(layout.render_table("labels"))
    views: dict[str, list[tuple[str, Camera, str]]] = {}
    for row in labels.to_pylist():
        texts = captions.get(row["view_id"], {})
        text = next((texts[name] for name in CAPTION_PASSES if texts.get(name)), None)
        if text:
            entry = (row["view_id"], render_stage.camera_from_label(row), text)
            views.setdefault(row["pano_id"], []).append(entry)
    return views


def _fill(
    samples: list[Sample],
    rotation: list[list[str]],
    paths: dict[str, str],
    alignments: dict[str, np.ndarray] | None,
    config: PipelineConfig,
    write: Callable[[Sample, str, np.ndarray], None],
) -> tuple[dict[str, str], list[str]]:
    """Render every sample from its round-robin panorama (through its R_align, as the render
    stage does, when alignments are given), passing it on when the view or the panorama is
    unusable; returns {stem: pano_id} of the written samples and the reasons."""
    placed, reasons, broken = {}, [], set()
    pending = list(range(len(samples)))
    attempts = min(MAX_ATTEMPTS, len(paths))
    for attempt in range(attempts):
        groups: dict[str, list[int]] = {}
        for i in pending:
            pano_id = candidate(rotation, i + attempt)
            groups.setdefault(pano_id, []).append(i)
        pending = []
        for pano_id, members in sorted(groups.items()):
            if pano_id in broken:
                pending += members
                continue
            if alignments is not None and pano_id not in alignments:
                broken.add(pano_id)
                reasons.append(f"{paths[pano_id]}: not aligned (align policy skip)")
                pending += members
                continue
            try:
                pano = read_panorama(paths[pano_id], config.limits, config.tonemap)
            except PanoramaError as error:
                broken.add(pano_id)
                reasons.append(str(error))
                pending += members
                continue
            views = render_views(
                render_stage.panorama_image(pano),
                [samples[i].camera for i in members],
                None if alignments is None else alignments[pano_id],
            )
            for i, view in zip(members, views):
                missing = render_stage.invalid_fraction(view)
                if missing > config.render.max_invalid_fraction:
                    reasons.append(
                        f"{pano_id}: sample {samples[i].stem} has {missing:.1%} missing pixels"
                    )
                    pending.append(i)
                else:
                    write(samples[i], pano_id, np.ascontiguousarray(view[..., :3]))
                    placed[samples[i].stem] = pano_id
        pending.sort()
    return placed, reasons


def _cell_report(
    cells: list[Cell], samples: list[Sample], requested: np.ndarray, placed: dict[str, str]
) -> list[dict]:
    filled = np.zeros(len(cells), int)
    for sample in samples:
        filled[sample.cell.index] += sample.stem in placed
    return [
        {
            "cell": cell.index,
            "roll": cell.terms[0],
            "pitch": cell.terms[1],
            "vfov": cell.terms[2],
            "bounds_deg": [[round(math.degrees(v), 6) for v in b] for b in cell.bounds],
            "requested": int(requested[cell.index]),
            "filled": int(filled[cell.index]),
        }
        for cell in cells
    ]


def _write_image(folder: Path, sample: Sample, rgb: np.ndarray, quality: int) -> None:
    (folder / "images" / f"{sample.stem}.jpg").write_bytes(encode_jpeg(rgb, quality))


def _write_generation_inputs(
    folder: Path, sample: Sample, caption: tuple[str, str] | None
) -> str | None:
    """Caption JSON and camera map of one Gen sample; returns the caption's source view."""
    camera = sample.camera
    document = caption_document(camera, caption)
    (folder / "caption" / "caption_src" / f"{sample.stem}.json").write_text(
        json.dumps(document, indent=2) + "\n"
    )
    field = perspective_field(camera.roll, camera.pitch, camera.vfov, camera.width, camera.height)
    (folder / "camera" / f"{sample.stem}.pt").write_bytes(tensor_file(field))
    return document["caption_source"]


def _write_cameras_csv(path: Path, samples: list[Sample], suffix: str) -> None:
    """fname (<stem><suffix>) and camera of every sample, radians."""
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CAMERA_COLUMNS)
        for sample in samples:
            c = sample.camera
            writer.writerow([f"{sample.stem}{suffix}", c.roll, c.pitch, c.vfov, c.width, c.height])


def build(out: str | Path, dest: str | Path, kind: str, total: int, config: PipelineConfig) -> dict:
    """Build Puffin-Und (kind 'und') or Puffin-Gen ('gen') with `total` samples into DEST."""
    out, dest = Path(out), Path(dest)
    if kind == "gen":
        require_torch("bench build-gen")
    settings = config.render
    vocabulary = load_vocabulary(settings.vocabulary)
    cells = term_cells(vocabulary, settings.ranges)
    rng = np.random.default_rng([config.seed, int.from_bytes(f"bench-{kind}".encode(), "little")])
    requested = cell_counts(total, len(cells), rng)
    samples = plan_samples(
        cells, requested, settings.width, settings.height, settings.ranges["yaw"], rng
    )
    layout = Layout(out)
    scenes = heldout_scenes(layout)
    rotation = scene_rotation(scenes, rng)
    paths = {item.pano_id: item.path for item in layout.panoramas() if item.pano_id in scenes}
    captions = captioned_views(layout) if kind == "gen" else {}
    alignments = layout.rotations(config.align.policy) if layout.alignments_table.exists() else None
    provenance: dict[str, dict] = {}

    with atomic_directory(dest) as folder:
        subfolders = ["images"] + (["caption/caption_src", "camera"] if kind == "gen" else [])
        for name in subfolders:
            (folder / name).mkdir(parents=True)

        def write(sample: Sample, pano_id: str, rgb: np.ndarray) -> None:
            _write_image(folder, sample, rgb, settings.jpeg_quality)
            provenance[sample.stem] = {"pano_id": pano_id, "yaw": sample.camera.yaw}
            if kind == "gen":
                caption = nearest_caption(sample.camera, captions.get(pano_id, []))
                provenance[sample.stem]["caption_source"] = _write_generation_inputs(
                    folder, sample, caption
                )

        placed, reasons = (
            _fill(samples, rotation, paths, alignments, config, write)
            if paths
            else ({}, ["no held-out panoramas: raise split.heldout_fraction"])
        )
        written = [s for s in samples if s.stem in placed]
        _write_cameras_csv(folder / "images.csv", written, ".jpg")
        generated = GENERATED_SUFFIX if kind == "gen" else ".jpg"
        _write_cameras_csv(folder / "cameras.csv", written, generated)
        report = {
            "benchmark": TITLES[kind],
            "seed": config.seed,
            "vocabulary": vocabulary.name,
            "requested": total,
            "written": len(written),
            "shortfall": total - len(written),
            "heldout_panoramas": len(paths),
            "cells": _cell_report(cells, samples, requested, placed),
            "failures": reasons,
            "samples": [
                {"fname": f"{s.stem}.jpg", "cell": s.cell.index, **provenance[s.stem]}
                for s in written
            ],
        }
        (folder / "benchmark.json").write_text(json.dumps(report, indent=2) + "\n")
    short = [c for c in report["cells"] if c["filled"] < c["requested"]]
    return {
        "benchmark": report["benchmark"],
        "dest": str(dest),
        "written": len(written),
        "shortfall": report["shortfall"],
        "cells_short": len(short),
        "failures": len(reasons),
    }

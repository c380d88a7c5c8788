"""The dataset report: one self-contained HTML page of what an output folder holds.

Counts per stage, failures grouped by reason with examples, the camera distributions against the
configured sampling ranges, the term cells, upsampling factors, alignment tilts and confidences
(when OUT/align exists), caption lengths and validation outcomes (when OUT/caption exists), and
the contact sheets. Plots are matplotlib figures (Agg) and every image is a data URI, so the page
is one file that loads with no network access. The page is `data/templates/report.html.j2`.
"""

from __future__ import annotations

import base64
import io
import math
import re
import textwrap
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from importlib.metadata import version
from pathlib import Path

import cv2
import jinja2
import numpy as np

from puffin4m import pipeline
from puffin4m.benchmarks.plots import Figure
from puffin4m.engine import tables
from puffin4m.engine.atomic import write_bytes
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.extras import require
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import reason_kind
from puffin4m.geometry.sampling import k1_hat_range
from puffin4m.geometry.terms import PARAMETERS, Vocabulary, load_vocabulary
from puffin4m.imaging.panorama_io import ToneMap, encode_jpeg, read_linear, tonemap_to_srgb8
from puffin4m.inspect import preview
from puffin4m.outputs import provenance, webdataset
from puffin4m.text.passes import OFFLINE_SCORER

SECTIONS = (
    ("stages", "Stages"),
    ("failures", "Failures"),
    ("cameras", "Camera distributions"),
    ("terms", "Term cells"),
    ("upsampling", "Upsampling factor"),
    ("tonemap", "Tone mapping"),
    ("alignment", "Alignment"),
    ("captions", "Captions"),
    ("guidance", "Photographic guidance"),
    ("provenance", "Provenance"),
    ("previews", "Contact sheets"),
)
ANGLES = ("roll", "pitch", "vfov", "yaw")
EXAMPLES = 3  # examples shown per failure reason
TONEMAP_TILES = 8  # float panoramas shown in the tone mapping section, at most
TONEMAP_TILE = (512, 256)
_TEMPLATES = jinja2.Environment(
    loader=jinja2.PackageLoader("puffin4m", "data/templates"),
    autoescape=True,
    undefined=jinja2.StrictUndefined,
)


# --- images -------------------------------------------------------------------------------------


def png_data_uri(figure: Figure) -> str:
    """A matplotlib figure rendered by Agg as a PNG data URI."""
    buffer = io.BytesIO()
    require("matplotlib.backends.backend_agg", "plotting").FigureCanvasAgg(figure).print_png(buffer)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def jpeg_data_uri(rgb: np.ndarray) -> str:
    """An (h, w, 3) uint8 RGB picture as a JPEG data URI."""
    return "data:image/jpeg;base64," + base64.b64encode(encode_jpeg(rgb, 85)).decode()


# --- expected distributions ---------------------------------------------------------------------


def uniform_shares(lower, upper, low: float, high: float) -> np.ndarray:
    """The share of U[low, high] falling in each interval [lower_i, upper_i) (all of it in the
    interval holding `low` when the range is a single value)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    if high == low:
        return ((lower <= low) & (low < upper)).astype(float)
    return np.clip((np.minimum(upper, high) - np.maximum(lower, low)) / (high - low), 0.0, None)


def _term_bounds(vocabulary: Vocabulary, parameter: str) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (degrees) of a parameter's term bins, the outer ones unbounded."""
    bins = vocabulary.bins[parameter]
    lower = np.array([b.lower for b in bins], float)
    upper = np.array([b.upper for b in bins], float)
    lower[0], upper[-1] = -np.inf, np.inf
    return lower, upper


def expected_term_cells(
    views: int, vocabulary: Vocabulary, ranges_deg: Mapping[str, tuple[float, float]]
) -> np.ndarray:
    """(vfov, roll, pitch) view counts that independent uniform sampling gives on average."""
    share = {p: uniform_shares(*_term_bounds(vocabulary, p), *ranges_deg[p]) for p in PARAMETERS}
    return views * np.einsum("v,r,p->vrp", share["vfov"], share["roll"], share["pitch"])


def term_cell_counts(labels: Iterable[Mapping], vocabulary: Vocabulary) -> np.ndarray:
    """(vfov, roll, pitch) counts of the views' term triples, in the vocabulary's bin order."""
    index = {p: {word: i for i, word in enumerate(vocabulary.words(p))} for p in PARAMETERS}
    counts = np.zeros([len(index[p]) for p in ("vfov", "roll", "pitch")], int)
    for row in labels:
        counts[
            index["vfov"][row["vfov_term"]],
            index["roll"][row["roll_term"]],
            index["pitch"][row["pitch_term"]],
        ] += 1
    return counts


# --- plots --------------------------------------------------------------------------------------


def camera_histograms(
    angles_deg: Mapping[str, np.ndarray], ranges_deg: Mapping[str, tuple[float, float]]
) -> Figure:
    """Roll, pitch, vfov and yaw histograms, each with the counts its configured uniform range
    predicts per bin."""
    figure = Figure(figsize=(14, 3.4), layout="constrained")
    for index, name in enumerate(ANGLES):
        axes = figure.add_subplot(1, len(ANGLES), index + 1)
        values, (low, high) = np.asarray(angles_deg[name]), ranges_deg[name]
        start, stop = min(low, values.min()), max(high, values.max())
        edges = np.linspace(
            start, max(stop, start + 1.0), int(np.clip(np.sqrt(values.size), 8, 36)) + 1
        )
        axes.hist(values, bins=edges, color="#4c78a8", label="views")
        expected = values.size * uniform_shares(edges[:-1], edges[1:], low, high)
        axes.stairs(
            expected, edges, color="#e45756", linewidth=2, label=f"expected, U[{low:g}, {high:g}]"
        )
        axes.set_xlabel(f"{name} (deg)")
        axes.set_ylabel("views")
        axes.set_title(f"{name}: {values.size} views")
        axes.legend(loc="lower center", fontsize=8)
    return figure


def term_heat_maps(counts: np.ndarray, expected: np.ndarray, vocabulary: Vocabulary) -> Figure:
    """One roll x pitch heat map per vfov term, two to a row: views per cell, with the expected
    count below."""
    columns = 2
    rows = math.ceil(counts.shape[0] / columns)
    figure = Figure(figsize=(12, 5.2 * rows), layout="constrained")
    words = {p: [textwrap.fill(w, 18) for w in vocabulary.words(p)] for p in PARAMETERS}
    top = max(int(counts.max()), 1)
    for index, vfov_term in enumerate(vocabulary.words("vfov")):
        axes = figure.add_subplot(rows, columns, index + 1)
        image = axes.imshow(counts[index], cmap="viridis", vmin=0, vmax=top)
        for (r, p), value in np.ndenumerate(counts[index]):
            axes.text(
                p,
                r,
                f"{value}\n({expected[index, r, p]:.1f})",
                ha="center",
                va="center",
                fontsize=8,
                color="white" if value < 0.6 * top else "black",
            )
        axes.set_xticks(range(len(words["pitch"])), words["pitch"], fontsize=7)
        axes.set_yticks(range(len(words["roll"])), words["roll"], fontsize=7)
        axes.set_title(f"{vfov_term}: {int(counts[index].sum())} views", fontsize=10)
        axes.set_xlabel("pitch term")
        axes.set_ylabel("roll term")
    figure.colorbar(image, ax=figure.axes, shrink=0.6, label="views (expected in brackets)")
    return figure


def upsampling_histogram(factors: np.ndarray, threshold: float) -> Figure:
    """Upsampling factors on a log axis, with 1 (below it the crop is magnified) and the
    threshold no view goes below (1 / render.max_magnification) marked."""
    figure = Figure(figsize=(7, 3.4), layout="constrained")
    axes = figure.add_subplot()
    low = min(factors.min(), threshold) if threshold > 0 else factors.min()
    edges = np.geomspace(low * 0.95, factors.max() * 1.05, 31)
    axes.hist(factors, bins=edges, color="#4c78a8")
    axes.set_xscale("log")
    axes.axvline(1.0, color="#e45756", linewidth=2, label="1: below it the crop is magnified")
    if threshold > 0:
        axes.axvline(
            threshold,
            color="#54a24b",
            linewidth=2,
            linestyle="--",
            label=f"{threshold:.3g}: 1 / render.max_magnification, the lowest allowed",
        )
    axes.set_xlabel("panorama pixels per crop pixel at the centre")
    axes.set_ylabel("views")
    axes.set_title(f"median {np.median(factors):.3f}, {np.mean(factors < 1.0):.0%} magnified")
    axes.legend(fontsize=8)
    return figure


def lens_plots(labels: Sequence[Mapping], settings, vocabulary: Vocabulary) -> Figure:
    """Views per lens model (expected from the weights), k1_hat per distorted model against its
    uniform range cut to the model's limits, and views per distortion term."""
    models = settings.lens_models
    figure = Figure(figsize=(5 + 4 * len(models), 3.4), layout="constrained")
    panels = figure.subplots(1, len(models) + 1)
    counts = Counter(row["lens"] for row in labels)
    weights = np.asarray(settings.lens_weights, float)
    expected = len(labels) * weights / weights.sum()
    panels[0].bar(models, [counts[m] for m in models], color="#4c78a8", label="views")
    panels[0].scatter(models, expected, color="#e45756", zorder=3, label="expected")
    panels[0].set_ylabel("views")
    panels[0].legend(fontsize=8, loc="lower right")
    panels[0].tick_params(axis="x", labelsize=7)
    distorted = [m for m in models if m != "pinhole"]
    for axes, model in zip(panels[1 : 1 + len(distorted)], distorted):
        rows = [row for row in labels if row["lens"] == model]
        k1_hats = np.array([row["k1"] * (row["height"] / row["focal"]) ** 2 for row in rows])
        # each view's range: the configured one cut to the limits of its crop size
        ranges = [k1_hat_range(settings, model, row["width"], row["height"]) for row in rows]
        edges = np.linspace(min(r[0] for r in ranges), max(r[1] for r in ranges), 13)
        axes.hist(k1_hats, bins=edges, color="#4c78a8")
        expected = sum(uniform_shares(edges[:-1], edges[1:], *r) for r in ranges)
        axes.stairs(expected, edges, color="#e45756", linewidth=2, label="expected")
        axes.set_xlabel(f"{model}: k1_hat")
        axes.set_title(f"{model}: {len(rows)} views", fontsize=9)
        axes.legend(fontsize=8)
    words = vocabulary.words("distortion")
    terms = Counter(row["distortion_term"] for row in labels)
    panels[-1].barh(
        [textwrap.fill(w, 18) for w in words], [terms[w] for w in words], color="#4c78a8"
    )
    panels[-1].set_xlabel("views")
    panels[-1].tick_params(axis="y", labelsize=7)
    panels[-1].set_title("distortion terms", fontsize=9)
    return figure


def alignment_plots(tilts_deg: np.ndarray, confidences: Mapping[str, np.ndarray]) -> Figure:
    """Tilts of the aligned panoramas, and confidences per alignment status."""
    figure = Figure(figsize=(11, 3.4), layout="constrained")
    tilt_axes, confidence_axes = figure.subplots(1, 2)
    tilt_axes.hist(tilts_deg, bins=18, color="#4c78a8")
    tilt_axes.set_xlabel("tilt: panorama up to world up (deg)")
    tilt_axes.set_ylabel("panoramas")
    tilt_axes.set_title(f"{tilts_deg.size} aligned panoramas")
    confidence_axes.hist(
        list(confidences.values()),
        bins=np.linspace(0, 1, 21),
        stacked=True,
        label=list(confidences),
    )
    confidence_axes.set_xlabel("confidence")
    confidence_axes.set_ylabel("panoramas")
    confidence_axes.legend(fontsize=8)
    return figure


def caption_length_histograms(words: Mapping[str, Sequence[int]]) -> Figure:
    """Words per accepted answer, one panel per caption pass."""
    figure = Figure(figsize=(4.2 * len(words), 3.2), layout="constrained")
    for index, (pass_name, lengths) in enumerate(words.items()):
        axes = figure.add_subplot(1, len(words), index + 1)
        axes.hist(lengths, bins=20, color="#4c78a8")
        axes.set_xlabel("words")
        axes.set_ylabel("answers")
        axes.set_title(f"{pass_name}: median {np.median(lengths):.0f} words", fontsize=9)
    return figure


# --- data ---------------------------------------------------------------------------------------


def group_failures(failures: Iterable[tuple[str, str]], examples: int = EXAMPLES) -> list[dict]:
    """(reason, example) pairs as one entry per reason, the most frequent first, with its count
    and its first examples."""
    groups: dict[str, list[str]] = {}
    for reason, example in failures:
        groups.setdefault(reason, []).append(example)
    ordered = sorted(groups.items(), key=lambda item: (-len(item[1]), item[0]))
    return [
        {"reason": reason, "count": len(found), "examples": found[:examples]}
        for reason, found in ordered
    ]


def _without_quotes(reason: str) -> str:
    """A model answer's rejection reason with its quoted specifics elided, so that equal
    problems count together ("names the wrong roll term '...' (expected '...')")."""
    return re.sub(r"'[^']*'|\"[^\"]*\"", "'...'", reason or "unknown")


def _details(facts: Mapping) -> str:
    return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in facts.items())


RENDER_COUNTS = (
    ("views", "views"),
    ("views_invalid", "views not written"),
    ("pairs", "pairs"),
    ("groups", "groups"),
    ("sets_invalid", "pairs and groups not written"),
)


def stage_rows(out: Path, config: PipelineConfig, status: Sequence[Mapping]) -> list[dict]:
    """One row per stage: its state and counts (pipeline.status), then what the render stage
    wrote."""
    rows = [
        {
            "stage": stage,
            "state": facts["state"],
            "details": _details({k: v for k, v in facts.items() if k not in ("state", "reasons")}),
        }
        for stage, facts in pipeline.status(pipeline.context(out, config)).items()
    ]
    if Layout(out).render_table("status").exists():
        rows.append(
            {
                "stage": "render outputs",
                "state": "done",
                "details": ", ".join(
                    f"{name} {sum(r[column] or 0 for r in status)}"
                    for column, name in RENDER_COUNTS
                ),
            }
        )
    return rows


def panorama_failures(status: Sequence[Mapping]) -> list[dict]:
    """Panoramas that failed (render status rows: ingest's rejections included), and views,
    pairs and groups not written for missing pixels, grouped by reason (file names left out)."""
    failures = [
        (reason_kind(r["reason"], r["path"]), r["path"]) for r in status if r["status"] != "ok"
    ]
    for column, what in (("views_invalid", "view"), ("sets_invalid", "pair or group")):
        failures += [
            (f"{what} not written: too many missing pixels", r["path"])
            for r in status
            for _ in range(r.get(column) or 0)
        ]
    return group_failures(failures)


def render_status(out: Path) -> list[dict]:
    """The render stage's status rows; before it has run, ingest's rejections in that form."""
    layout = Layout(out)
    rows = tables.read_rows(layout.render_table("status"))
    return rows or [
        {"path": item.path, "status": "failed", "reason": reason}
        for item, reason in layout.rejected_panoramas()
    ]


def camera_section(labels: Sequence[Mapping], config: PipelineConfig) -> dict | None:
    """Histograms, term cells and upsampling factors of the rendered views; None without views.
    The config must be the run's: its ranges are the expected distributions, its vocabulary
    the term cells."""
    if not labels:
        return None
    settings = config.render
    ranges_deg = {name: getattr(settings, f"{name}_deg") for name in ANGLES}
    angles_deg = {name: np.degrees([row[name] for row in labels]) for name in ANGLES}
    vocabulary = load_vocabulary(settings.vocabulary)
    used = sorted({row["vocabulary"] for row in labels})
    if used != [vocabulary.name]:
        raise ValueError(
            f"the views' terms are in the {used} vocabulary, the config's is "
            f"{vocabulary.name!r}: give the config of the run"
        )
    counts = term_cell_counts(labels, vocabulary)
    factors = np.array([row["upsampling_factor"] for row in labels])
    return {
        "ranges": [
            {"name": name, "low": low, "high": high} for name, (low, high) in ranges_deg.items()
        ],
        "histograms": png_data_uri(camera_histograms(angles_deg, ranges_deg)),
        "term_cells": png_data_uri(
            term_heat_maps(
                counts, expected_term_cells(len(labels), vocabulary, ranges_deg), vocabulary
            )
        ),
        "cells_filled": int(np.count_nonzero(counts)),
        "cells": counts.size,
        "vocabulary": vocabulary.name,
        "upsampling": png_data_uri(upsampling_histogram(factors, 1.0 / settings.max_magnification)),
        "magnified": int(np.sum(factors < 1.0)),
        "sizes": size_counts(labels, settings),
        "lenses": {
            "plots": png_data_uri(lens_plots(labels, settings, vocabulary)),
            "k1_hat": settings.k1_hat,
        }
        if "lens" in labels[0]
        else None,
    }


def size_counts(labels: Sequence[Mapping], settings) -> list[dict]:
    """Views per size bucket against the count the weights give (none without buckets)."""
    if not settings.sizes:
        return []
    counts = Counter((row["width"], row["height"]) for row in labels)
    weights = np.asarray(settings.size_weights, float)
    return [
        {"size": f"{w}x{h}", "views": counts[(w, h)], "expected": len(labels) * share}
        for (w, h), share in zip(settings.sizes, weights / weights.sum())
    ]


def alignment_section(rows: Sequence[Mapping]) -> dict | None:
    """Tilts and confidences of the alignment table, failures grouped; None without one."""
    if not rows:
        return None
    statuses = sorted({r["status"] for r in rows})
    tilts = np.degrees([r["tilt"] for r in rows if r["status"] == "ok"])
    confidences = {
        s: np.array([r["confidence"] for r in rows if r["status"] == s]) for s in statuses
    }
    return {
        "plots": png_data_uri(alignment_plots(tilts, confidences)),
        "failures": group_failures(
            (f"{r['status']}: {reason_kind(r['reason'], r['path'])}", r["path"])
            for r in rows
            if r["status"] != "ok"
        ),
    }


def caption_section(rows: Sequence[Mapping]) -> dict | None:
    """Per pass: answers by status, words per accepted answer, rejections grouped by reason with
    the view and the answer given; None without a captions table."""
    if not rows:
        return None
    passes = sorted({r["pass"] for r in rows})
    words = {
        p: [len(r["text"].split()) for r in rows if r["pass"] == p and r["status"] == "ok"]
        for p in passes
    }
    words = {p: lengths for p, lengths in words.items() if lengths}
    statuses = [
        {
            "pass": p,
            **{
                s: sum(r["pass"] == p and r["status"] == s for r in rows)
                for s in ("ok", "failed", "pending")
            },
        }
        for p in passes
    ]
    rejected = (
        (
            f"{r['pass']}: {_without_quotes(r['reason'])}",
            f"{r['view_id']}: {(r['raw_answer'] or '')[:120]}",
        )
        for r in rows
        if r["status"] == "failed"
    )
    return {
        "statuses": statuses,
        "failures": group_failures(rejected),
        "lengths": png_data_uri(caption_length_histograms(words)) if words else None,
    }


def tonemap_section(out: str | Path, config: PipelineConfig) -> list[dict] | None:
    """Per float panorama of the run (the first TONEMAP_TILES whose files are still there): its
    stored exposure beside the run's tone mapping, with the mean and standard deviation of the
    8-bit luma of each; None without float panoramas."""
    rows = tables.read_rows(Layout(out).panoramas_table)
    paths = [r["path"] for r in rows if r["status"] == "ok" and r["is_float"]]
    paths = [p for p in paths if Path(p).is_file()][:TONEMAP_TILES]
    if not paths:
        return None
    tiles = []
    for path in paths:
        linear = read_linear(path, config.limits)
        pair = [
            tonemap_to_srgb8(linear, ToneMap(curve="clip", exposure=1.0)),
            tonemap_to_srgb8(linear, config.tonemap),
        ]
        luma = [
            (p.astype(np.float32) @ np.array([0.2126, 0.7152, 0.0722], np.float32)) for p in pair
        ]
        small = [cv2.resize(p, TONEMAP_TILE, interpolation=cv2.INTER_AREA) for p in pair]
        tiles.append(
            {
                "name": Path(path).name,
                "src": jpeg_data_uri(np.concatenate(small, axis=1)),
                "stored": f"{luma[0].mean():.0f} / {luma[0].std():.0f}",
                "mapped": f"{luma[1].mean():.0f} / {luma[1].std():.0f}",
            }
        )
    return tiles


def guidance_section(layout: Layout) -> dict | None:
    """Who labelled the photography groups and what that measures; None before the stage."""
    if not layout.aesthetic_labels.is_file():
        return None
    facts = webdataset.photography_facts(layout.guidance_rows())
    return {**facts, "offline": OFFLINE_SCORER in facts["scorers"]}


def provenance_section(layout: Layout, config: PipelineConfig) -> dict:
    """Tool, config, models per pass, templates, and the panoramas by source and licence."""
    rows = tables.read_rows(layout.panoramas_table) if layout.panoramas_table.exists() else []
    rows = [row for row in rows if row["status"] == "ok"]
    not_given = webdataset.NOT_GIVEN
    return {
        **provenance.provenance(layout, config),
        "sources": Counter(row["source"] or not_given for row in rows).most_common(),
        "licenses": Counter(row["license"] or not_given for row in rows).most_common(),
    }


def gather(out: str | Path, config: PipelineConfig, count: int = 64, seed: int = 0) -> dict:
    """Everything the page shows, read from the output folder."""
    out, layout = Path(out), Layout(out)
    labels = tables.read_rows(layout.render_table("labels"))
    status = render_status(out)
    captions = tables.read_rows(layout.captions_table)
    alignment = tables.read_rows(layout.alignments_table)
    sheet_titles = {
        "single": "Single views",
        preview.CROSS_VIEW: "Cross-view pairs",
        preview.PHOTOGRAPHY: "Photography groups",
        preview.SEQUENCES: "Camera trajectories",
    }
    return {
        "out": str(out),
        "version": version("puffin4m"),
        "sections": SECTIONS,
        "stages": stage_rows(out, config, status),
        "failures": panorama_failures(status),
        "cameras": camera_section(labels, config),
        "alignment": alignment_section(alignment),
        "captions": caption_section(captions),
        "tonemap": tonemap_section(out, config),
        "guidance": guidance_section(layout),
        "provenance": provenance_section(layout, config),
        "sheets": [
            {"name": name, "title": sheet_titles[name], "src": jpeg_data_uri(picture)}
            for name, picture in preview.contact_sheets(
                out, count, seed, config.render.vocabulary
            ).items()
        ],
    }


def render_html(context: Mapping) -> str:
    """The report page from gathered data."""
    return _TEMPLATES.get_template("report.html.j2").render(**context)


def write_report(
    out: str | Path, dest: str | Path, config: PipelineConfig, count: int = 64, seed: int = 0
) -> Path:
    """Gather, render and write the report of `out` to `dest` (appearing atomically)."""
    require("matplotlib", "the report")  # before gathering, which takes a while
    write_bytes(dest, render_html(gather(out, config, count, seed)).encode())
    return Path(dest)

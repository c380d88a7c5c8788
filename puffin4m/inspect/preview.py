"""Contact sheets: a dataset's views as people check them, each crop with its horizon, vertical
vanishing point and camera-map inset drawn from its labels, and its terms as text; cross-view
pairs (initial view and target) and photography groups (initial view, neighbours, the best one
framed) on sheets of their own when the render stage wrote them.

The drawing functions take plain arrays and camera dicts (view_id, roll, pitch, yaw, vfov,
width, height and the three terms: the columns of tables.LABELS); the sheet functions read
them from an output folder: OUT/render/labels.parquet, cross_view.parquet (one row per pair:
init_* and target cameras, init_file and file) and photography.parquet (one row per group
member, member 0 the initial view); a group's best view is marked once the aesthetic stage has
chosen it (OUT/aesthetic/labels.parquet: group_id, status, best_member). Pair and group terms
come from the vocabulary, as those tables do not store them for every view.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from puffin4m.engine import tables
from puffin4m.engine.layout import Layout
from puffin4m.geometry.camera import row_lens
from puffin4m.geometry.sampling import seeded_rng
from puffin4m.geometry.terms import Vocabulary, load_vocabulary
from puffin4m.imaging.panorama_io import write_image
from puffin4m.inspect.visualize import camera_overlay, draw_text
from puffin4m.text.formats import yaw_deviation, yaw_offset

TILE_WIDTH = 256
GAP = 6
LINE_HEIGHT = 15
BACKGROUND = (28, 28, 28)
TEXT_COLOUR = (235, 235, 235)
BEST_COLOUR = (60, 220, 90)
CROSS_VIEW, PHOTOGRAPHY = "cross_view", "photography"  # render tables and sheet names
SEQUENCES = "sequences"


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file as (h, w, 3) uint8 RGB."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise OSError(f"{path}: cannot read the image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _fitted_scale(text: str, width: int, scale: float = 0.4) -> float:
    """The font scale at which a line fits the tile width (long term names shrink)."""
    (text_width, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    return scale if text_width <= width else scale * width / text_width


def view_tile(
    image: np.ndarray,
    label: Mapping,
    heading: str | None = None,
    frame=None,
    tile_width: int = TILE_WIDTH,
) -> np.ndarray:
    """One view at tile width with its camera drawn over it, and below it an optional heading,
    its id, its angles in degrees and its three terms; `frame` (an RGB colour) outlines it."""
    height = int(round(tile_width * label["height"] / label["width"]))
    display = cv2.resize(image, (tile_width, height), interpolation=cv2.INTER_AREA)
    picture = camera_overlay(
        display,
        label["roll"],
        label["pitch"],
        label["vfov"],
        label["width"],
        label["height"],
        **row_lens(label),
    )
    degrees = {k: math.degrees(label[k]) for k in ("roll", "pitch", "yaw", "vfov")}
    lines = ([heading] if heading else []) + [
        label["view_id"],
        "roll {roll:.1f} pitch {pitch:.1f} yaw {yaw:.1f} vfov {vfov:.1f}".format(**degrees),
        label["roll_term"],
        label["pitch_term"],
        label["vfov_term"],
    ]
    if label.get("lens"):
        lines += [
            "{} k1 {:+.4f} ({:+.1f}% at the corner)".format(
                label["lens"], label["k1"], 100.0 * label["corner_distortion"]
            ),
            label["distortion_term"],
        ]
    band = np.full((LINE_HEIGHT * len(lines) + 6, tile_width, 3), BACKGROUND, np.uint8)
    for row, text in enumerate(lines):
        draw_text(
            band,
            text,
            (4, LINE_HEIGHT * (row + 1)),
            TEXT_COLOUR,
            _fitted_scale(text, tile_width - 8),
            outline=False,
        )
    tile = np.vstack([picture, band])
    if frame is not None:
        cv2.rectangle(tile, (0, 0), (tile.shape[1] - 1, tile.shape[0] - 1), frame, 4)
    return tile


def grid(panels: Sequence[np.ndarray], columns: int) -> np.ndarray:
    """Panels laid out row by row, `columns` to a row, in cells as large as the largest panel."""
    cell_h = max(p.shape[0] for p in panels)
    cell_w = max(p.shape[1] for p in panels)
    rows = math.ceil(len(panels) / columns)
    sheet = np.full(
        (rows * (cell_h + GAP) + GAP, columns * (cell_w + GAP) + GAP, 3), BACKGROUND, np.uint8
    )
    for index, panel in enumerate(panels):
        y = GAP + (index // columns) * (cell_h + GAP)
        x = GAP + (index % columns) * (cell_w + GAP)
        sheet[y : y + panel.shape[0], x : x + panel.shape[1]] = panel
    return sheet


def pair_panel(
    initial_image: np.ndarray, initial: Mapping, target_image: np.ndarray, target: Mapping
) -> np.ndarray:
    """A cross-view pair: the initial view, then the target with its yaw deviation."""
    deviation = math.degrees(yaw_deviation(initial["yaw"], target["yaw"]))
    return grid(
        [
            view_tile(initial_image, initial, "initial view"),
            view_tile(target_image, target, f"target: yaw deviation {deviation:.1f} deg"),
        ],
        2,
    )


def group_panel(
    images: Sequence[np.ndarray], labels: Sequence[Mapping], best: int | None = None
) -> np.ndarray:
    """A photography group in a row: the initial view (index 0), then its neighbours, each with
    its pitch and yaw offsets from the initial view; the best view (index `best`) framed."""
    initial = labels[0]
    tiles = []
    for index, (image, label) in enumerate(zip(images, labels)):
        offsets = (
            "initial view"
            if index == 0
            else "offset pitch {:+.1f} yaw {:+.1f} deg".format(
                math.degrees(label["pitch"] - initial["pitch"]),
                math.degrees(yaw_offset(initial["yaw"], label["yaw"])),
            )
        )
        heading = f"BEST - {offsets}" if index == best else offsets
        tiles.append(view_tile(image, label, heading, BEST_COLOUR if index == best else None))
    return grid(tiles, len(tiles))


def sample_rows(rows: Sequence, count: int, seed: int, purpose: str) -> list:
    """`count` rows (all when fewer) chosen by a seeded draw, kept in table order."""
    chosen = seeded_rng(seed, "preview", purpose).choice(
        len(rows), min(count, len(rows)), replace=False
    )
    return [rows[i] for i in sorted(chosen)]


def sheet(panels: Sequence[np.ndarray], views_per_panel: int, views: int) -> np.ndarray:
    """Panels on a sheet about as many views wide as tall."""
    return grid(panels, max(1, round(math.sqrt(views) / views_per_panel)))


def drawn_camera(row: Mapping, view_id: str, vocabulary: Vocabulary, prefix: str = "") -> dict:
    """A camera dict for the drawing functions from a table row's (prefixed) camera columns,
    with its terms in the vocabulary."""
    camera = {k: row[prefix + k] for k in ("roll", "pitch", "yaw", "vfov")}
    terms = vocabulary.terms(camera["roll"], camera["pitch"], camera["vfov"])
    return {
        "view_id": view_id,
        "width": row["width"],
        "height": row["height"],
        **camera,
        **{f"{parameter}_term": term for parameter, term in terms.items()},
    }


def single_view_sheet(out: str | Path, count: int, seed: int) -> np.ndarray | None:
    """`count` random rendered views; None before any is rendered."""
    folder = Layout(out).render_dir
    labels = tables.read_rows(folder / "labels.parquet")
    if not labels:
        return None
    chosen = sample_rows(labels, count, seed, "single")
    return sheet([view_tile(read_rgb(folder / row["file"]), row) for row in chosen], 1, len(chosen))


def pair_sheet(out: str | Path, count: int, seed: int, vocabulary: Vocabulary) -> np.ndarray | None:
    """Random cross-view pairs, about `count` views in all; None without pairs."""
    folder = Layout(out).render_dir
    pairs = tables.read_rows(folder / f"{CROSS_VIEW}.parquet")
    if not pairs:
        return None
    panels = [
        pair_panel(
            read_rgb(folder / row["init_file"]),
            drawn_camera(row, Path(row["init_file"]).stem, vocabulary, "init_"),
            read_rgb(folder / row["file"]),
            drawn_camera(row, row["pair_id"], vocabulary),
        )
        for row in sample_rows(pairs, max(1, count // 2), seed, CROSS_VIEW)
    ]
    return sheet(panels, 2, 2 * len(panels))


def group_sheet(
    out: str | Path, count: int, seed: int, vocabulary: Vocabulary
) -> np.ndarray | None:
    """Random photography groups, about `count` views in all, the best view marked when the
    aesthetic stage has chosen it; None without groups."""
    layout = Layout(out)
    folder = layout.render_dir
    groups: dict[str, list[dict]] = {}
    for row in tables.read_rows(folder / f"{PHOTOGRAPHY}.parquet"):
        groups.setdefault(row["group_id"], []).append(row)
    if not groups:
        return None
    best = {
        row["group_id"]: row["best_member"]
        for row in tables.read_rows(layout.aesthetic_labels)
        if row["status"] == "ok"
    }
    size = max(len(members) for members in groups.values())
    panels = []
    for group_id in sample_rows(sorted(groups), max(1, count // size), seed, PHOTOGRAPHY):
        members = sorted(groups[group_id], key=lambda row: row["member"])
        panels.append(
            group_panel(
                [read_rgb(folder / row["file"]) for row in members],
                [drawn_camera(row, row["view_id"], vocabulary) for row in members],
                best.get(group_id),
            )
        )
    return sheet(panels, size, size * len(panels))


def sequence_sheet(out: str | Path, count: int, seed: int) -> np.ndarray | None:
    """Random camera trajectories, about `count` views in all, one per row in order, each view
    with its step from the one before; None without trajectories."""
    folder = Layout(out).render_dir
    sequences: dict[str, list[dict]] = {}
    for row in tables.read_rows(folder / f"{SEQUENCES}.parquet"):
        sequences.setdefault(row["sequence_id"], []).append(row)
    if not sequences:
        return None
    size = max(len(views) for views in sequences.values())
    panels = []
    for sequence_id in sample_rows(sorted(sequences), max(1, count // size), seed, SEQUENCES):
        views = sorted(sequences[sequence_id], key=lambda row: row["member"])
        headings = ["start"] + [
            "step yaw {:+.1f} pitch {:+.1f} roll {:+.1f} deg".format(
                *(math.degrees(row[f"{k}_step"]) for k in ("yaw", "pitch", "roll"))
            )
            for row in views[1:]
        ]
        tiles = [
            view_tile(read_rgb(folder / row["file"]), row, heading)
            for row, heading in zip(views, headings)
        ]
        panels.append(grid(tiles, len(tiles)))
    return sheet(panels, size, size * len(panels))


def contact_sheets(
    out: str | Path, count: int = 64, seed: int = 0, vocabulary: str = "paper"
) -> dict[str, np.ndarray]:
    """Every sheet the folder has data for: single, cross_view, photography and sequences."""
    words = load_vocabulary(vocabulary)
    drawn = {
        "single": single_view_sheet(out, count, seed),
        CROSS_VIEW: pair_sheet(out, count, seed, words),
        PHOTOGRAPHY: group_sheet(out, count, seed, words),
        SEQUENCES: sequence_sheet(out, count, seed),
    }
    return {name: picture for name, picture in drawn.items() if picture is not None}


def sheet_path(dest: str | Path, name: str) -> Path:
    """Where a sheet goes: `dest` for the single views, `<stem>-<task><suffix>` beside it."""
    dest = Path(dest)
    return dest if name == "single" else dest.with_name(f"{dest.stem}-{name}{dest.suffix}")


def write_sheets(
    out: str | Path, dest: str | Path, count: int = 64, seed: int = 0, vocabulary: str = "paper"
) -> list[Path]:
    """Write every contact sheet of `out` (format from dest's extension); the files written."""
    written = []
    for name, picture in contact_sheets(out, count, seed, vocabulary).items():
        path = sheet_path(dest, name)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_image(path, picture, quality=90)
        written.append(path)
    return written

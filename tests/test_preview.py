"""Contact sheets: the horizon and vertical vanishing point drawn where the labels put them,
cross-view pairs and photography groups drawn from views rendered here, and the sheets of an
output folder's task tables."""

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from puffin4m.cli import main
from puffin4m.engine import tables
from puffin4m.engine.layout import Layout
from puffin4m.geometry.camera import Camera
from puffin4m.geometry.perspective_fields import horizon_segment, latitude_field, up_field
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.imaging.renderer import render_views
from puffin4m.inspect import preview
from puffin4m.inspect.visualize import (
    HORIZON_COLOUR,
    VERTICAL_COLOUR,
    camera_overlay,
    vertical_vanishing_point,
)
from puffin4m.stages.render import label_row

DEG = math.pi / 180.0


def distance_to_line(points: np.ndarray, segment: np.ndarray) -> np.ndarray:
    a, b = segment
    normal = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
    return np.abs((points - a) @ normal)


def test_horizon_segment_is_where_the_latitude_field_is_zero():
    camera = (10 * DEG, 20 * DEG, 60 * DEG, 512, 384)
    segment = horizon_segment(*camera)
    latitude = latitude_field(*camera)
    sign_changes = np.argwhere(np.diff(np.sign(latitude), axis=0) != 0)  # crossings per column
    crossings = sign_changes[:, ::-1] + [0.0, 0.5]  # (x, y) between the two rows
    assert distance_to_line(crossings, segment).max() < 0.6
    # it crosses the whole image, from the left edge to the right edge
    assert sorted(segment[:, 0]) == pytest.approx([-0.5, 511.5])


def test_no_horizon_when_it_lies_outside_the_view():
    assert horizon_segment(0.0, 45 * DEG, 30 * DEG, 64, 64) is None


@pytest.mark.parametrize("pitch_deg, kind", [(30.0, "zenith"), (-25.0, "nadir")])
def test_vertical_vanishing_point_is_where_the_up_vectors_meet(pitch_deg, kind):
    roll, pitch, vfov, w, h = 12 * DEG, pitch_deg * DEG, 80 * DEG, 96, 64
    vanishing = vertical_vanishing_point(roll, pitch, vfov, w, h)
    assert vanishing.kind == kind
    ys, xs = np.mgrid[0:h:7, 0:w:9]
    towards = vanishing.point - np.stack([xs, ys], axis=-1)
    towards /= np.linalg.norm(towards, axis=-1, keepdims=True)
    alignment = np.sum(towards * up_field(roll, pitch, vfov, w, h)[ys, xs], axis=-1)
    # up vectors converge to the zenith and spread from the nadir
    np.testing.assert_allclose(alignment, 1.0 if kind == "zenith" else -1.0, atol=1e-9)
    centre_to_point = vanishing.point - (w / 2, h / 2)
    np.testing.assert_allclose(
        vanishing.direction, centre_to_point / np.linalg.norm(centre_to_point)
    )


def test_vertical_vanishing_point_at_infinity_points_up_the_image():
    vanishing = vertical_vanishing_point(20 * DEG, 0.0, 60 * DEG, 64, 64)
    assert vanishing.point is None and not vanishing.inside(64, 64)
    np.testing.assert_allclose(
        vanishing.direction, up_field(20 * DEG, 0.0, 60 * DEG, 64, 64)[32, 32]
    )


def colour_mask(image: np.ndarray, colour, tolerance: int = 40) -> np.ndarray:
    return np.all(np.abs(image.astype(int) - colour) < tolerance, axis=-1)


def test_overlay_draws_the_horizon_and_vanishing_point_where_the_labels_put_them():
    roll, pitch, vfov = -15 * DEG, 45 * DEG, 105 * DEG  # zenith inside the view, horizon too
    width, height, scale = 512, 512, 0.5
    grey = np.full((256, 256, 3), 128, np.uint8)
    drawn = camera_overlay(grey, roll, pitch, vfov, width, height)
    inset = np.zeros(drawn.shape[:2], bool)
    inset[:80, 170:] = True  # the camera-map inset, top right
    ys, xs = np.nonzero(colour_mask(drawn, HORIZON_COLOUR) & ~inset)
    assert len(xs) > 200
    crop_points = (np.stack([xs, ys], axis=-1) + 0.5) / scale - 0.5
    assert (
        distance_to_line(crop_points, horizon_segment(roll, pitch, vfov, width, height)).max() < 4
    )
    vanishing = vertical_vanishing_point(roll, pitch, vfov, width, height)
    assert vanishing.inside(width, height)
    ys, xs = np.nonzero(colour_mask(drawn, VERTICAL_COLOUR) & ~inset)
    ring = np.hypot(
        xs - ((vanishing.point[0] + 0.5) * scale - 0.5),
        ys - ((vanishing.point[1] + 0.5) * scale - 0.5),
    )
    assert np.median(ring) == pytest.approx(6, abs=1.5)  # the ring of radius 6 around it


@pytest.fixture(scope="module")
def rendered():
    """Views of a synthetic outdoor panorama: a cross-view pair and a photography group, as
    (images, label rows)."""
    cameras = [
        Camera(0.0, 0.0, 0.0, 60 * DEG, 128, 96),  # pair: initial
        Camera(10 * DEG, 20 * DEG, 100 * DEG, 70 * DEG, 128, 96),  # pair: target
        Camera(0.0, 5 * DEG, 1.0, 50 * DEG, 128, 96),  # group: initial
        Camera(0.0, 15 * DEG, 1.2, 50 * DEG, 128, 96),
        Camera(0.0, -10 * DEG, 0.8, 50 * DEG, 128, 96),
    ]
    pano = synth.to_srgb8(synth.outdoor(512, 0))
    images = list(render_views(pano.copy(), cameras))
    labels = [
        label_row(c, "0123456789abcdef", i, 512, 256, "paper", 0.0, "0")
        for i, c in enumerate(cameras)
    ]
    return images, labels


def test_pair_panel_shows_both_views_with_their_cameras(rendered):
    images, labels = rendered
    panel = preview.pair_panel(images[0], labels[0], images[1], labels[1])
    tile = preview.view_tile(images[1], labels[1], "target: yaw deviation 100.0 deg")
    assert panel.shape == (tile.shape[0] + 2 * preview.GAP, 2 * tile.shape[1] + 3 * preview.GAP, 3)
    target = panel[
        preview.GAP : preview.GAP + tile.shape[0],
        2 * preview.GAP + tile.shape[1] : 2 * preview.GAP + 2 * tile.shape[1],
    ]
    np.testing.assert_array_equal(target, tile)  # the heading names the yaw deviation
    # the initial view (roll = pitch = 0) has its horizon straight across the middle row
    picture_h = round(preview.TILE_WIDTH * 96 / 128)
    initial = panel[
        preview.GAP : preview.GAP + picture_h, preview.GAP : preview.GAP + preview.TILE_WIDTH
    ]
    rows = np.nonzero(colour_mask(initial, HORIZON_COLOUR).any(axis=1))[0]
    assert rows.min() >= picture_h / 2 - 3 and rows.max() <= picture_h / 2 + 2


def test_group_panel_frames_only_the_best_view(rendered):
    images, labels = rendered
    panel = preview.group_panel(images[2:], labels[2:], best=1)
    tile_w = preview.TILE_WIDTH
    framed = []
    for index in range(3):
        x0 = preview.GAP + index * (tile_w + preview.GAP)
        left_edge = panel[preview.GAP + 10 : preview.GAP + 60, x0 + 1]
        framed.append(bool(colour_mask(left_edge, preview.BEST_COLOUR, 5).all()))
    assert framed == [False, True, False]


def test_sample_rows_is_seeded_and_keeps_table_order():
    rows = list(range(100))
    first = preview.sample_rows(rows, 10, 3, "single")
    assert first == preview.sample_rows(rows, 10, 3, "single") == sorted(first)
    assert first != preview.sample_rows(rows, 10, 4, "single")
    assert preview.sample_rows(rows[:4], 10, 3, "single") == rows[:4]


ANGLES = ("roll", "pitch", "yaw", "vfov")


def test_sheets_of_the_render_tables(rendered, tmp_path):
    """Pairs and groups in the render stage's tables (tables.CROSS_VIEW, tables.PHOTOGRAPHY),
    the best member marked once the aesthetic stage has chosen it (tables.AESTHETIC)."""
    images, labels = rendered
    out, folder = tmp_path / "out", Layout(tmp_path / "out").render_dir
    files = [f"views/{label['view_id']}.jpg" for label in labels]
    for image, file in zip(images, files):
        write_image(folder / file, image)
    size = {"width": 128, "height": 96}
    pair = {
        "pair_id": "p_x00",
        "init_file": files[0],
        "file": files[1],
        **size,
        **{f"init_{k}": labels[0][k] for k in ANGLES},
        **{k: labels[1][k] for k in ANGLES},
    }
    tables.write_table(Layout(out).render_table("cross_view"), [pair], tables.CROSS_VIEW)
    members = [
        {
            "view_id": f"g_{m:02d}",
            "group_id": "g",
            "member": m,
            "file": files[2 + m],
            **size,
            **{k: labels[2 + m][k] for k in ANGLES},
        }
        for m in range(3)
    ]
    tables.write_table(Layout(out).render_table("photography"), members[::-1], tables.PHOTOGRAPHY)

    def sheets():
        result = CliRunner().invoke(main, ["preview", str(out), "--out", str(tmp_path / "s.png")])
        assert result.exit_code == 0, result.output
        assert not (tmp_path / "s.png").exists()  # no single views: OUT/render/labels.parquet
        return (
            preview.read_rgb(tmp_path / "s-cross_view.png"),
            preview.read_rgb(tmp_path / "s-photography.png"),
        )

    pair_sheet, group_sheet = sheets()
    vocabulary = load_vocabulary("paper")
    expected = preview.pair_panel(
        preview.read_rgb(folder / files[0]),
        preview.drawn_camera(pair, Path(files[0]).stem, vocabulary, "init_"),
        preview.read_rgb(folder / files[1]),
        preview.drawn_camera(pair, "p_x00", vocabulary),
    )
    height, width = expected.shape[:2]
    np.testing.assert_array_equal(
        pair_sheet[preview.GAP : preview.GAP + height, preview.GAP : preview.GAP + width], expected
    )
    assert group_sheet.shape[1] == 3 * preview.TILE_WIDTH + 4 * preview.GAP + 2 * preview.GAP
    assert colour_mask(group_sheet, preview.BEST_COLOUR, 5).sum() == 0
    tables.write_table(
        Layout(out).aesthetic_labels,
        [{"group_id": "g", "status": "ok", "best_member": 1}],
        tables.AESTHETIC,
    )
    _, group_sheet = sheets()
    best = colour_mask(group_sheet, preview.BEST_COLOUR, 5)
    second_tile = slice(
        2 * preview.GAP + preview.TILE_WIDTH + preview.GAP,
        2 * preview.GAP + 2 * preview.TILE_WIDTH + preview.GAP,
    )
    assert best.sum() > 1000 and best[:, second_tile].sum() == best.sum()

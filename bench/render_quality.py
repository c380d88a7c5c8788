"""Anti-aliasing quality of the renderer on checkerboards (not timed).

- Fine boards (8192x4096, 2- and 3-pixel squares): above the crop's Nyquist limit (the 3-px
  board only just), so a correct low-pass leaves flat grey; the pixel standard deviation
  measures the aliasing left (ours: target <= 8; plain bilinear remap: about 85). The 2-px
  board's squares line up with the pyramid's first 2x2 average, and its half-band smoothing
  turns the 1-px board that leaves into exact grey, so the 3-px board, which does not line up,
  is the harder check.
- Coarse board (64-pixel squares): well below the limit, so a correct filter keeps the
  contrast; the 5th-to-95th percentile spread over 255 is the contrast kept (target >= 90%).
Views: 512x512, vfov 60 deg, roll 0, yaw 0, at pitch 0 and at pitch 60 deg (where rows are
stretched by 1/cos(lat) and a filter that ignores latitude over- or under-blurs).

The sweep over vfov shows where the boards stop being image content: a board of s-pixel squares
has its lowest frequency at 1/(2s) cycle per panorama pixel along both axes, which a crop whose
pixel spans a footprint of F panorama pixels resolves while F < s (vfov below about 43 degrees for
the 2-px board at 8192, 61 for the 3-px one). Above that a correct low-pass leaves flat grey;
just below it any practical filter, and the sensor-like supersampled reference most of all (a box
leaks), keeps some of the board. Not a target: the trade between sharpness (render_sharpness) and
aliasing, shown per vfov for ours, the reference and plain bilinear.
"""

from __future__ import annotations

import math

import numpy as np

from puffin4m.geometry.camera import Camera
from puffin4m.imaging.renderer import render_views, supersampled_view
from puffin4m.imaging.synth import checkerboard

from .common import table, verdict
from .render_methods import CROP_SIZE, bilinear

BOARD_WIDTH = 8192
FINE = (2, 3)  # square sizes (panorama pixels) of the aliasing boards
COARSE = 64  # square size of the contrast board
PITCHES_DEG = (0.0, 60.0)
VFOV_DEG = 60.0
MAX_STD = 8.0
MIN_CONTRAST = 0.90
SWEEP_VFOV_DEG = (40, 45, 50, 55, 60, 70, 80)


def run() -> dict:
    """Every board at both pitches, ours and plain bilinear; print the table, return results."""
    cameras = [
        Camera(0.0, math.radians(p), 0.0, math.radians(VFOV_DEG), CROP_SIZE, CROP_SIZE)
        for p in PITCHES_DEG
    ]
    boards = {square: checkerboard(BOARD_WIDTH, square) for square in FINE + (COARSE,)}
    renders = {square: _views(board, cameras) for square, board in boards.items()}
    results = [_scores(renders, index, pitch) for index, pitch in enumerate(PITCHES_DEG)]
    print(_table(results))
    print()
    sweep = _sweep(boards)
    print(_sweep_table(sweep))
    return {
        "board_width": BOARD_WIDTH,
        "vfov_deg": VFOV_DEG,
        "max_std": MAX_STD,
        "min_contrast": MIN_CONTRAST,
        "views": results,
        "sweep": sweep,
    }


def _sweep(boards: dict[int, np.ndarray]) -> list[dict]:
    """Pixel std of every fine board, per pitch and vfov of SWEEP_VFOV_DEG: ours, the
    supersampled reference, plain bilinear."""
    rows = []
    for square in FINE:
        board = boards[square]
        for pitch in PITCHES_DEG:
            cameras = [
                Camera(0.0, math.radians(pitch), 0.0, math.radians(v), CROP_SIZE, CROP_SIZE)
                for v in SWEEP_VFOV_DEG
            ]
            views = _views(board, cameras)
            for index, (vfov, camera) in enumerate(zip(SWEEP_VFOV_DEG, cameras)):
                rows.append(
                    {
                        "square_px": square,
                        "pitch_deg": pitch,
                        "vfov_deg": vfov,
                        "footprint_px": camera.upsampling_factor(board.shape[0]),
                        "std_ours": _std(views["ours"][index]),
                        "std_reference": _std(supersampled_view(board, camera)),
                        "std_bilinear": _std(views["bilinear"][index]),
                    }
                )
    return rows


def _sweep_table(sweep: list[dict]) -> str:
    rows = [
        [
            f"{r['square_px']} px",
            f"{r['pitch_deg']:g}",
            f"{r['vfov_deg']}",
            f"{r['footprint_px']:.2f}",
            f"{r['std_ours']:.2f}",
            f"{r['std_reference']:.2f}",
            f"{r['std_bilinear']:.2f}",
        ]
        for r in sweep
    ]
    title = (
        f"checkerboard std by vfov ({CROP_SIZE}x{CROP_SIZE} views of {BOARD_WIDTH}x"
        f"{BOARD_WIDTH // 2} boards; footprint: panorama pixels per crop pixel at the centre)"
    )
    headers = ["board", "pitch deg", "vfov deg", "footprint", "ours", "reference", "bilinear"]
    return table(headers, rows, title)


def _views(board: np.ndarray, cameras: list[Camera]) -> dict[str, list[np.ndarray]]:
    """Ours and plain bilinear views of one board; ours gets a copy (it filters in place)."""
    return {
        "ours": list(render_views(board.copy(), cameras)),
        "bilinear": [bilinear(board, camera) for camera in cameras],
    }


def _scores(renders: dict, index: int, pitch: float) -> dict:
    """Aliasing (std per fine board) and contrast kept (coarse board) of view `index`."""
    scores = {"pitch_deg": pitch}
    for method in ("ours", "bilinear"):
        for square in FINE:
            scores[f"std_{square}px_{method}"] = _std(renders[square][method][index])
        scores[f"contrast_{method}"] = _contrast(renders[COARSE][method][index])
    scores["pass"] = bool(
        all(scores[f"std_{s}px_ours"] <= MAX_STD for s in FINE)
        and scores["contrast_ours"] >= MIN_CONTRAST
    )
    return scores


def _table(results: list[dict]) -> str:
    headers = ["pitch deg"]
    for square in FINE:
        headers += [f"std {square}px ours", f"std {square}px bilinear"]
    headers += [f"contrast {COARSE}px ours", f"contrast {COARSE}px bilinear", ""]
    rows = []
    for r in results:
        row = [f"{r['pitch_deg']:g}"]
        for square in FINE:
            row += [f"{r[f'std_{square}px_ours']:.2f}", f"{r[f'std_{square}px_bilinear']:.2f}"]
        row += [
            f"{100 * r['contrast_ours']:.1f}%",
            f"{100 * r['contrast_bilinear']:.1f}%",
            verdict(r["pass"]),
        ]
        rows.append(row)
    title = (
        f"render anti-aliasing: {CROP_SIZE}x{CROP_SIZE} views, vfov {VFOV_DEG:g} deg, of "
        f"{BOARD_WIDTH}x{BOARD_WIDTH // 2} checkerboards (ours targets: std <= {MAX_STD:g}, "
        f"contrast kept >= {100 * MIN_CONTRAST:g}%)"
    )
    return table(headers, rows, title)


def _std(view: np.ndarray) -> float:
    return float(view.astype(np.float64).std())


def _contrast(view: np.ndarray) -> float:
    low, high = np.percentile(view, [5.0, 95.0])
    return float(high - low) / 255.0

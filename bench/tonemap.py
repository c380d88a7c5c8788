"""Bench section "tonemap": float panoramas shown as the file's stored exposure shows them.

For every shared Radiance `.hdr` (without the shared folder: puffin4m.imaging.synth.outdoor),
the 8-bit luma over the sphere (rows weighted by cos latitude) of three renderings:

- stored: the linear values at the file's own exposure, clipped (`ToneMap(curve="clip",
  exposure=1.0)`): what the file looks like, highlights lost;
- before: Reinhard's global operator with his automatic exposure (`ToneMap(curve="reinhard",
  exposure="key")`), which lands every scene on the same mean grey;
- after: the default `ToneMap()`.

Mean (key) and standard deviation (contrast) of each, the share of the sphere clipped at the
stored exposure and the exposure the default chose. A file with at most `max_clipped` of the
sphere clipped as stored is well exposed: the default must keep it within 15% of the stored
mean and at >= 0.85x its contrast. Tiles (stored | before | after, 512 x 256 each) are written
to bench/results/tonemap/<name>.jpg.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from puffin4m.geometry.camera import equirect_row_latitude
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import (
    ToneMap,
    exposure_scale,
    exposure_statistics,
    read_linear,
    tonemap_to_srgb8,
    write_image,
)

from .common import RESULTS_DIR, table, verdict

SHARED = Path("/work/shared/panoramas")
TILE = (512, 256)
RENDERINGS = {
    "stored": ToneMap(curve="clip", exposure=1.0),
    "before": ToneMap(curve="reinhard", exposure="key"),
    "after": ToneMap(),
}
MAX_MEAN_CHANGE = 0.15
MIN_CONTRAST = 0.85


def run(quick: bool) -> dict:
    """Every panorama through the three renderings; print the table, write tiles, return."""
    inputs = {p.stem: read_linear(p) for p in sorted(SHARED.glob("*.hdr"))}
    if not inputs:
        inputs = {"synth_outdoor": synth.outdoor(1024)}
    tiles = RESULTS_DIR / "tonemap"
    tiles.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, linear in inputs.items():
        rows.append(_measure(name, linear, tiles / f"{name}.jpg"))
    print(_table(rows))
    return {"panoramas": rows, "tiles": str(tiles), "renderings": list(RENDERINGS)}


def sphere_luma(rgb8: np.ndarray) -> tuple[float, float]:
    """Mean and standard deviation of the 8-bit Rec. 709 luma over the sphere."""
    luma = rgb8.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    weights = np.cos(equirect_row_latitude(np.arange(luma.shape[0]), luma.shape[0]))
    weights = np.broadcast_to(weights[:, None], luma.shape)
    mean = float(np.average(luma, weights=weights))
    return mean, float(np.sqrt(np.average((luma - mean) ** 2, weights=weights)))


def _measure(name: str, linear: np.ndarray, tile: Path) -> dict:
    default = RENDERINGS["after"]
    stats = exposure_statistics(linear, default.max_clipped)
    rendered = {label: tonemap_to_srgb8(linear, tm) for label, tm in RENDERINGS.items()}
    weights = np.cos(equirect_row_latitude(np.arange(linear.shape[0]), linear.shape[0]))
    clipped = np.average((np.nan_to_num(linear).max(axis=2) > 1.0).mean(axis=1), weights=weights)
    row = {
        "name": name,
        "clipped_stored": float(clipped),
        "exposure": exposure_scale(stats, default),
        "well_exposed": stats.quantile <= 1.0,
    }
    for label, rgb in rendered.items():
        row[f"mean_{label}"], row[f"std_{label}"] = sphere_luma(rgb)
    row["mean_ratio"] = row["mean_after"] / row["mean_stored"]
    row["contrast_ratio"] = row["std_after"] / row["std_stored"]
    row["pass"] = (not row["well_exposed"]) or (
        abs(row["mean_ratio"] - 1.0) <= MAX_MEAN_CHANGE and row["contrast_ratio"] >= MIN_CONTRAST
    )
    small = [cv2.resize(rendered[k], TILE, interpolation=cv2.INTER_AREA) for k in RENDERINGS]
    write_image(tile, np.concatenate(small, axis=1), quality=90)
    return row


def _table(rows: list[dict]) -> str:
    body = [
        [
            r["name"],
            f"{100 * r['clipped_stored']:.1f}%",
            f"{r['exposure']:.3f}",
            *(f"{r[f'mean_{k}']:.1f} / {r[f'std_{k}']:.1f}" for k in RENDERINGS),
            f"{r['mean_ratio']:.2f}",
            f"{r['contrast_ratio']:.2f}",
            verdict(r["pass"]) if r["well_exposed"] else "(rescaled)",
        ]
        for r in rows
    ]
    headers = [
        "panorama",
        "clipped as stored",
        "exposure",
        *(f"{k} mean / std" for k in RENDERINGS),
        "after/stored mean",
        "after/stored std",
        "",
    ]
    title = (
        "tone mapping: 8-bit luma over the sphere; well-exposed files (<= "
        f"{100 * RENDERINGS['after'].max_clipped:g}% clipped as stored) must keep the stored mean "
        f"within {100 * MAX_MEAN_CHANGE:g}% and >= {MIN_CONTRAST:g}x its contrast"
    )
    return table(headers, body, title)

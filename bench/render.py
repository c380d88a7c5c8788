"""Bench section "render": speed, worker memory, anti-aliasing and sharpness of the renderer."""

from __future__ import annotations

from . import render_memory, render_quality, render_sharpness, render_speed
from .panoramas import bench_panorama

WIDTHS = (4096, 8192)


def run(quick: bool) -> dict:
    """The four parts in turn, on the bench panoramas (created on first use)."""
    panoramas = {width: str(bench_panorama(width)) for width in WIDTHS}
    speed = render_speed.run(panoramas, quick)
    print()
    memory = render_memory.run(panoramas[max(WIDTHS)])
    print()
    quality = render_quality.run()
    print()
    sharpness = render_sharpness.run(quick)
    return {"speed": speed, "memory": memory, "antialiasing": quality, "sharpness": sharpness}

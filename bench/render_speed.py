"""Render speed: crops per second per core, end to end, ours against three baselines.

Every (panorama, method) pair is one trial: `crop_panorama` on the file with the 16 bench
cameras (decode, the method's views, JPEG encode, labels). Trials run interleaved, each in
its own worker process (see common.interleaved); per method
the median CPU time per crop is reported (the per-core cost: everything runs on one thread),
and each comparison is the median over rounds of the per-round ratio.
"""

from __future__ import annotations

import functools
import operator

from puffin4m.imaging.panorama_io import probe

from .common import interleaved, median, paired_ratio, table, verdict
from .render_methods import METHODS, VIEWS, bench_cameras, camera_table, crop_panorama

REPEATS = 11
QUICK_REPEATS = 3
LABELS = {
    "ours": "ours",
    "py360convert": "(a) py360convert e2p",
    "geocalib": "(b) GeoCalib script",
    "floor": "(c) floor (1 bilinear remap)",
    "decode": "decode only (reference)",
}

# (label, numerator, denominator, comparison, target per panorama width)
COMPARISONS = (
    (
        "(a) / ours: speedup over py360convert",
        "py360convert",
        "ours",
        operator.ge,
        {4096: 3.0, 8192: 5.0},
    ),
    (
        "(b) / ours: speedup over GeoCalib script",
        "geocalib",
        "ours",
        operator.ge,
        {4096: 3.0, 8192: 3.0},
    ),
    ("ours / (c): cost over the floor", "ours", "floor", operator.le, {4096: 1.5, 8192: 1.5}),
)


def run(panoramas: dict[int, str], quick: bool) -> dict:
    """Time every method on every panorama; print the tables, return the results."""
    cameras = bench_cameras()
    repeats = QUICK_REPEATS if quick else REPEATS
    trials = {
        (width, name): functools.partial(crop_panorama, path, cameras, method)
        for width, path in panoramas.items()
        for name, method in METHODS.items()
    }
    samples = interleaved(trials, repeats)
    results = {
        "views_per_panorama": VIEWS,
        "repeats": repeats,
        "cameras": camera_table(cameras),
        "panoramas": {str(w): _panorama_facts(p) for w, p in panoramas.items()},
        "methods": {f"{w}/{name}": _method_stats(s) for (w, name), s in samples.items()},
        "comparisons": [
            _comparison(samples, width, spec) for width in panoramas for spec in COMPARISONS
        ],
    }
    print(_speed_table(results, repeats))
    print()
    print(_comparison_table(results["comparisons"]))
    return results


def _panorama_facts(path: str) -> dict:
    info = probe(path)
    return {"path": str(path), "width": info.width, "height": info.height}


def _method_stats(samples) -> dict:
    """Per-crop CPU and wall times (ms) of one trial; cpu/wall shows how contended it ran."""
    cpu = [s.cpu * 1000.0 / VIEWS for s in samples]
    ms = median(cpu)
    return {
        "cpu_ms_per_crop": ms,
        "cpu_ms_per_crop_min": min(cpu),
        "cpu_ms_per_crop_all": cpu,
        "wall_ms_per_crop": median(s.wall * 1000.0 / VIEWS for s in samples),
        "crops_per_s_core": 1000.0 / ms,
        "cpu_over_wall": median(s.cpu / s.wall for s in samples),
    }


def _comparison(samples, width: int, spec) -> dict:
    label, numerator, denominator, compare, targets = spec
    ratio = paired_ratio(samples[width, numerator], samples[width, denominator])
    target = targets[width]
    return {
        "panorama_width": width,
        "comparison": label,
        "ratio": ratio,
        "target": f"{'>=' if compare is operator.ge else '<='} {target:g}x",
        "pass": bool(compare(ratio, target)),
    }


def _speed_table(results: dict, repeats: int) -> str:
    rows = []
    for key, stats in results["methods"].items():
        width, name = key.split("/")
        pano = results["panoramas"][width]
        rows.append(
            [
                f"{pano['width']}x{pano['height']}",
                LABELS[name],
                f"{stats['cpu_ms_per_crop']:.1f}",
                f"{stats['cpu_ms_per_crop_min']:.1f}",
                f"{stats['crops_per_s_core']:.1f}",
                f"{stats['wall_ms_per_crop']:.1f}",
                f"{stats['cpu_over_wall']:.2f}",
            ]
        )
    title = (
        f"render speed: {VIEWS} views of 512x512 per panorama, end to end (decode, views, "
        f"JPEG, labels), 1 thread, median of {repeats} interleaved rounds; "
        f"ms/crop = ms per panorama / {VIEWS}"
    )
    headers = [
        "panorama",
        "method",
        "cpu ms/crop",
        "min",
        "crops/s/core",
        "wall ms/crop",
        "cpu/wall",
    ]
    return table(headers, rows, title, left=2)


def _comparison_table(comparisons: list[dict]) -> str:
    rows = [
        [
            f"{c['panorama_width']}",
            c["comparison"],
            f"{c['ratio']:.2f}x",
            c["target"],
            verdict(c["pass"]),
        ]
        for c in comparisons
    ]
    headers = [
        "pano width",
        "comparison (median of per-round CPU-time ratios)",
        "ratio",
        "target",
        "",
    ]
    return table(headers, rows, "render speed ratios", left=2)

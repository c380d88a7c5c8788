"""Bench section "align": gravity accuracy on tilted panoramas, its confidence, and seconds per panorama.

Accuracy (the gravity error is the angle between the estimated and the true up):
- synthetic rooms and street scenes (puffin4m.imaging.synth, 2048 wide; 1024 with --quick) tilted by
  random rotations of 0-60 degrees in random directions, with a random heading;
- the real tilted set: each shared panorama (/work/shared/panoramas, all judged upright by eye)
  as a 2048x1024 copy, and that copy rotated by known random rotations, two per tilt bin of 15
  degrees up to 60 (one with --quick). Per scene class and tilt bin: the equivariance error (the
  estimate on the tilted copy against the estimate on the untilted copy, rotated: the estimator
  alone), the absolute error (against the nominal up: also whatever the capture's own tilt is),
  the no_structure rate, the methods used and CPU seconds per estimate;
- the reliability of the confidence: every tilted copy estimated again with min_confidence 0, its
  confidence against whether its error (equivariance where the untilted copy has an estimate,
  else absolute) is below the estimator's tolerance, as a table and a PNG diagram
  (bench/results/align_reliability.png), and what each min_confidence keeps; and the same for
  estimates at any line count (min_lines 3 as well: what min_confidence alone selects,
  bench/results/align_reliability_any_count.png);
- the shared panoramas as captured: each estimated at its own size, as the align stage reads it
  (a 1k file is analysed at 1k, its copy in the tilted set at 2048), beside its copy's estimate;
- HorizonNet's tilted demo made upright, against HorizonNet's own aligned output;
- HorizonNet's own alignment on the rooms' tilted copies beside ours, when HORIZONNET_DIR names a
  HorizonNet checkout (bench/horizonnet_align.py).
Speed: decode + estimate of one file, CPU seconds on one thread (the per-core cost), median over
interleaved rounds, at 2048x1024 (the budget: 1 s) and 4096x2048.
"""

from __future__ import annotations

import functools
import io
import math
import time
from pathlib import Path

import cv2
import numpy as np
from matplotlib.figure import Figure

from puffin4m.engine.config import AlignConfig
from puffin4m.geometry.camera import WORLD_UP, rot_x, rot_y
from puffin4m.imaging import alignment, synth
from puffin4m.imaging.panorama_io import probe, read_panorama
from puffin4m.stages.align import upright_panorama

from . import horizonnet_align
from .common import RESULTS_DIR, interleaved, median, table, verdict
from .panoramas import bench_panorama

SHARED = Path("/work/shared/panoramas")
MAX_TILT_DEG = 60.0
SPEED_WIDTHS = (2048, 4096)
SPEED_TARGET_S = {2048: 1.0, 4096: 3.0}
SYNTHETIC_TARGET = {"median": 0.2, "p95": 0.5}
SET_WIDTH = 2048
TILT_BINS = ((0, 15), (15, 30), (30, 45), (45, 60))
TILT_LABELS = [f"{low}-{high}" for low, high in TILT_BINS]
# built scenes are rooms, streets and squares: the room and street classes together, whose
# equivariance must meet the target in every tilt bin
STRUCTURED = "built"
BUILT_TARGET = {"median": 0.1, "p90": 0.3}  # equivariance, degrees
HORIZON_TARGET = 0.3  # degrees
RELIABILITY_BINS = 5
# the records' estimates whose confidence is checked: their settings and diagram
RELIABILITY_ESTIMATES = {
    "loose": ("min_confidence 0", "align_reliability.png"),
    "any_count": ("min_confidence 0, min_lines 3", "align_reliability_any_count.png"),
}
SELECTION_THRESHOLDS = (0.0, 0.3, 0.5, 0.7, 0.9)
ABBREVIATIONS = {alignment.METHOD: "L", alignment.HORIZON_METHOD: "H"}
# the shared panoramas by class of scene: lines are expected in rooms and in streets and squares,
# a horizon (sea, lake shore, flat land) in "horizon" ones, neither for sure in "natural" ones
CLASSES = ("room", "street", "horizon", "natural")
SCENES = {
    "horizonnet_demo_aligned_indoor.png": "room",
    "lgtnet_demo_bathroom_indoor.png": "room",
    "threejs_2294472375_hut_indoor.jpg": "room",
    "polyhaven_royal_esplanade_1k.hdr": "room",
    "aframe_louvre_outdoor_night.jpg": "street",
    "polyhaven_venice_sunset_1k.hdr": "street",
    "polyhaven_pedestrian_overpass_1k.hdr": "street",
    "aframe_lake_outdoor.jpg": "horizon",
    "polyhaven_blouberg_sunrise_2_1k.hdr": "horizon",
    "polyhaven_quarry_01_1k.hdr": "horizon",
    "aframe_puydesancy_outdoor.jpg": "natural",
    "pannellum_examplepano_jordanpond_outdoor.jpg": "natural",
    "polyhaven_moonless_golf_1k.hdr": "natural",
    "polyhaven_spruit_sunrise_1k.hdr": "natural",
}


def random_tilt(rng: np.random.Generator) -> np.ndarray:
    """R_align of a panorama tilted by U[0, 60] degrees towards a random azimuth, random heading."""
    tilt = rng.uniform(0, math.radians(MAX_TILT_DEG))
    azimuth, heading = rng.uniform(0, 2 * math.pi, 2)
    return rot_y(azimuth) @ rot_x(tilt) @ rot_y(heading - azimuth)


def error_deg(up: np.ndarray | None, truth: np.ndarray) -> float:
    """Angle between an estimated up (None: no estimate) and the truth, degrees."""
    if up is None:
        return math.nan
    return math.degrees(math.acos(np.clip(up @ truth / np.linalg.norm(truth), -1.0, 1.0)))


def _stats(errors: list[float]) -> dict:
    found = [e for e in errors if not math.isnan(e)]
    if not found:
        return {"count": len(errors), "ok": 0}
    return {
        "count": len(errors),
        "ok": len(found),
        "median": median(found),
        "p95": float(np.percentile(found, 95)),
        "max": max(found),
    }


def synthetic_accuracy(quick: bool) -> dict:
    """Errors on tilted synthetic scenes, per scene kind and together."""
    rng = np.random.default_rng(3)
    width, count = (1024, 6) if quick else (2048, 20)
    errors = {"room": [], "outdoor": []}
    for index in range(count):
        for kind, scene in (("room", synth.room), ("outdoor", synth.outdoor)):
            rotation = random_tilt(rng)
            image = synth.to_srgb8(scene(width, 1000 + index, rotation))
            errors[kind].append(
                error_deg(alignment.estimate_gravity(image).up, rotation.T @ WORLD_UP)
            )
    errors["all"] = errors["room"] + errors["outdoor"]
    results = {kind: _stats(values) for kind, values in errors.items()}
    rows = [
        [kind, s["count"], s["ok"], f"{s['median']:.3f}", f"{s['p95']:.3f}", f"{s['max']:.3f}"]
        for kind, s in results.items()
    ]
    total = results["all"]
    passed = (
        total["ok"] == total["count"]
        and total["median"] <= SYNTHETIC_TARGET["median"]
        and total["p95"] <= SYNTHETIC_TARGET["p95"]
    )
    print(
        table(
            ["scenes", "panoramas", "ok", "median deg", "p95 deg", "max deg"],
            rows,
            f"synthetic, {width} wide, tilts 0-{MAX_TILT_DEG:.0f} deg: target median <= "
            f"{SYNTHETIC_TARGET['median']}, p95 <= {SYNTHETIC_TARGET['p95']}: "
            f"{verdict(passed)}",
        )
    )
    return {"width": width, "errors_deg": errors, "stats": results, "pass": passed}


def tilted_copies(rng: np.random.Generator, per_bin: int) -> list[np.ndarray]:
    """R_align of the tilted copies of one panorama: `per_bin` per tilt bin, towards random
    azimuths, with random headings."""
    rotations = []
    for low, high in TILT_BINS:
        for _ in range(per_bin):
            tilt = math.radians(rng.uniform(low, high))
            azimuth, heading = rng.uniform(0, 2 * math.pi, 2)
            rotations.append(rot_y(azimuth) @ rot_x(tilt) @ rot_y(heading - azimuth))
    return rotations


def bench_copy(rgb: np.ndarray) -> np.ndarray:
    """The panorama at SET_WIDTH (area-averaged down, or cubic up from a 1k file)."""
    if rgb.shape[1] == SET_WIDTH:
        return rgb
    interpolation = cv2.INTER_AREA if rgb.shape[1] > SET_WIDTH else cv2.INTER_CUBIC
    return cv2.resize(rgb, (SET_WIDTH, SET_WIDTH // 2), interpolation=interpolation)


def timed_estimate(rgb: np.ndarray, settings: AlignConfig) -> tuple[alignment.Gravity, float]:
    start = time.process_time()
    gravity = alignment.estimate_gravity(rgb, settings)
    return gravity, time.process_time() - start


def at_any_count(image: np.ndarray, estimate: alignment.Gravity) -> alignment.Gravity:
    """The estimate of `image` with min_confidence 0 and min_lines 3: `estimate` itself when
    lines gave it (with enough segments for min_lines and min_confidence, the count does not
    matter), else made again."""
    if estimate.status == "ok" and estimate.method == alignment.METHOD:
        return estimate
    return alignment.estimate_gravity(image, AlignConfig(min_confidence=0.0, min_lines=3))


def tilted_set(quick: bool) -> list[dict]:
    """Every estimate on the real tilted set (module docstring), one record per tilted copy."""
    rng = np.random.default_rng(15)
    unfiltered = AlignConfig(min_confidence=0.0)
    records = []
    for name, kind in SCENES.items():
        rotations = tilted_copies(rng, 2)  # drawn in full either way: --quick uses a subset
        if not (SHARED / name).is_file():
            continue
        base = bench_copy(read_panorama(SHARED / name).rgb)
        own, _ = timed_estimate(base, AlignConfig())
        own_any_count = at_any_count(base, own)
        for index, rotation in enumerate(rotations):
            if quick and index % 2:
                continue
            image = upright_panorama(base, rotation.T)  # its R_align is `rotation`
            gravity, seconds = timed_estimate(image, AlignConfig())
            loose = alignment.estimate_gravity(image, unfiltered)
            few = at_any_count(image, loose)
            own_up = None if own.up is None else rotation.T @ own.up
            few_up = rotation.T @ (WORLD_UP if own_any_count.up is None else own_any_count.up)
            records.append(
                {
                    "name": name,
                    "kind": kind,
                    "tilt_deg": error_deg(rotation.T @ WORLD_UP, WORLD_UP),
                    "untilted_tilt_deg": error_deg(own.up, WORLD_UP),
                    "bin": index // 2,
                    "rotation": rotation.tolist(),
                    "status": gravity.status,
                    "method": gravity.method,
                    "confidence": gravity.confidence,
                    "seconds": seconds,
                    "absolute_deg": error_deg(gravity.up, rotation.T @ WORLD_UP),
                    "equivariance_deg": math.nan
                    if own_up is None
                    else error_deg(gravity.up, own_up),
                    "loose_confidence": loose.confidence,
                    "loose_method": loose.method,
                    "loose_error_deg": error_deg(
                        loose.up, rotation.T @ WORLD_UP if own_up is None else own_up
                    ),
                    "any_count_confidence": few.confidence,
                    "any_count_method": few.method,
                    "any_count_error_deg": error_deg(few.up, few_up),
                }
            )
    return records


def _percentiles(values: list[float]) -> tuple[float, float]:
    found = [v for v in values if not math.isnan(v)]
    if not found:
        return math.nan, math.nan
    return float(np.median(found)), float(np.percentile(found, 90))


def real_accuracy(quick: bool) -> dict:
    """The bench table of the real tilted set per scene class and tilt bin, and the targets."""
    records = tilted_set(quick)
    if not records:
        print(f"real panoramas: {SHARED} is absent, skipped")
        return {}
    rows, cells = [], {}
    groups = [(kind, b) for kind in CLASSES for b in range(len(TILT_BINS))]
    groups += [(kind, None) for kind in CLASSES]
    groups += [(STRUCTURED, b) for b in range(len(TILT_BINS))] + [(STRUCTURED, None)]
    for kind, b in groups:
        kinds = ("room", "street") if kind == STRUCTURED else (kind,)
        chosen = [r for r in records if r["kind"] in kinds and (b is None or r["bin"] == b)]
        if not chosen:
            continue
        equivariance = _percentiles([r["equivariance_deg"] for r in chosen])
        absolute = _percentiles([r["absolute_deg"] for r in chosen])
        methods = sorted({r["method"] for r in chosen if r["status"] == "ok"})
        cell = {
            "count": len(chosen),
            "equivariance_median_p90": equivariance,
            "absolute_median_p90": absolute,
            "no_structure_rate": float(np.mean([r["status"] != "ok" for r in chosen])),
            "seconds_median": median(r["seconds"] for r in chosen),
            "methods": methods,
        }
        cells[f"{kind} {'all' if b is None else TILT_LABELS[b]}"] = cell
        rows.append(
            [
                kind,
                "all" if b is None else TILT_LABELS[b],
                len(chosen),
                _cell(equivariance[0], 3),
                _cell(equivariance[1], 3),
                _cell(absolute[0], 3),
                _cell(absolute[1], 3),
                f"{cell['no_structure_rate']:.2f}",
                f"{cell['seconds_median']:.2f}",
                ",".join(ABBREVIATIONS[m] for m in methods) or "-",
            ]
        )
    structured = [cells[f"{STRUCTURED} {label}"] for label in TILT_LABELS + ["all"]]
    passed = all(
        cell["equivariance_median_p90"][0] <= BUILT_TARGET["median"]
        and cell["equivariance_median_p90"][1] <= BUILT_TARGET["p90"]
        for cell in structured
    )
    print(
        table(
            [
                "scenes",
                "tilt deg",
                "n",
                "equi med",
                "equi p90",
                "abs med",
                "abs p90",
                "no_structure",
                "s/pano",
                "methods",
            ],
            rows,
            f"real tilted set, {SET_WIDTH}x{SET_WIDTH // 2} copies, errors in degrees (equi: "
            "against the rotated estimate on the untilted copy; abs: against the nominal up); "
            "methods: L lines, H horizon",
            left=2,
        )
    )
    print(
        f"{STRUCTURED} equivariance in every tilt bin and over all: target median <= "
        f"{BUILT_TARGET['median']}, p90 <= {BUILT_TARGET['p90']}: {verdict(passed)}"
    )
    horizon = [r for r in records if r["kind"] == "horizon"]
    horizon_ok = [r["absolute_deg"] for r in horizon if r["status"] == "ok"]
    within = sum(e <= HORIZON_TARGET for e in horizon_ok)
    print(
        f"horizon scenes: {len(horizon_ok)}/{len(horizon)} aligned, {within} of them within "
        f"{HORIZON_TARGET} deg of the nominal up"
    )
    print()
    reliability = confidence_reliability(records, "loose")
    print()
    any_count = confidence_reliability(records, "any_count")
    return {
        "width": SET_WIDTH,
        "records": records,
        "cells": cells,
        "reliability": reliability,
        "reliability_any_count": any_count,
        "pass": bool(passed),
    }


def confidence_reliability(records: list[dict], estimate: str) -> dict:
    """Predicted against actual for one of the records' RELIABILITY_ESTIMATES: per confidence bin
    the share of estimates within the tolerance, and what each min_confidence keeps; the diagram
    as a PNG in bench/results."""
    settings, png = RELIABILITY_ESTIMATES[estimate]
    tolerance = math.degrees(alignment.TOLERANCE)
    scored = [
        {key: r[f"{estimate}_{key}"] for key in ("confidence", "method", "error_deg")}
        for r in records
        if not math.isnan(r[f"{estimate}_error_deg"])
    ]
    confidence = np.array([r["confidence"] for r in scored])
    within = np.array([r["error_deg"] <= tolerance for r in scored])
    edges = np.linspace(0.0, 1.0, RELIABILITY_BINS + 1)
    index = np.clip(np.digitize(confidence, edges) - 1, 0, RELIABILITY_BINS - 1)
    bins = []
    for b in range(RELIABILITY_BINS):
        members = index == b
        if members.any():
            bins.append(
                {
                    "range": (float(edges[b]), float(edges[b + 1])),
                    "count": int(members.sum()),
                    "mean_confidence": float(confidence[members].mean()),
                    "within_tolerance": float(within[members].mean()),
                }
            )
    print(
        table(
            ["confidence", "n", "mean predicted", f"share within {tolerance:g} deg"],
            [
                [
                    f"{b['range'][0]:.1f}-{b['range'][1]:.1f}",
                    b["count"],
                    f"{b['mean_confidence']:.2f}",
                    f"{b['within_tolerance']:.2f}",
                ]
                for b in bins
            ],
            f"confidence reliability over {len(scored)} estimates ({settings})",
        )
    )
    selection = []
    for threshold in SELECTION_THRESHOLDS:
        kept = [r["error_deg"] for r in scored if r["confidence"] >= threshold]
        selection.append(
            {
                "min_confidence": threshold,
                "kept": len(kept),
                "median_deg": _percentiles(kept)[0],
                "p90_deg": _percentiles(kept)[1],
            }
        )
    print()
    print(
        table(
            ["min_confidence", "kept", "median deg", "p90 deg"],
            [
                [
                    f"{s['min_confidence']:g}",
                    f"{s['kept']}/{len(scored)}",
                    _cell(s["median_deg"], 3),
                    _cell(s["p90_deg"], 3),
                ]
                for s in selection
            ],
            f"what min_confidence selects ({settings})",
        )
    )
    path = RESULTS_DIR / png
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(reliability_png(bins, scored, tolerance))
    print(f"reliability diagram: {path}")
    return {"bins": bins, "selection": selection, "png": str(path)}


def reliability_png(bins: list[dict], scored: list[dict], tolerance: float) -> bytes:
    """Left: share within the tolerance against mean confidence per bin (the diagonal is a
    calibrated confidence); right: every estimate's error against its confidence."""
    figure = Figure(figsize=(10, 4.5))
    left, right = figure.subplots(1, 2)
    left.plot([0, 1], [0, 1], color="grey", linestyle="--", label="calibrated")
    left.plot(
        [b["mean_confidence"] for b in bins],
        [b["within_tolerance"] for b in bins],
        marker="o",
        label="estimates",
    )
    for b in bins:
        left.annotate(
            str(b["count"]),
            (b["mean_confidence"], b["within_tolerance"]),
            textcoords="offset points",
            xytext=(4, -10),
            fontsize=8,
        )
    left.set(
        xlim=(0, 1),
        ylim=(0, 1.02),
        xlabel="predicted confidence",
        ylabel=f"share with error < {tolerance:g} deg",
        title="reliability",
    )
    left.legend(loc="upper left")
    for method, marker in ((alignment.METHOD, "o"), (alignment.HORIZON_METHOD, "^")):
        chosen = [r for r in scored if r["method"] == method]
        right.scatter(
            [r["confidence"] for r in chosen],
            [max(r["error_deg"], 1e-3) for r in chosen],
            marker=marker,
            s=16,
            label=method,
        )
    right.axhline(tolerance, color="grey", linestyle="--")
    right.set(
        yscale="log",
        xlim=(0, 1),
        xlabel="predicted confidence",
        ylabel="error, deg",
        title="every estimate",
    )
    right.legend(loc="upper right")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100, bbox_inches="tight")
    return buffer.getvalue()


def _cell(value: float | None, digits: int = 2) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def horizonnet_pair() -> dict:
    """HorizonNet's tilted demo against HorizonNet's own aligned output: the angle between our
    vertical and HorizonNet's (our estimate on their upright copy, whose up is theirs), our tilt
    of the tilted file, and, made upright by us, the mean absolute grey difference from theirs at
    the best yaw (a column shift)."""
    tilted_path, aligned_path = (
        SHARED / "horizonnet_demo_tilted_indoor.png",
        SHARED / "horizonnet_demo_aligned_indoor.png",
    )
    if not tilted_path.is_file():
        return {}
    source, reference = read_panorama(tilted_path).rgb, read_panorama(aligned_path).rgb
    gravity, theirs = alignment.estimate_gravity(source), alignment.estimate_gravity(reference)
    if gravity.status != "ok" or theirs.status != "ok":
        print(
            f"HorizonNet demo: {gravity.status} / {theirs.status}: {gravity.reason or theirs.reason}"
        )
        return {"status": [gravity.status, theirs.status]}
    upright = upright_panorama(source, gravity.rotation)
    grey = lambda image: image.astype(float).mean(axis=2)
    spectrum = np.fft.rfft(grey(upright), axis=1) * np.conj(np.fft.rfft(grey(reference), axis=1))
    shift = int(np.argmax(np.fft.irfft(spectrum.sum(axis=0), n=upright.shape[1])))
    shifted = np.roll(grey(reference), shift, axis=1)
    difference = lambda image: float(np.abs(grey(image) - shifted).mean())
    results = {
        "estimated_tilt_deg": math.degrees(gravity.tilt),
        "confidence": gravity.confidence,
        "against_horizonnet_deg": math.degrees(theirs.tilt),
        "yaw_shift_px": shift,
        "difference_upright": difference(upright),
        "difference_tilted": difference(source),
    }
    print(
        f"HorizonNet demo: our vertical is {results['against_horizonnet_deg']:.3f} deg from "
        f"HorizonNet's (our tilt of their aligned output); tilted file: tilt "
        f"{results['estimated_tilt_deg']:.2f} deg, confidence {gravity.confidence:.2f}; made "
        f"upright it differs from their output by {results['difference_upright']:.2f} grey "
        f"levels at the best yaw ({shift} px), against {results['difference_tilted']:.2f} as "
        "captured"
    )
    return results


def horizonnet_baseline(records: list[dict]) -> dict:
    """The rooms' equivariance per tilt bin, ours and HorizonNet's (bench.horizonnet_align), on
    the copies we estimate; and HorizonNet's on the copies we call no_structure."""
    rooms = [r for r in records if r["kind"] == "room"]
    aligner = horizonnet_align.load_aligner() if rooms else "no room copies"
    if isinstance(aligner, str):
        print(f"HorizonNet baseline: skipped ({aligner})")
        return {"skipped": aligner}
    theirs, seconds = [], []
    for name in dict.fromkeys(r["name"] for r in rooms):
        chosen = [r for r in rooms if r["name"] == name]
        base = bench_copy(read_panorama(SHARED / name).rgb)
        rotations = [np.array(r["rotation"]) for r in chosen]
        errors, spent = horizonnet_align.their_equivariance(aligner, base, rotations)
        theirs += [(r, e) for r, e in zip(chosen, errors)]
        seconds += spent
    cells, rows = {}, []
    for b, label in list(enumerate(TILT_LABELS)) + [(None, "all")]:
        paired = [
            (r, e)
            for r, e in theirs
            if not math.isnan(r["equivariance_deg"]) and (b is None or r["bin"] == b)
        ]
        ours = _percentiles([r["equivariance_deg"] for r, _ in paired])
        their = _percentiles([e for _, e in paired])
        cells[label] = {"count": len(paired), "ours_median_p90": ours, "theirs_median_p90": their}
        rows.append([label, len(paired), *(_cell(v, 3) for v in ours + their)])
    refused = [e for r, e in theirs if math.isnan(r["equivariance_deg"])]
    low_tilts = [cells[label] for label in TILT_LABELS[:2]]
    passed = all(
        cell["ours_median_p90"][k] <= cell["theirs_median_p90"][k]
        for cell in low_tilts
        for k in (0, 1)
    )
    print(
        table(
            ["tilt deg", "n", "ours med", "ours p90", "HorizonNet med", "HorizonNet p90"],
            rows,
            f"rooms of the real tilted set, equivariance in degrees on the copies we estimate: "
            f"ours at {SET_WIDTH}x{SET_WIDTH // 2}, HorizonNet's pano_lsd_align at "
            f"{horizonnet_align.INPUT_SIZE[0]}x{horizonnet_align.INPUT_SIZE[1]} "
            f"({median(seconds):.2f} CPU s per panorama)",
        )
    )
    if refused:
        print(
            f"on the {len(refused)} copies we call no_structure, HorizonNet's median is "
            f"{median(refused):.3f} deg"
        )
    print(f"ours at least as precise as HorizonNet at tilts up to 30 deg: {verdict(passed)}")
    return {
        "cells": cells,
        "no_structure_copies_median_deg": median(refused) if refused else None,
        "seconds_median": median(seconds),
        "pass": passed,
    }


def estimate_file(path: str) -> None:
    """What one panorama costs the align stage: decode, then estimate."""
    alignment.estimate_gravity(read_panorama(path).rgb)


def speed(quick: bool) -> dict:
    """CPU seconds per panorama (one thread) at each width, interleaved rounds."""
    paths = {width: str(bench_panorama(width)) for width in SPEED_WIDTHS}
    samples = interleaved(
        {w: functools.partial(estimate_file, p) for w, p in paths.items()},
        repeats=3 if quick else 7,
    )
    results = {}
    for width, runs in samples.items():
        info = probe(paths[width])
        cpu, wall = median(s.cpu for s in runs), median(s.wall for s in runs)
        results[width] = {
            "path": paths[width],
            "size": f"{info.width}x{info.height}",
            "cpu_s": cpu,
            "wall_s": wall,
            "target_s": SPEED_TARGET_S[width],
            "pass": cpu < SPEED_TARGET_S[width],
        }
    print(
        table(
            ["panorama", "size", "cpu s", "wall s", "target", ""],
            [
                [
                    Path(r["path"]).name,
                    r["size"],
                    f"{r['cpu_s']:.2f}",
                    f"{r['wall_s']:.2f}",
                    f"< {r['target_s']:g} s",
                    verdict(r["pass"]),
                ]
                for r in results.values()
            ],
            "seconds per panorama (decode + estimate, one thread)",
        )
    )
    return results


def as_captured(records: list[dict]) -> dict:
    """Each shared panorama estimated at its own size, as the align stage reads it, beside the
    estimate on its SET_WIDTH copy in the tilted set's `records` (a 1k file is analysed at 1k,
    its copy at SET_WIDTH); the reasons of those without an estimate."""
    copy_tilt = {r["name"]: r["untilted_tilt_deg"] for r in records}
    results, rows = {}, []
    for name, kind in SCENES.items():
        if name not in copy_tilt:
            continue
        rgb = read_panorama(SHARED / name).rgb
        captured = alignment.estimate_gravity(rgb)
        results[name] = {
            "kind": kind,
            "size": f"{rgb.shape[1]}x{rgb.shape[0]}",
            "status": captured.status,
            "method": captured.method,
            "tilt_deg": error_deg(captured.up, WORLD_UP),
            "confidence": captured.confidence,
            "reason": captured.reason,
            "copy_tilt_deg": copy_tilt[name],
        }
        rows.append(
            [
                name,
                kind,
                results[name]["size"],
                captured.status,
                ABBREVIATIONS[captured.method],
                f"{results[name]['tilt_deg']:.3f}",
                f"{captured.confidence:.2f}",
                f"{copy_tilt[name]:.3f}",
            ]
        )
    if rows:
        print(
            table(
                ["panorama", "class", "size", "status", "method", "tilt deg", "conf", "copy tilt"],
                rows,
                f"the shared panoramas as captured (all judged upright by eye: the tilt is the "
                f"estimate's distance from the nominal up), and their {SET_WIDTH}-wide copies",
                left=2,
            )
        )
        for name, result in results.items():
            if result["reason"]:
                print(f"  {name}: {result['reason']}")
    return results


def run(quick: bool) -> dict:
    results = {"speed": speed(quick)}
    print()
    results["synthetic"] = synthetic_accuracy(quick)
    print()
    results["real"] = real_accuracy(quick)
    print()
    results["captured"] = as_captured(results["real"].get("records", []))
    print()
    results["horizonnet"] = horizonnet_pair()
    print()
    results["horizonnet_baseline"] = horizonnet_baseline(results["real"].get("records", []))
    return results

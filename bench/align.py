"""Bench section "align": gravity accuracy on tilted panoramas, and seconds per panorama.

Accuracy (the gravity error is the angle between the estimated and the true up):
- synthetic rooms and street scenes (puffin4m.imaging.synth, 2048 wide; 1024 with --quick) tilted by
  random rotations of 0-60 degrees in random directions, with a random heading;
- the real panoramas of /work/shared/panoramas, judged upright, rotated by random tilts of 0-60
  degrees (upright_panorama): the error against their nominal up, and against the estimate on
  the untilted file (their own residual tilt is unknown, so this isolates the estimator);
- HorizonNet's tilted demo made upright against HorizonNet's own aligned output.
Speed: decode + estimate of one file, CPU seconds on one thread (the per-core cost), median over
interleaved rounds, at 1024x512 and 4096x2048.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from puffin4m.geometry.camera import WORLD_UP, rot_x, rot_y
from puffin4m.imaging import alignment, synth
from puffin4m.imaging.panorama_io import probe, read_panorama
from puffin4m.stages.align import upright_panorama

from .common import interleaved, median, table, verdict
from .panoramas import bench_panorama

SHARED = Path("/work/shared/panoramas")
MAX_TILT_DEG = 60.0
SPEED_WIDTHS = (1024, 4096)
SPEED_TARGET_S = {1024: 1.0, 4096: 3.0}
SYNTHETIC_TARGET = {"median": 0.2, "p95": 0.5}
REAL_TARGET_MEDIAN = 0.3
# the shared panoramas by kind of scene: lines are expected in indoor and built ones only
SCENES = {
    "horizonnet_demo_aligned_indoor.png": "indoor",
    "lgtnet_demo_bathroom_indoor.png": "indoor",
    "threejs_2294472375_hut_indoor.jpg": "indoor",
    "polyhaven_royal_esplanade_1k.hdr": "indoor",
    "aframe_louvre_outdoor_night.jpg": "built",
    "polyhaven_venice_sunset_1k.hdr": "built",
    "polyhaven_pedestrian_overpass_1k.hdr": "built",
    "aframe_lake_outdoor.jpg": "natural",
    "aframe_puydesancy_outdoor.jpg": "natural",
    "pannellum_examplepano_jordanpond_outdoor.jpg": "natural",
    "polyhaven_blouberg_sunrise_2_1k.hdr": "natural",
    "polyhaven_moonless_golf_1k.hdr": "natural",
    "polyhaven_quarry_01_1k.hdr": "natural",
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


def real_accuracy(quick: bool) -> dict:
    """Errors on the shared panoramas rotated by random tilts, per file and per kind of scene."""
    rng = np.random.default_rng(4)
    tilts = 2 if quick else 8
    per_file, by_kind = {}, {kind: {"nominal": [], "own": []} for kind in set(SCENES.values())}
    for name, kind in SCENES.items():
        if not (SHARED / name).is_file():
            continue
        rgb = read_panorama(SHARED / name).rgb
        own = alignment.estimate_gravity(rgb).up
        nominal, relative = [], []
        for _ in range(tilts):
            rotation = random_tilt(rng)
            up = alignment.estimate_gravity(upright_panorama(rgb, rotation.T)).up
            nominal.append(error_deg(up, rotation.T @ WORLD_UP))
            relative.append(math.nan if own is None else error_deg(up, rotation.T @ own))
        per_file[name] = {
            "kind": kind,
            "nominal_deg": nominal,
            "own_deg": relative,
            "untilted_tilt_deg": error_deg(own, WORLD_UP),
        }
        by_kind[kind]["nominal"] += nominal
        by_kind[kind]["own"] += relative
    if not per_file:
        print(f"real panoramas: {SHARED} is absent, skipped")
        return {}
    rows = []
    for name, entry in per_file.items():
        nominal, relative = _stats(entry["nominal_deg"]), _stats(entry["own_deg"])
        rows.append(
            [
                name,
                entry["kind"],
                f"{nominal['ok']}/{nominal['count']}",
                _cell(entry["untilted_tilt_deg"]),
                _cell(nominal.get("median")),
                _cell(nominal.get("max")),
                _cell(relative.get("median")),
            ]
        )
    structured = by_kind["indoor"]["nominal"] + by_kind["built"]["nominal"]
    summary = {
        kind: {"nominal": _stats(v["nominal"]), "own": _stats(v["own"])}
        for kind, v in by_kind.items()
    }
    summary["indoor+built"] = {
        "nominal": _stats(structured),
        "own": _stats(by_kind["indoor"]["own"] + by_kind["built"]["own"]),
    }
    target = summary["indoor+built"]["nominal"].get("median", math.inf)
    print(
        table(
            ["panorama", "kind", "ok", "untilted tilt", "median deg", "max deg", "median vs own"],
            rows,
            f"real panoramas x {tilts} random tilts 0-{MAX_TILT_DEG:.0f} deg (errors against "
            "the nominal up; 'vs own': against the estimate on the untilted file)",
        )
    )
    print()
    print(
        table(
            ["scenes", "ok", "median deg", "p95 deg", "median vs own"],
            [
                [
                    kind,
                    f"{s['nominal']['ok']}/{s['nominal']['count']}",
                    _cell(s["nominal"].get("median")),
                    _cell(s["nominal"].get("p95")),
                    _cell(s["own"].get("median")),
                ]
                for kind, s in summary.items()
            ],
            f"by kind: target median <= {REAL_TARGET_MEDIAN} on indoor+built "
            f"({verdict(target <= REAL_TARGET_MEDIAN)}); natural: that, or no_structure",
        )
    )
    return {
        "tilts_per_file": tilts,
        "files": per_file,
        "summary": summary,
        "pass": bool(target <= REAL_TARGET_MEDIAN),
    }


def _cell(value: float | None) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.2f}"


def horizonnet_pair() -> dict:
    """HorizonNet's tilted demo made upright vs HorizonNet's aligned output, up to yaw: the
    mean absolute grey difference at the best yaw (a column shift), and each file's tilt."""
    tilted_path, aligned_path = (
        SHARED / "horizonnet_demo_tilted_indoor.png",
        SHARED / "horizonnet_demo_aligned_indoor.png",
    )
    if not tilted_path.is_file():
        return {}
    source, reference = read_panorama(tilted_path).rgb, read_panorama(aligned_path).rgb
    gravity = alignment.estimate_gravity(source)
    upright = upright_panorama(source, gravity.rotation)
    grey = lambda image: image.astype(float).mean(axis=2)
    spectrum = np.fft.rfft(grey(upright), axis=1) * np.conj(np.fft.rfft(grey(reference), axis=1))
    shift = int(np.argmax(np.fft.irfft(spectrum.sum(axis=0), n=upright.shape[1])))
    shifted = np.roll(grey(reference), shift, axis=1)
    difference = lambda image: float(np.abs(grey(image) - shifted).mean())
    results = {
        "estimated_tilt_deg": math.degrees(gravity.tilt),
        "yaw_shift_px": shift,
        "difference_upright": difference(upright),
        "difference_tilted": difference(source),
        "tilt_left_in_reference_deg": math.degrees(alignment.estimate_gravity(reference).tilt),
    }
    print(
        f"HorizonNet demo: estimated tilt {results['estimated_tilt_deg']:.2f} deg; made "
        f"upright, it differs from HorizonNet's aligned output by "
        f"{results['difference_upright']:.2f} grey levels on average at the best yaw "
        f"({shift} px), against {results['difference_tilted']:.2f} as captured; HorizonNet's "
        f"output is {results['tilt_left_in_reference_deg']:.2f} deg from upright by our estimate"
    )
    return results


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


def run(quick: bool) -> dict:
    results = {"speed": speed(quick)}
    print()
    results["synthetic"] = synthetic_accuracy(quick)
    print()
    results["real"] = real_accuracy(quick)
    print()
    results["horizonnet"] = horizonnet_pair()
    return results

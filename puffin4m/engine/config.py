"""Pipeline configuration: one TOML file (see `pipelines/`) read into frozen dataclasses.

Every key of every section is checked when the file is read, before any stage runs: unknown
keys (a typo never silently falls back to a default), types and ranges (`RULES`), each error
naming `section.key`, what was expected and what was given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from puffin4m.engine.errors import ConfigError

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib


@dataclass(frozen=True)
class PanoramaLimits:
    """What a panorama must satisfy to be used, all checked from the header alone."""

    min_height: int = 128  # minimum panorama height in pixels
    max_pixels: int = 2**28  # decompression-bomb guard on W * H
    aspect_slack: int = 1  # equirectangular: |W - 2H| <= slack pixels


TONE_CURVE_NAMES = ("knee", "reinhard", "aces", "clip")  # imaging.panorama_io.TONE_CURVES
EXPOSURES = ("stored", "key")


@dataclass(frozen=True)
class ToneMap:
    """How float (linear) inputs become sRGB: an exposure (a scale), a tone curve, the sRGB OETF.

    Exposure:
    - "stored": the file's own exposure, which keeps the scene's key (a night stays a night),
      unless it is badly exposed. With q the brightest channel's quantile at 1 - max_clipped
      over the sphere (rows weighted by cos latitude): q > 1 (over-exposed: more than
      max_clipped of the sphere clips) gives the scale 1 / q, which leaves exactly max_clipped
      above 1; q < 2^-dark_stops (under-exposed: all but max_clipped of the sphere lies more than
      dark_stops stops below white) gives 2^-dark_stops / q; otherwise the scale is 1.
    - "key": Reinhard et al. 2002's automatic exposure, key / log-average luminance (eq. 1-2,
      with delta 1e-6): every scene lands on the same mean grey, whatever its input scale.
    - a number: that scale (1.0: the stored exposure, never changed).
    Tone curve on the exposed values x, where white is the exposed value mapped to pure white
    (None: the exposed peak luminance), and L = 0.2126 R + 0.7152 G + 0.0722 B (Rec. 709):
    - "knee": per channel, x below `knee` kept as it is and above it an extended-Reinhard
      shoulder, y = k + (1 - k) t (1 + t / t_w^2) / (1 + t) with t = (x - k) / (1 - k) and t_w
      the same of white (slope 1 at the knee): the stored look, highlights rolled off.
    - "reinhard": the extended operator (eq. 4) on luminance, L_d = L (1 + L / white^2) / (1 + L),
      each pixel's RGB scaled by L_d / L.
    - "aces": per channel, Narkowicz's 2015 fit of the ACES filmic curve,
      x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14).
    - "clip": none.
    The result is clipped to [0, 1], encoded with the sRGB OETF and rounded to uint8.
    """

    curve: str = "knee"
    exposure: str | float = "stored"
    white: float | None = None
    knee: float = 0.6  # "knee": values below it are kept
    max_clipped: float = 0.1  # "stored": the share of the sphere allowed above 1
    dark_stops: float = 6.0  # "stored": how far below white all but max_clipped may lie
    key: float = 0.18  # "key": where the log-average luminance lands

    def __post_init__(self) -> None:
        exposure_ok = self.exposure in EXPOSURES or (
            not isinstance(self.exposure, (str, bool)) and self.exposure > 0
        )
        checks = (
            (self.curve in TONE_CURVE_NAMES, f"curve must be one of {TONE_CURVE_NAMES}"),
            (exposure_ok, f"exposure must be one of {EXPOSURES} or a number > 0"),
            (self.white is None or self.white > 0, "white must be > 0 or None"),
            (0 < self.knee < 1, "knee must be in (0, 1)"),
            (0 < self.max_clipped < 1, "max_clipped must be in (0, 1)"),
            (self.dark_stops > 0, "dark_stops must be > 0"),
            (self.key > 0, "key must be > 0"),
        )
        problems = [message for ok, message in checks if not ok]
        if problems:
            raise ValueError(f"ToneMap: {'; '.join(problems)}, got {self}")


@dataclass(frozen=True)
class RenderConfig:
    """How cameras are sampled and crops written (Puffin-4M defaults, docs/architecture.md)."""

    width: int = 512
    height: int = 512
    roll_deg: tuple[float, float] = (-45.0, 45.0)
    pitch_deg: tuple[float, float] = (-45.0, 45.0)
    vfov_deg: tuple[float, float] = (20.0, 105.0)
    yaw_deg: tuple[float, float] = (0.0, 360.0)
    # crops per panorama = clip(round(views_per_4k * W / 4096), min_views, max_views): angular
    # resolution grows with the width, so the number of sharp crops does too.
    views_per_4k: float = 20.0
    min_views: int = 4
    max_views: int = 40
    jpeg_quality: int = 95
    max_invalid_fraction: float = 0.01  # views with more missing pixels are not written
    # no view magnifies its panorama more than this at its centre (crop pixels per panorama
    # pixel): small panoramas get a narrower vfov range (geometry.sampling.panorama_settings)
    max_magnification: float = 2.0
    vocabulary: str = "paper"  # photographic terms: built-in name or path to a TOML file
    # cross-view pairs: one initial view (roll = pitch = yaw = 0) and this many targets
    cross_view_targets: int = 4
    # photographic guidance: groups of an initial view and its neighbours
    photography_groups: int = 1
    photography_neighbours: int = 8
    photography_pitch_deg: tuple[float, float] = (-20.0, 20.0)  # initial view's pitch
    photography_offset_deg: float = 20.0  # neighbours' pitch and yaw offsets, U[-x, x]
    # lens distortion of the single views: a model of geometry.camera.LENS_MODELS drawn by
    # weight, and k1_hat (k1 in units of the image height, as GeoCalib samples it) uniform in
    # this range within the model's limits for the crop size (camera.k1_hat_limits)
    lens_models: tuple[str, ...] = ("pinhole",)
    lens_weights: tuple[float, ...] = (1.0,)
    k1_hat: tuple[float, float] = (-0.3, 0.3)
    # size buckets of the single views: [width, height] pairs drawn by weight (f and the
    # principal point per size as always); empty: every single view is width x height
    sizes: tuple[tuple[int, int], ...] = ()
    size_weights: tuple[float, ...] = ()
    # camera trajectories: sequences per panorama of sequence_views views along a smooth path,
    # the yaw, pitch and roll changing by a step drawn once per sequence (yaw: either way)
    sequences: int = 0
    sequence_views: int = 8
    sequence_pitch_deg: tuple[float, float] = (-20.0, 20.0)  # the first view's pitch
    sequence_yaw_step_deg: tuple[float, float] = (5.0, 20.0)
    sequence_pitch_step_deg: tuple[float, float] = (-3.0, 3.0)
    sequence_roll_step_deg: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "sizes", tuple(tuple(size) for size in self.sizes))
        for name in (
            "roll_deg",
            "pitch_deg",
            "vfov_deg",
            "yaw_deg",
            "photography_pitch_deg",
            "sequence_pitch_deg",
            "sequence_yaw_step_deg",
            "sequence_pitch_step_deg",
            "sequence_roll_step_deg",
        ):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"render.{name} must be [low, high], got {[low, high]}")
        if not (self.vfov_deg[0] > 0.0 and self.vfov_deg[1] < 180.0):
            raise ValueError(f"render.vfov_deg must lie in (0, 180), got {self.vfov_deg}")
        if self.min_views < 1 or self.max_views < self.min_views:
            raise ValueError(
                f"render.max_views: expected an integer >= render.min_views "
                f"({self.min_views}), got {self.max_views}"
            )
        if min(self.cross_view_targets, self.photography_groups, self.photography_neighbours) < 0:
            raise ValueError("render: cross-view and photography counts must be >= 0")
        if self.width < 1 or self.height < 1:
            raise ValueError("render.width and render.height must be positive")
        if not self.max_magnification > 0:
            raise ValueError(f"render.max_magnification must be > 0, got {self.max_magnification}")
        if self.sequences < 0 or self.sequence_views < 2:
            raise ValueError("render needs sequences >= 0 and sequence_views >= 2")
        self._check_sizes()
        self._check_lenses()

    def _check_sizes(self) -> None:
        if any(len(s) != 2 or min(s) < 1 or any(int(v) != v for v in s) for s in self.sizes):
            raise ValueError(
                f"render.sizes: [width, height] pairs of positive integers: {self.sizes}"
            )
        if len(set(self.sizes)) != len(self.sizes):
            raise ValueError(f"render.sizes: each size once: {self.sizes}")
        if len(self.size_weights) != len(self.sizes) or (
            self.sizes and (min(self.size_weights) < 0 or sum(self.size_weights) <= 0)
        ):
            raise ValueError("render.size_weights: one weight >= 0 per size, not all 0")

    @property
    def single_sizes(self) -> tuple[tuple[int, int], ...]:
        """The sizes of the single views: the buckets, or width x height alone."""
        return self.sizes or ((self.width, self.height),)

    def _check_lenses(self) -> None:
        """The shape of the lens settings; the models and their k1 limits are geometry's to check
        (geometry.sampling.check_lenses, before any camera is drawn)."""
        if not self.lens_models or len(set(self.lens_models)) != len(self.lens_models):
            raise ValueError(f"render.lens_models: each model once: {self.lens_models}")
        if (
            len(self.lens_weights) != len(self.lens_models)
            or min(self.lens_weights) < 0
            or sum(self.lens_weights) <= 0
        ):
            raise ValueError("render.lens_weights: one weight >= 0 per lens model, not all 0")
        low, high = self.k1_hat
        if not low <= high:
            raise ValueError(f"render.k1_hat must be [low, high], got {[low, high]}")

    @property
    def distorted(self) -> bool:
        """Whether single views are drawn with lens distortion (labels then carry the lens)."""
        return self.lens_models != ("pinhole",)

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        """Sampling ranges in radians."""
        return {
            name: (
                math.radians(getattr(self, f"{name}_deg")[0]),
                math.radians(getattr(self, f"{name}_deg")[1]),
            )
            for name in ("roll", "pitch", "vfov", "yaw")
        }


@dataclass(frozen=True)
class RunConfig:
    """How work is split: panoramas are grouped into chunks by the first `chunk_digits` hex
    digits of their id (16^digits chunks at most; 3 gives about 50 panoramas a chunk at 200K)."""

    chunk_digits: int = 3

    def __post_init__(self) -> None:
        if not 1 <= self.chunk_digits <= 16:
            raise ValueError(f"pipeline.chunk_digits must be in 1..16, got {self.chunk_digits}")


@dataclass(frozen=True)
class SplitConfig:
    """Which panoramas are held out for the benchmarks (puffin4m.stages.split)."""

    heldout_fraction: float = 0.01  # 1% of 200K panoramas: 2,000 for 1,650 benchmark images
    near_duplicate_bits: int = 8  # signature Hamming distance (of 64 bits) joining panoramas

    def __post_init__(self) -> None:
        if not 0.0 <= self.heldout_fraction <= 1.0:
            raise ValueError(f"split.heldout_fraction must be in [0, 1]: {self.heldout_fraction}")
        if not 0 <= self.near_duplicate_bits <= 64:
            raise ValueError(f"split.near_duplicate_bits not in 0..64: {self.near_duplicate_bits}")


@dataclass(frozen=True)
class MapsConfig:
    """Whether `run` stores camera maps as files (they are a pure function of the labels)."""

    store: bool = False
    dtype: str = "float16"

    def __post_init__(self) -> None:
        if self.dtype not in ("float16", "float32"):
            raise ValueError(f"perspective_field.dtype must be float16 or float32: {self.dtype}")


@dataclass(frozen=True)
class ShardsConfig:
    """WebDataset shards: a new shard starts at max_samples or before max_bytes is passed."""

    max_samples: int = 20000
    max_bytes: int = 1_000_000_000
    with_camera_maps: bool = False
    map_dtype: str = "float16"

    def __post_init__(self) -> None:
        if self.max_samples < 1 or self.max_bytes < 1:
            raise ValueError("shards.max_samples and shards.max_bytes must be positive")
        if self.map_dtype not in ("float16", "float32"):
            raise ValueError(f"shards.map_dtype must be float16 or float32: {self.map_dtype}")


@dataclass(frozen=True)
class CaptionConfig:
    """How the caption stage asks its model (docs/architecture.md): sampling, answer lengths per
    pass, retries and the number of requests in flight."""

    passes: tuple[str, ...] = ("caption", "distill", "reasoning")  # which ones a run asks
    concurrency: int = 16
    temperature: float = 0.2
    max_tokens_caption: int = 256
    max_tokens_distill: int = 128
    max_tokens_reasoning: int = 384
    max_attempts: int = 6  # per request, counting rejected answers
    timeout_s: float = 120.0  # per attempt
    backoff_s: float = 1.0  # ceiling of the first backoff; doubles per failure
    max_backoff_s: float = 60.0

    def __post_init__(self) -> None:
        if self.concurrency < 1 or self.max_attempts < 1:
            raise ValueError("caption.concurrency and caption.max_attempts must be >= 1")
        if self.timeout_s <= 0 or self.backoff_s < 0 or self.max_backoff_s < self.backoff_s:
            raise ValueError(
                f"caption.max_backoff_s: expected a number >= caption.backoff_s "
                f"({self.backoff_s:g}), got {self.max_backoff_s:g}"
            )

    def params(self, pass_name: str) -> dict:
        """Sampling parameters of a pass's requests."""
        return {
            "temperature": self.temperature,
            "max_tokens": getattr(self, f"max_tokens_{pass_name}"),
        }


@dataclass(frozen=True)
class AestheticConfig:
    """How the aesthetic stage asks for scores (docs/architecture.md; the client's concurrency,
    retries and timeouts are the [caption] section's) and how many of the four criteria must
    vote for a group to get a label (puffin4m.stages.aesthetic)."""

    temperature: float = 0.0  # a score, not prose: the most likely answer
    max_tokens: int = 16  # "7" is one token; a longer answer is cut off and rejected
    min_criteria: int = 3
    # without a model, the photography groups are labelled by the offline heuristic only when
    # asked: its labels measure image statistics, not aesthetics (off: no photography shards)
    offline: bool = False

    def __post_init__(self) -> None:
        if self.max_tokens < 1 or not 1 <= self.min_criteria <= 4:
            raise ValueError("aesthetic needs max_tokens >= 1 and min_criteria in 1..4")

    def params(self, pass_name: str) -> dict:
        """Sampling parameters of a scoring pass's requests (the same for every criterion)."""
        return {"temperature": self.temperature, "max_tokens": self.max_tokens}


@dataclass(frozen=True)
class AlignConfig:
    """Gravity alignment (puffin4m.imaging.alignment): the resolution lines are found at, when an estimate is
    trusted, and what render does with panoramas whose alignment is not "ok"."""

    analysis_width: int = 2048  # wider panoramas are area-averaged to this width first
    min_lines: int = 30  # segments through the vertical vanishing point an "ok" estimate needs
    min_confidence: float = 0.5  # estimates less likely to be within 0.5 degrees are no_structure
    policy: str = "keep"  # no_structure / failed panoramas: "keep" (as captured) or "skip"
    write_aligned: bool = False  # also write each upright panorama (for people, not for render)

    def __post_init__(self) -> None:
        if self.policy not in ("keep", "skip"):
            raise ValueError(f"align.policy must be keep or skip: {self.policy}")
        if self.analysis_width < 256 or self.analysis_width % 2:
            raise ValueError(f"align.analysis_width must be even and >= 256: {self.analysis_width}")
        if self.min_lines < 3 or not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError("align needs min_lines >= 3 and min_confidence in [0, 1]")


@dataclass(frozen=True)
class PipelineConfig:
    seed: int = 0
    pipeline: RunConfig = field(default_factory=RunConfig)
    perspective_field: MapsConfig = field(default_factory=MapsConfig)
    shards: ShardsConfig = field(default_factory=ShardsConfig)
    limits: PanoramaLimits = field(default_factory=PanoramaLimits)
    tonemap: ToneMap = field(default_factory=ToneMap)
    render: RenderConfig = field(default_factory=RenderConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    caption: CaptionConfig = field(default_factory=CaptionConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    aesthetic: AestheticConfig = field(default_factory=AestheticConfig)


@dataclass(frozen=True)
class Rule:
    """What one config key accepts: a kind (int, number, pair of numbers, bool, text, choice)
    and, for numbers, a range; `check` returns the value as the dataclass stores it or raises
    ConfigError naming section.key, what was expected and what was given."""

    kind: str
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    choices: tuple[str, ...] = ()

    def expected(self) -> str:
        if self.kind == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "names":
            return "a list of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "texts":
            return "a non-empty list of strings"
        if self.kind == "sizes":
            return "a list of [width, height] pairs of positive integers"
        if self.kind == "exposure":
            return " or ".join(repr(c) for c in self.choices) + " or a number > 0"
        if self.kind == "numbers":
            return "a list of numbers >= 0"
        noun = {
            "int": "an integer",
            "number": "a number",
            "pair": "[low, high] with low <= high",
            "bool": "true or false",
            "text": "a string",
        }[self.kind]
        bounds = []
        if self.low is not None:
            bounds.append(f"{'>' if self.open_low else '>='} {self.low:g}")
        if self.high is not None:
            bounds.append(f"{'<' if self.open_high else '<='} {self.high:g}")
        where = " and ".join(bounds)
        if not where:
            return noun
        return f"{noun} {where}" if self.kind != "pair" else f"{noun}, each {where}"

    def _in_range(self, value: float) -> bool:
        return (
            self.low is None or (value > self.low if self.open_low else value >= self.low)
        ) and (self.high is None or (value < self.high if self.open_high else value <= self.high))

    def check(self, value, where: str):
        def fail():
            raise ConfigError(f"{where}: expected {self.expected()}, got {value!r}")

        number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
        if self.kind == "bool":
            return value if isinstance(value, bool) else fail()
        if self.kind == "text":
            return value if isinstance(value, str) else fail()
        if self.kind == "choice":
            return value if isinstance(value, str) and value in self.choices else fail()
        if self.kind == "names":
            if not (isinstance(value, list) and value and all(v in self.choices for v in value)):
                fail()
            return tuple(value)
        if self.kind == "texts":
            if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
                fail()
            return tuple(value)
        if self.kind == "numbers":
            if not (isinstance(value, list) and all(number(v) and v >= 0 for v in value)):
                fail()
            return tuple(float(v) for v in value)
        if self.kind == "sizes":
            whole = lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1
            if not (
                isinstance(value, list)
                and all(isinstance(p, list) and len(p) == 2 and all(map(whole, p)) for p in value)
            ):
                fail()
            return tuple((p[0], p[1]) for p in value)
        if self.kind == "exposure":
            if value in self.choices:
                return value
            if not (number(value) and math.isfinite(value) and value > 0):
                fail()
            return float(value)
        if self.kind == "int":
            if not (
                isinstance(value, int) and not isinstance(value, bool) and self._in_range(value)
            ):
                fail()
            return value
        if self.kind == "number":
            if not (number(value) and math.isfinite(value) and self._in_range(value)):
                fail()
            return float(value)
        if not (
            isinstance(value, list)
            and len(value) == 2
            and all(map(number, value))
            and all(math.isfinite(v) and self._in_range(v) for v in value)
            and value[0] <= value[1]
        ):
            fail()
        return (float(value[0]), float(value[1]))


def _int(low=None, high=None) -> Rule:
    return Rule("int", low, high)


def _number(low=None, high=None, open_low=False, open_high=False) -> Rule:
    return Rule("number", low, high, open_low, open_high)


def _pair(low=None, high=None, open_low=False, open_high=False) -> Rule:
    return Rule("pair", low, high, open_low, open_high)


_FRACTION = _number(0, 1)
_POSITIVE = _int(1)
_COUNT = _int(0)
_DTYPE = Rule("choice", choices=("float16", "float32"))

RULES: dict[str, dict[str, Rule]] = {
    "pipeline": {"chunk_digits": _int(1, 16)},
    "perspective_field": {"store": Rule("bool"), "dtype": _DTYPE},
    "shards": {
        "max_samples": _POSITIVE,
        "max_bytes": _POSITIVE,
        "with_camera_maps": Rule("bool"),
        "map_dtype": _DTYPE,
    },
    "ingest": {"min_height": _POSITIVE, "max_pixels": _POSITIVE, "aspect_slack": _COUNT},
    "tonemap": {
        "key": _number(0, open_low=True),
        "white": _number(0, open_low=True),
        "curve": Rule("choice", choices=TONE_CURVE_NAMES),
        "exposure": Rule("exposure", choices=EXPOSURES),
        "knee": _number(0, 1, open_low=True, open_high=True),
        "max_clipped": _number(0, 1, open_low=True, open_high=True),
        "dark_stops": _number(0, open_low=True),
    },
    "render": {
        "width": _POSITIVE,
        "height": _POSITIVE,
        "roll_deg": _pair(-180, 180),
        "pitch_deg": _pair(-90, 90),
        "vfov_deg": _pair(0, 180, open_low=True, open_high=True),
        "yaw_deg": _pair(-360, 720),
        "views_per_4k": _number(0, open_low=True),
        "min_views": _POSITIVE,
        "max_views": _POSITIVE,
        "jpeg_quality": _int(1, 100),
        "max_invalid_fraction": _FRACTION,
        "vocabulary": Rule("text"),
        "cross_view_targets": _COUNT,
        "photography_groups": _COUNT,
        "photography_neighbours": _COUNT,
        "photography_pitch_deg": _pair(-90, 90),
        "photography_offset_deg": _number(0, 90),
        "max_magnification": _number(0, open_low=True),
        "lens_models": Rule("texts"),
        "lens_weights": Rule("numbers"),
        "k1_hat": _pair(-10, 10),
        "sizes": Rule("sizes"),
        "size_weights": Rule("numbers"),
        "sequences": _COUNT,
        "sequence_views": _int(2),
        "sequence_pitch_deg": _pair(-90, 90),
        "sequence_yaw_step_deg": _pair(-180, 180),
        "sequence_pitch_step_deg": _pair(-90, 90),
        "sequence_roll_step_deg": _pair(-180, 180),
    },
    "split": {"heldout_fraction": _FRACTION, "near_duplicate_bits": _int(0, 64)},
    "caption": {
        "passes": Rule("names", choices=("caption", "distill", "reasoning")),
        "concurrency": _POSITIVE,
        "temperature": _number(0),
        "max_tokens_caption": _POSITIVE,
        "max_tokens_distill": _POSITIVE,
        "max_tokens_reasoning": _POSITIVE,
        "max_attempts": _POSITIVE,
        "timeout_s": _number(0, open_low=True),
        "backoff_s": _number(0),
        "max_backoff_s": _number(0),
    },
    "align": {
        "analysis_width": _int(256),
        "min_lines": _int(3),
        "min_confidence": _FRACTION,
        "policy": Rule("choice", choices=("keep", "skip")),
        "write_aligned": Rule("bool"),
    },
    "aesthetic": {
        "temperature": _number(0),
        "max_tokens": _POSITIVE,
        "min_criteria": _int(1, 4),
        "offline": Rule("bool"),
    },
}
TOP_LEVEL = {"seed": _int(0), "name": Rule("text"), "description": Rule("text")}


_SECTIONS = {
    "pipeline": ("pipeline", RunConfig),
    "perspective_field": ("perspective_field", MapsConfig),
    "shards": ("shards", ShardsConfig),
    "ingest": ("limits", PanoramaLimits),
    "tonemap": ("tonemap", ToneMap),
    "render": ("render", RenderConfig),
    "split": ("split", SplitConfig),
    "caption": ("caption", CaptionConfig),
    "align": ("align", AlignConfig),
    "aesthetic": ("aesthetic", AestheticConfig),
}


def _checked(values: dict, rules: dict[str, Rule], section: str | None) -> dict:
    """values with every key known and checked by its rule."""
    prefix = f"{section}." if section else ""
    for key in values:
        if key not in rules:
            where = f"[{section}]" if section else "the top level"
            raise ConfigError(f"{prefix}{key}: unknown key in {where}; known: {sorted(rules)}")
    return {key: rules[key].check(value, prefix + key) for key, value in values.items()}


def _section(name: str, cls, values) -> Any:
    if not isinstance(values, dict):
        raise ConfigError(f"{name}: expected a [{name}] table, got {values!r}")
    try:
        return cls(**_checked(values, RULES[name], name))
    except ConfigError:
        raise
    except ValueError as error:  # a rule across keys (low <= high, min <= max)
        raise ConfigError(str(error)) from None


def _check_vocabulary(render: RenderConfig) -> None:
    """The vocabulary names a built-in one (puffin4m/data/terms/) or an existing TOML file."""
    name = render.vocabulary
    found = (
        Path(name).is_file()
        if name.endswith(".toml")
        else resources.files("puffin4m").joinpath(f"data/terms/{name}.toml").is_file()
    )
    if not found:
        raise ConfigError(
            f"render.vocabulary: expected 'paper', 'content' or a vocabulary TOML file, "
            f"got {render.vocabulary!r}"
        ) from None


def load_config(path: str | Path | None = None) -> PipelineConfig:
    """Read and check a pipeline TOML file; None gives the built-in defaults. Raises
    ConfigError ("<file>: section.key: expected ..., got ...") before any stage runs."""
    if path is None:
        return PipelineConfig()
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise ConfigError(f"{path}: cannot read the config: {error}") from None
    try:
        top = _checked({k: v for k, v in data.items() if k not in _SECTIONS}, TOP_LEVEL, None)
        sections = {
            attr: _section(name, cls, data.get(name, {})) for name, (attr, cls) in _SECTIONS.items()
        }
        _check_vocabulary(sections["render"])
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None
    return PipelineConfig(seed=top.get("seed", 0), **sections)

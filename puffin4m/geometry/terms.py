"""Photographic terms (the paper's Table A1): camera angles to words.

The vocabulary is data: a TOML file of intervals in degrees per parameter (`data/terms/*.toml`),
chosen by name or path in a pipeline config, so the paper's and a later release's roll words can
be swapped without touching code.

Lens distortion has terms of its own (puffin4m's vocabulary, not the paper's), in an optional
`distortion` table of intervals in percent of the radial distortion at the image corner
(`camera.corner_distortion`: < 0 barrel, > 0 pincushion); a pinhole dataset never needs it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

PARAMETERS = ("roll", "pitch", "vfov")
DISTORTION = "distortion"  # the optional lens table, in percent
_INTERVAL = re.compile(r"^\s*([\[(])\s*(-?[\d.]+)\s*,\s*(-?[\d.]+)\s*([\])])\s*$")


@dataclass(frozen=True)
class Bin:
    lower: float
    upper: float
    lower_closed: bool
    upper_closed: bool
    term: str

    def contains(self, degrees: float) -> bool:
        above = degrees >= self.lower if self.lower_closed else degrees > self.lower
        below = degrees <= self.upper if self.upper_closed else degrees < self.upper
        return above and below


@dataclass(frozen=True)
class Vocabulary:
    name: str
    bins: dict[str, tuple[Bin, ...]]

    def term(self, parameter: str, radians: float) -> str:
        """The term of one angle; the outer bins extend past the table, NaN is an error."""
        if math.isnan(radians):
            raise ValueError(f"{parameter} is NaN: no photographic term")
        degrees = round(
            math.degrees(radians), 9
        )  # radians(5) must come back as 5, not 5.000000000000001
        return self._lookup(parameter, degrees)

    def distortion_term(self, corner_distortion: float) -> str:
        """The term of a lens's radial distortion at the image corner (a fraction, r_d / r - 1)."""
        if DISTORTION not in self.bins:
            raise ValueError(f"vocabulary {self.name!r} has no {DISTORTION} terms")
        if math.isnan(corner_distortion):
            raise ValueError("the corner distortion is NaN: no photographic term")
        return self._lookup(DISTORTION, round(corner_distortion * 100.0, 9))

    def _lookup(self, parameter: str, value: float) -> str:
        bins = self.bins[parameter]
        if value < bins[0].lower:
            return bins[0].term
        if value > bins[-1].upper:
            return bins[-1].term
        return next(b.term for b in bins if b.contains(value))

    def terms(self, roll: float, pitch: float, vfov: float) -> dict[str, str]:
        return {
            "roll": self.term("roll", roll),
            "pitch": self.term("pitch", pitch),
            "vfov": self.term("vfov", vfov),
        }

    def words(self, parameter: str) -> tuple[str, ...]:
        return tuple(b.term for b in self.bins[parameter])


def _parse_bin(entry: dict) -> Bin:
    match = _INTERVAL.match(entry["interval"])
    if not match:
        raise ValueError(f"bad interval {entry['interval']!r}: expected e.g. '[-45, -20)'")
    left, lo, hi, right = match.groups()
    return Bin(float(lo), float(hi), left == "[", right == "]", entry["term"])


def _check_partition(parameter: str, bins: tuple[Bin, ...]) -> None:
    if not bins:
        raise ValueError(f"{parameter} has no bins")
    for a, b in zip(bins, bins[1:]):
        if a.upper != b.lower or a.upper_closed == b.lower_closed:
            raise ValueError(f"{parameter} bins must tile the line: {a.term!r} then {b.term!r}")


@cache
def load_vocabulary(name_or_path: str = "paper") -> Vocabulary:
    """A built-in vocabulary by name ('paper', 'content') or a TOML file by path."""
    if name_or_path.endswith(".toml"):
        text = Path(name_or_path).read_text()
    else:
        text = resources.files("puffin4m").joinpath(f"data/terms/{name_or_path}.toml").read_text()
    data = tomllib.loads(text)
    tables = PARAMETERS + ((DISTORTION,) if DISTORTION in data else ())
    bins = {p: tuple(_parse_bin(e) for e in data[p]) for p in tables}
    for parameter, parameter_bins in bins.items():
        _check_partition(parameter, parameter_bins)
    return Vocabulary(data.get("name", name_or_path), bins)


def photographic_terms(roll: float, pitch: float, vfov: float, vocabulary: str = "paper") -> dict:
    """{'roll': ..., 'pitch': ..., 'vfov': ...} for angles in radians."""
    return load_vocabulary(vocabulary).terms(roll, pitch, vfov)

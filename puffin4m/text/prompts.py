"""Prompt templates: one Jinja2 file per prompt in `puffin4m/prompts/` (package data).

The templates ship inside the package, so an installed wheel has them; the environment
variable `PUFFIN4M_PROMPTS`, or an explicit folder, points elsewhere, e.g. to try new wording
without editing the package. Each template is versioned by the SHA-256
of its file text (`Prompt.hash`, 12 hex digits), stored with every output made from it, so a
change of wording is visible in the data and never mixes silently with the old one.

Every template's leading comment says where its wording comes from, as `Wording: paper` (the
paper gives it word for word), `Wording: Puffin's release` (Puffin's released code) or
`Wording: puffin4m's own` (neither gives it): `Prompt.wording` is "paper", "release" or "own".
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import jinja2
from jinja2 import meta

from puffin4m.engine.errors import MissingInput

PROMPTS_ENV = "PUFFIN4M_PROMPTS"
DEFAULT_DIR = Path(str(resources.files("puffin4m") / "prompts"))
SUFFIX = ".j2"
WORDINGS = {"paper": "paper", "Puffin's release": "release", "puffin4m's own": "own"}
_WORDING = re.compile(r"Wording:\s+(" + "|".join(WORDINGS) + ")")

_ENVIRONMENT = jinja2.Environment(
    undefined=jinja2.StrictUndefined, autoescape=False, trim_blocks=True, lstrip_blocks=True
)


@dataclass(frozen=True)
class Prompt:
    """A loaded template: its name, source text, version hash, the variables it uses and where
    its wording comes from (paper, release or own)."""

    name: str
    source: str
    hash: str
    variables: frozenset[str]
    template: jinja2.Template
    wording: str

    def render(self, **values) -> str:
        """The prompt text; every variable must be given, and only those."""
        unknown = sorted(set(values) - self.variables)
        if unknown:
            raise TypeError(
                f"prompt {self.name!r} has no variables {unknown}; it uses {sorted(self.variables)}"
            )
        return self.template.render(**values).strip()


def prompts_dir(directory: str | Path | None = None) -> Path:
    """The templates folder: `directory`, else $PUFFIN4M_PROMPTS, else the package's own."""
    return _folder(str(directory) if directory else None, os.environ.get(PROMPTS_ENV))


@cache
def _folder(directory: str | None, from_environment: str | None) -> Path:
    folder = Path(directory or from_environment or DEFAULT_DIR)
    if not folder.is_dir():
        raise MissingInput(f"prompt templates folder {folder} not found (see ${PROMPTS_ENV})")
    return folder.resolve()


def text_hash(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def load_prompt(name: str, directory: str | Path | None = None) -> Prompt:
    """The template `<folder>/<name>.j2`."""
    return _load(name, prompts_dir(directory))


@cache
def _load(name: str, folder: Path) -> Prompt:
    path = folder / f"{name}{SUFFIX}"
    if not path.is_file():
        raise FileNotFoundError(f"no prompt template {path}; templates: {prompt_names(folder)}")
    source = path.read_text(encoding="utf-8")
    wording = _WORDING.search(source)
    if wording is None:
        raise ValueError(
            f"{path}: its comment must say where the wording comes from "
            f"('Wording: ' and one of {sorted(WORDINGS)})"
        )
    variables = frozenset(meta.find_undeclared_variables(_ENVIRONMENT.parse(source)))
    return Prompt(
        name,
        source,
        text_hash(source),
        variables,
        _ENVIRONMENT.from_string(source),
        WORDINGS[wording.group(1)],
    )


def prompt_names(directory: str | Path | None = None) -> list[str]:
    """Names of all templates in the folder, sorted."""
    return sorted(p.name[: -len(SUFFIX)] for p in prompts_dir(directory).glob(f"*{SUFFIX}"))

"""What made a dataset, for the dataset card, stats.json and the report.

- tool: puffin4m's version;
- config: the SHA-256 (first 12 hex digits) of the resolved pipeline config, and its seed;
- models: per caption pass and per aesthetic criterion, the model asked for, the model that
  answered (an endpoint may serve another name than the one asked for) and the answers used;
  the offline aesthetic scorer appears under its own name, as what it is;
- templates: every prompt template the texts were made with, and its hash.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections import Counter
from pathlib import Path

import pyarrow.compute as pc

import puffin4m
from puffin4m.engine import tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.layout import Layout
from puffin4m.text import tasks
from puffin4m.text.prompts import load_prompt

# the templates of the training texts of every sample (puffin4m.text.tasks)
TRAINING_TEMPLATES = (
    "generation",
    "understanding",
    "understanding_thinking",
    "reasoning_merge",
    "cross_view_generation",
    "spatial_imagination",
    "photographic_guidance",
)


def config_hash(config: PipelineConfig) -> str:
    """First 12 hex digits of the SHA-256 of the config's values (sorted JSON)."""
    text = json.dumps(dataclasses.asdict(config), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _ok_rows(path: Path, columns: list[str]) -> list[dict]:
    if not path.exists():
        return []
    table = tables.read_table(path).filter(pc.field("status") == "ok")
    return table.select([c for c in columns if c in table.schema.names]).to_pylist()


def model_use(layout: Layout) -> list[dict]:
    """One row per (what was asked, model asked for, model that answered) with its answers."""
    counts: Counter = Counter()
    for row in _ok_rows(layout.captions_table, ["pass", "model", "served_model"]):
        counts[("caption", row["pass"], row["model"], row["served_model"])] += 1
    for row in _ok_rows(layout.aesthetic_scores, ["criterion", "scorer", "served_model"]):
        counts[("aesthetic", row["criterion"], row["scorer"], row["served_model"])] += 1
    return [
        {"stage": stage, "pass": name, "requested": requested, "served": served, "answers": n}
        for (stage, name, requested, served), n in sorted(counts.items(), key=str)
    ]


def template_use(layout: Layout) -> dict[str, str]:
    """Template name -> hash: those recorded with the model answers, and the training texts'."""
    used = {}
    for path in (layout.captions_table, layout.aesthetic_scores):
        for row in _ok_rows(path, ["template", "template_hash"]):
            if row.get("template"):
                used[row["template"]] = row["template_hash"]
    for name in (*TRAINING_TEMPLATES, *sorted(set(tasks.CHAT_TEMPLATES.values()))):
        used.setdefault(name, load_prompt(name).hash)
    return dict(sorted(used.items()))


def provenance(layout: Layout, config: PipelineConfig) -> dict:
    """The provenance block of stats.json (see the module docstring)."""
    return {
        "tool": {"name": "puffin4m", "version": puffin4m.__version__},
        "config": {"hash": config_hash(config), "seed": config.seed},
        "models": model_use(layout),
        "templates": template_use(layout),
    }

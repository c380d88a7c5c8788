"""Stages: every stage of the pipeline, one module each, in the order `run` takes them.

Each module defines one `engine.stage.Stage` as `STAGE`; `STAGES` is the registry that `run`,
`status`, the CLI and the report read (docs/architecture.md: adding a stage).
"""

from puffin4m.engine.stage import Stage
from puffin4m.stages import (
    aesthetic,
    align,
    caption,
    ingest,
    perspective_field,
    render,
    shards,
    split,
)

STAGES: dict[str, Stage] = {
    module.STAGE.name: module.STAGE
    for module in (ingest, split, align, render, perspective_field, caption, aesthetic, shards)
}

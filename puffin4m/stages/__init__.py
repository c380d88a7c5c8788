"""Every stage of the pipeline, in order (docs/architecture.md).

Each stage module has `STAGE` (its folder name under OUT) and `run(...)`: a function from the
previous stage's output to its own, called alike by the CLI, the Makefile and the executors.
"""

from puffin4m.stages import aesthetic, align, caption, ingest, perspective_field, render, split

STAGES = {
    module.STAGE: module
    for module in (ingest, align, split, render, perspective_field, caption, aesthetic)
}

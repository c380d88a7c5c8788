"""The `puffin4m` command line: one command per stage, `run` and `status` over the registry,
benchmarks, pictures and single-view tools.

- `app`: the command group, and the one place a user error becomes an `Error:` line.
- `options`: every shared option, declared once (config, output folder, executor, answers).
- `stages`, `benchmarks`, `inspect`, `tools`: the commands, by what they work on.
"""

from puffin4m.cli import benchmarks, inspect, stages, tools
from puffin4m.cli.app import main

__all__ = ["benchmarks", "inspect", "main", "stages", "tools"]

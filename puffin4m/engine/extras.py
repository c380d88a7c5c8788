"""Optional dependencies, imported where they are used.

`pip install puffin4m` brings what the core pipeline needs; the rest comes with extras
(pyproject.toml). A module that needs one imports it through `require`, so a missing extra is
one `Error:` line that names it, never a traceback at import time.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from puffin4m.engine.errors import MissingExtra

EXTRAS = {
    "ray": "ray",
    "aiohttp": "vlm",
    "matplotlib": "plots",
    "torch": "puffin",
    "s3fs": "s3",
    "gcsfs": "gcs",
}
"""Each optional top-level module -> the extra that installs it."""


def require(module: str, needed_for: str) -> ModuleType:
    """Import `module` (a dotted name is fine), or raise MissingExtra naming its extra."""
    top = module.partition(".")[0]
    try:
        return importlib.import_module(module)
    except ImportError as error:
        if error.name is not None and error.name.partition(".")[0] != top:
            raise  # the module is there but something it imports is broken: a real bug
        raise MissingExtra(
            f"{needed_for} needs {top}, which is not installed: "
            f"pip install 'puffin4m[{EXTRAS[top]}]'"
        ) from error

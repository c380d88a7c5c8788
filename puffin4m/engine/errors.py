"""The errors that are the user's to fix, as opposed to bugs.

The CLI prints a `UserError` as one `Error:` line and exits with status 2; any other
exception is a bug in puffin4m and keeps its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """Something the user gave is wrong or missing: an option, a path, a config value."""


class ConfigError(UserError, ValueError):
    """A pipeline config that does not load or does not validate."""


class MissingInput(UserError, FileNotFoundError):
    """A stage's input is not there yet: an earlier stage (or --shard job) has to run first."""


class BadArguments(UserError, ValueError):
    """Options or arguments that do not fit together, or name something that does not exist."""


class MissingExtra(UserError, ImportError):
    """An optional dependency that a command needs is not installed: names the extra to add."""

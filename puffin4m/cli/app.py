"""The `puffin4m` command group and the one place user errors become messages.

A `UserError` from anywhere below (a bad config value, a missing input, an endpoint that
refuses) is printed as one `Error:` line with exit status 2; any other exception is a bug and
keeps its traceback.
"""

from __future__ import annotations

import json

import click

from puffin4m.engine.errors import UserError


class UserFacingError(click.ClickException):
    """One `Error:` line, exit status 2."""

    exit_code = 2

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()))


class Main(click.Group):
    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except UserError as error:
            raise UserFacingError(str(error)) from None


@click.group(cls=Main)
@click.version_option(package_name="puffin4m")
def main() -> None:
    """Turn 360-degree panoramas into camera-centric vision-language-camera datasets."""


def echo_json(data: dict) -> None:
    click.echo(json.dumps(data, indent=2))

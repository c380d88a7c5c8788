"""Options shared by the commands, each declared once.

Every option decorator here replaces its raw values by what the command needs: `config` (a
loaded, validated `PipelineConfig`), `out` (the output folder: for an OUT on an object store,
its local staging folder, published when the command ends), `executor`, `shard`, `answers`
(an `AnswerSource`), angles in radians.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import click

from puffin4m.engine import mirror, storage
from puffin4m.engine.chunks import parse_shard
from puffin4m.engine.config import PipelineConfig, load_config
from puffin4m.engine.errors import BadArguments
from puffin4m.engine.executor import KINDS, Executor
from puffin4m.engine.stage import AnswerSource
from puffin4m.geometry.sampling import check_lenses


def apply(*decorators: Callable) -> Callable:
    """Several option decorators as one, applied in the order given."""

    def decorate(command):
        for decorator in reversed(decorators):
            command = decorator(command)
        return command

    return decorate


def config_option(help: str = "Pipeline config (TOML), e.g. pipelines/puffin4m.toml.") -> Callable:
    """--config FILE, loaded and validated; passes `config` (the defaults without it)."""

    def decorate(command):
        @functools.wraps(command)
        def wrapper(*args, config_path, **kwargs):
            config = load_config(config_path)
            check_lenses(config.render)  # the lens models and k1 limits are geometry's
            return command(*args, config=config, **kwargs)

        option = click.option(
            "--config",
            "config_path",
            type=click.Path(exists=True, dir_okay=False, path_type=Path),
            help=help,
        )
        return option(wrapper)

    return decorate


work_dir_option = click.option(
    "--work-dir",
    type=click.Path(file_okay=False, path_type=Path),
    envvar="PUFFIN4M_WORK_DIR",
    help="Local staging folder of an OUT on an object store "
    "(default: one per URL under ~/.cache/puffin4m/staging).",
)


@contextmanager
def staged(out: str | Path | None, work_dir: Path | None, write: bool) -> Iterator:
    """The local folder a command works in: OUT itself on disk; for an OUT on an object store
    its staging folder, up to date with the store (and, with write, holding its lease and
    published when the command ends)."""
    if out is None or not storage.is_url(out):
        yield out
        return
    with mirror.opened(str(out), work_dir, write) as folder:
        yield folder


@contextmanager
def destination(dest: str | Path) -> Iterator[Path]:
    """The local folder a command writes DEST in: DEST on disk, or a temporary folder
    published to DEST on an object store when the command ends."""
    if not storage.is_url(dest):
        yield storage.local_path(dest)
        return
    with mirror.destination(str(dest)) as folder:
        yield folder


@contextmanager
def file_destination(target: str | Path | None) -> Iterator[Path | None]:
    """The local path a command writes a file (and the files it puts beside it) to: the path
    given, or one in a temporary folder whose files are uploaded beside a URL when the command
    ends without an error. None when no file is given."""
    if target is None or not storage.is_url(target):
        yield None if target is None else storage.local_path(target)
        return
    with tempfile.TemporaryDirectory(prefix="puffin4m-file-") as folder:
        yield Path(folder) / storage.base_name(target)
        for path in sorted(Path(folder).iterdir()):
            storage.upload(path, str(storage.sibling(target, path.name)))


def out_folder(required: bool = True, exists: bool = False, writes: bool = True) -> Callable:
    """The output folder: `--out OUT`, or OUT as the first argument (the same folder either
    way; a path or an fsspec URL); passes `out` (None when neither is given and it is not
    required), the local staging folder for a URL."""

    def decorate(command):
        @functools.wraps(command)
        def wrapper(*args, out, out_argument, work_dir, **kwargs):
            given = resolve_out(out, out_argument, required, exists)
            with staged(given, work_dir, writes) as folder:
                return command(*args, out=folder, **kwargs)

        wrapper = click.argument("out_argument", required=False)(wrapper)
        wrapper = work_dir_option(wrapper)
        return click.option("--out", help="Output folder (OUT): a path or a URL (s3://...).")(
            wrapper
        )

    return decorate


def resolve_out(
    option: str | Path | None, argument: str | Path | None, required: bool, exists: bool
) -> str | Path | None:
    """The output folder given (a URL as given, a path as a Path), checked."""
    option = None if option is None else storage.location(option)
    argument = None if argument is None else storage.location(argument)
    if option is not None and argument is not None and option != argument:
        raise BadArguments(f"two output folders given: {argument} and --out {option}")
    out = option or argument
    if out is None:
        if required:
            raise BadArguments("give the output folder: --out OUT")
        return None
    if isinstance(out, str):
        return out
    if out.exists() and not out.is_dir():
        raise BadArguments(f"--out {out} is a file, not a folder")
    if exists and not out.is_dir():
        raise BadArguments(f"no output folder {out}")
    return out


def out_and_dest(command):
    """The output folder and a destination folder: `--out OUT --dest DEST`, or `OUT DEST` as
    arguments (paths or URLs); passes `out` (an existing folder) and `dest` (local folders:
    the staging folder of an OUT on a store, a temporary one published to a DEST on a store)."""

    @functools.wraps(command)
    def wrapper(*args, paths, out, dest, work_dir, **kwargs):
        given = list(paths)
        if out is None and given:
            out = given.pop(0)
        if dest is None and given:
            dest = given.pop(0)
        if given or out is None or dest is None:
            raise BadArguments("give the output folder and the destination: --out OUT --dest DEST")
        out = resolve_out(out, None, required=True, exists=True)
        with staged(out, work_dir, write=False) as folder, destination(dest) as target:
            return command(*args, out=folder, dest=target, **kwargs)

    return apply(
        click.argument("paths", nargs=-1),
        click.option("--out", help="Output folder (OUT): a path or a URL (s3://...)."),
        click.option("--dest", help="Folder to write: a path or a URL."),
        work_dir_option,
    )(wrapper)


def _input_folder(ctx, param, value):
    """A folder that exists, or a URL (listed when used)."""
    if value is None or storage.is_url(value):
        return None if value is None else storage.location(value)
    folder = storage.local_path(value)
    if not folder.is_dir():
        raise click.BadParameter(f"{folder} is not a folder")
    return folder


pano_dir_option = click.option(
    "--pano-dir",
    callback=_input_folder,
    help="Folder of panoramas (searched recursively): a path or a URL (s3://...).",
)


def executor_options(command):
    """--workers, --executor and --ray-address; passes `executor`."""

    @functools.wraps(command)
    def wrapper(*args, workers, executor_kind, ray_address, **kwargs):
        return command(*args, executor=Executor(executor_kind, workers, ray_address), **kwargs)

    return apply(
        click.option(
            "--workers",
            type=click.IntRange(min=1),
            default=1,
            show_default=True,
            help="Worker processes (local) or CPUs of a local Ray cluster.",
        ),
        click.option(
            "--executor",
            "executor_kind",
            type=click.Choice(KINDS),
            default="local",
            show_default=True,
            help="Where work runs.",
        ),
        click.option(
            "--ray-address", help="Address of a running Ray cluster (with --executor ray)."
        ),
    )(wrapper)


def _shard(ctx, param, value):
    try:
        return parse_shard(value)
    except ValueError as error:
        raise click.BadParameter(str(error))


shard_option = click.option(
    "--shard",
    callback=_shard,
    help="Do only chunk slice I of N (a job array); merge later by running without --shard.",
)

retry_failed_option = click.option(
    "--retry-failed", is_flag=True, help="Redo the work (or ask again the requests) that failed."
)


def angle_options(*names: str) -> Callable:
    """--roll, --pitch, --vfov (and --yaw, when named) with --degrees; passes each in radians
    (None when not given)."""
    helps = {
        "roll": "Roll",
        "pitch": "Pitch",
        "yaw": "Yaw",
        "vfov": "Vertical field of view",
    }

    def decorate(command):
        @functools.wraps(command)
        def wrapper(*args, degrees, **kwargs):
            for name in names:
                value = kwargs[name]
                kwargs[name] = math.radians(value) if degrees and value is not None else value
            return command(*args, **kwargs)

        options = [
            click.option(
                f"--{name}",
                type=float,
                default=0.0 if name == "yaw" else None,
                help=f"{helps[name]} (radians; degrees with --degrees).",
            )
            for name in names
        ]
        degrees = click.option(
            "--degrees", is_flag=True, help="Angles on the command line are in degrees."
        )
        return apply(*options, degrees)(wrapper)

    return decorate


def answer_options(batch: bool = True) -> Callable:
    """Where a model stage's answers come from: --endpoint with --model (and --model-<pass>),
    the API key from an environment variable, batch files, a prompts folder; passes `answers`."""

    def decorate(command):
        @functools.wraps(command)
        def wrapper(
            *args,
            endpoint,
            model,
            model_caption,
            model_distill,
            model_reasoning,
            api_key_env,
            prompts,
            export_batch=None,
            import_batch=None,
            **kwargs,
        ):
            api_key = os.environ.get(api_key_env or "OPENAI_API_KEY")
            if api_key_env and not api_key:
                raise BadArguments(f"the environment variable {api_key_env} is not set")
            per_pass = {
                "caption": model_caption,
                "distill": model_distill,
                "reasoning": model_reasoning,
            }
            models = {name: chosen or model for name, chosen in per_pass.items() if chosen or model}
            answers = AnswerSource(models, endpoint, api_key, export_batch, import_batch, prompts)
            return command(*args, answers=answers, **kwargs)

        options = [
            click.option(
                "--endpoint",
                help="Base URL of an OpenAI-compatible API (vLLM, SGLang or a hosted one), "
                "e.g. http://localhost:8000/v1.",
            ),
            click.option(
                "--model", help="Model of every pass, unless a --model-<pass> option names another."
            ),
            click.option(
                "--model-caption", help="Model of the caption pass (a vision-language model)."
            ),
            click.option("--model-distill", help="Model of the distill pass (text only)."),
            click.option(
                "--model-reasoning", help="Model of the reasoning pass (a vision-language model)."
            ),
            click.option(
                "--api-key-env",
                help="Environment variable holding the API key "
                "(default: OPENAI_API_KEY, when it is set).",
            ),
            click.option(
                "--prompts",
                type=click.Path(exists=True, file_okay=False, path_type=Path),
                help="Prompt templates folder (default: $PUFFIN4M_PROMPTS, else the "
                "templates shipped with puffin4m).",
            ),
        ]
        if batch:
            options += [
                click.option(
                    "--export-batch",
                    type=click.Path(dir_okay=False, path_type=Path),
                    help="Write the requests not answered yet to this OpenAI Batch JSONL file "
                    "instead of asking an endpoint.",
                ),
                click.option(
                    "--import-batch",
                    type=click.Path(exists=True, dir_okay=False, path_type=Path),
                    help="Record the answers of this batch output file "
                    "(OpenAI Batch or vLLM run_batch).",
                ),
            ]
        return apply(*options)(wrapper)

    return decorate


def with_section(config: PipelineConfig, section: str, **values) -> PipelineConfig:
    """The config with some keys of one section replaced by command-line values (those not
    None)."""
    values = {k: v for k, v in values.items() if v is not None}
    if not values:
        return config
    replaced = dataclasses.replace(getattr(config, section), **values)
    return dataclasses.replace(config, **{section: replaced})

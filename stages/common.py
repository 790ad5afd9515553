"""What every stage command shares: the params option and turning known errors into messages."""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.config import ConfigError, Params
from hrp_pipeline.contract import DamagedStoreError, MismatchedInputsError, SchemaVersionError

ParamsOption = Annotated[
    Path, typer.Option("--params", help="params.yaml to read; relative paths in it are taken from its folder.")
]


@contextmanager
def user_errors(*extra: type[Exception]):
    """Print a known failure as one clear line and exit 1, instead of a traceback."""
    try:
        yield
    except (ConfigError, SchemaVersionError, DamagedStoreError, MismatchedInputsError, FileNotFoundError,
            NotADirectoryError, *extra) as err:
        typer.secho(f"error: {err}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from err


def stage_params(path: Path) -> Params:
    """params.yaml, read and checked once by a compute stage (:meth:`Params.load`), which also sets
    its process's threads from the top-level ``threads`` key (:mod:`hrp_pipeline.threads`)."""
    from hrp_pipeline import threads

    params = Params.load(path)
    threads.configure(params.top.threads)
    return params


#: Set to 1 to see the traceback of an unexpected error instead of its one line.
TRACEBACK_ENV = "HRP_PIPELINE_TRACEBACK"


def one_line_errors(command: Callable) -> Callable:
    """``command`` (a Typer command) with OpenMP's defaults for this machine set before it runs, and
    any exception its own checks did not name ending in one line and exit code 1, like theirs,
    instead of a traceback; ``HRP_PIPELINE_TRACEBACK=1`` shows it."""
    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        from hrp_pipeline.threads import openmp_defaults

        openmp_defaults()  # before the command imports torch (hrp_pipeline.threads); not for --help
        try:
            return command(*args, **kwargs)
        except (typer.Exit, typer.Abort, KeyboardInterrupt, SystemExit):
            raise
        except Exception as err:  # noqa: BLE001 - the safety net under the stages' own checks
            if os.environ.get(TRACEBACK_ENV, "") not in ("", "0"):
                raise
            text = " ".join(str(err).split()) or "(no message)"
            typer.secho(f"error: {type(err).__name__}: {text} (unexpected: {TRACEBACK_ENV}=1 shows the traceback)",
                        fg=typer.colors.RED, err=True)
            raise typer.Exit(1) from err
    return wrapper


def encoder_options(items: list[str], reserved: tuple[str, ...] = ()) -> dict[str, Path]:
    """``--encoder name=path`` options as {name: path}; a malformed or repeated name, or one of
    ``reserved`` (the rows the command adds itself, e.g. evaluate's references, which would
    otherwise replace the user's encoder in its tables), is a ConfigError."""
    out: dict[str, Path] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ConfigError(f"--encoder {item!r}: expected name=path, e.g. base=models/base")
        if name in out:
            raise ConfigError(f"--encoder {name!r} is given twice")
        if name in reserved:
            raise ConfigError(f"--encoder {item!r}: {name!r} names a reference row ({', '.join(reserved)}); "
                              "give the encoder another name")
        out[name] = Path(path)
    return out


# Cluster job arrays: every per-clip stage (ingest, detect, extract) takes the same three options.
ShardIndexOption = Annotated[int, typer.Option(min=0, help="This job's shard (cluster job arrays).")]
NumShardsOption = Annotated[int, typer.Option(min=1, help="Number of shards the clip list is split into.")]
MergeOption = Annotated[bool, typer.Option(
    "--merge", help="Merge the parts of a --num-shards N job array in --out into the single run's output (and "
                    "metrics).")]

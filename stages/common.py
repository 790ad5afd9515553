"""What every stage command shares: the params option and turning known errors into messages."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.config import ConfigError, load_params
from hrp_pipeline.contract import DamagedStoreError, SchemaVersionError

ParamsOption = Annotated[
    Path, typer.Option("--params", help="params.yaml to read; relative paths in it are taken from its folder.")
]


@contextmanager
def user_errors(*extra: type[Exception]):
    """Print a known failure as one clear line and exit 1, instead of a traceback."""
    try:
        yield
    except (ConfigError, SchemaVersionError, DamagedStoreError, FileNotFoundError, *extra) as err:
        typer.secho(f"error: {err}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from err


def stage_params(path: Path) -> dict:
    """params.yaml, read once by a compute stage, which also sets its process's threads from the
    top-level ``threads`` key (:mod:`hrp_pipeline.threads`)."""
    from hrp_pipeline import threads

    params = load_params(path)
    try:
        threads.configure(params.get("threads", threads.AUTO), announce=False)
    except ValueError as err:
        raise ConfigError(f"{path}: {err}") from err
    return params


# Cluster job arrays: every per-clip stage (ingest, detect, extract) takes the same three options.
ShardIndexOption = Annotated[int, typer.Option(min=0, help="This job's shard (cluster job arrays).")]
NumShardsOption = Annotated[int, typer.Option(min=1, help="Number of shards the clip list is split into.")]
MergeOption = Annotated[bool, typer.Option(
    "--merge", help="Merge the parts of a --num-shards N job array in --out into the single run's output (and "
                    "metrics).")]

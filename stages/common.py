"""What every stage command shares: the params option and turning known errors into messages."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.config import ConfigError
from hrp_pipeline.contract import SchemaVersionError

ParamsOption = Annotated[
    Path, typer.Option("--params", help="params.yaml to read; relative paths in it are taken from its folder.")
]


@contextmanager
def user_errors(*extra: type[Exception]):
    """Print a known failure as one clear line and exit 1, instead of a traceback."""
    try:
        yield
    except (ConfigError, SchemaVersionError, FileNotFoundError, *extra) as err:
        typer.secho(f"error: {err}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from err

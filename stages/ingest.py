"""``hrp-pipeline ingest``: clips from the configured source into data/clips."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR
from stages.common import ParamsOption, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    out: Annotated[Path, typer.Option(help="Output directory (replaced atomically).")] = CLIPS_DIR,
) -> None:
    """Decode or generate clips (ingest.source) into a Zarr frame store + Parquet manifest."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.config import load_params
    from hrp_pipeline.ingest.config import IngestConfig
    from hrp_pipeline.ingest.pipeline import IngestError, run_ingest

    with user_errors(IngestError):
        config = IngestConfig.from_params(load_params(params))
        summary = run_ingest(config, out, base_dir=params.resolve().parent)
    for line in summary.lines():
        typer.echo(line)
    typer.echo(f"wrote {out}")

"""``hrp-pipeline ingest``: clips from the configured source into data/clips."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR
from stages.common import MergeOption, NumShardsOption, ParamsOption, ShardIndexOption, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    out: Annotated[Path, typer.Option(help="Output directory (replaced atomically).")] = CLIPS_DIR,
    shard_index: ShardIndexOption = 0,
    num_shards: NumShardsOption = 1,
    merge: MergeOption = False,
) -> None:
    """Decode or generate clips (ingest.source) into a Zarr frame store + Parquet manifest."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.ingest.config import IngestConfig
    from hrp_pipeline.ingest.pipeline import IngestError, run_ingest
    from hrp_pipeline.shards import ShardError, check_shard

    with user_errors(IngestError, ShardError):
        check_shard(shard_index, num_shards)
        config = IngestConfig.from_params(stage_params(params))
        base = params.resolve().parent
        summary = run_ingest(config, out, base_dir=base, shard_index=shard_index, num_shards=num_shards, merge=merge)
    for line in summary.lines():
        typer.echo(line)
    typer.echo(f"wrote {out}")

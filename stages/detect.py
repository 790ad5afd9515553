"""``hrp-pipeline detect``: per-frame hand-object detections for every ingested clip."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR, DETECTIONS_DIR
from stages.common import MergeOption, NumShardsOption, ParamsOption, ShardIndexOption, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    clips: Annotated[Path, typer.Option(help="The ingest output.")] = CLIPS_DIR,
    out: Annotated[Path, typer.Option(help="Output directory.")] = DETECTIONS_DIR,
    metrics: Annotated[Path, typer.Option(help="Accuracy against synthetic ground truth (JSON).")] = Path(
        "metrics/detect.json"),
    shard_index: ShardIndexOption = 0,
    num_shards: NumShardsOption = 1,
    merge: MergeOption = False,
    strict: Annotated[bool, typer.Option(
        "--strict", help="Fail (exit 1) when more frames than detect.max_implausible_share had implausible "
                         "detections.")] = False,
) -> None:
    """Detect hands, contact and active objects in every frame (detect.detector), cached per clip."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.detect.config import DetectConfig
    from hrp_pipeline.detect.doh import DetectionInputError
    from hrp_pipeline.checkpoint_files import CheckpointError
    from hrp_pipeline.detect.pipeline import run_detect, write_detect_metrics
    from hrp_pipeline.shards import ShardError, check_shard

    with user_errors(DetectionInputError, ShardError, CheckpointError):
        check_shard(shard_index, num_shards)
        config = DetectConfig.from_params(stage_params(params))
        base = params.resolve().parent
        detector = config.build(base)
        shares = {"max_hand_box_share": config.max_hand_box_share,
                  "max_implausible_share": config.max_implausible_share}
        summary = run_detect(detector, clips, out, config.cache_path(base), workers=config.workers,
                             shard_index=shard_index, num_shards=num_shards, merge=merge, **shares)
        for line in summary.lines():
            typer.echo(line)
        if merge or num_shards == 1:
            result = write_detect_metrics(out, clips, metrics)
            if result is not None:
                typer.echo(f"accuracy vs ground truth ({metrics}): " + ", ".join(
                    f"{k} {'n/a' if v is None else format(v, '.3f')}" for k, v in result.items()
                    if k.endswith(("median", "accuracy"))))
    typer.echo(f"wrote {out}")
    warnings = summary.plausibility()["plausibility_warnings"]
    for warning in warnings:
        typer.secho(f"WARNING: {warning}", fg=typer.colors.YELLOW, err=True)
    if strict and warnings:
        typer.secho("detect --strict: too many implausible detections (warning above)", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)

"""``hrp-pipeline extract``: the three affordance labels for every frame, into Parquet shards."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR, DETECTIONS_DIR, LABELS_DIR
from stages.common import MergeOption, NumShardsOption, ParamsOption, ShardIndexOption, stage_params, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    clips: Annotated[Path, typer.Option(help="The ingest output.")] = CLIPS_DIR,
    detections: Annotated[Path, typer.Option(help="The detect output.")] = DETECTIONS_DIR,
    out: Annotated[Path, typer.Option(help="Output directory of label shards.")] = LABELS_DIR,
    metrics: Annotated[Path, typer.Option(help="Counts and coverage per label (JSON).")] = Path("metrics/labels.json"),
    qa: Annotated[Path, typer.Option(help="Label errors against synthetic ground truth (JSON).")] = Path(
        "metrics/labels_qa.json"),
    strict: Annotated[bool, typer.Option(
        "--strict", help="Fail (exit 1) when the run's coverage is below extract.coverage's thresholds.")] = False,
    shard_index: ShardIndexOption = 0,
    num_shards: NumShardsOption = 1,
    merge: MergeOption = False,
) -> None:
    """Contact points (5 GMM means), future wrist and active-object box per frame, via SIFT homographies."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.extract.config import ExtractConfig
    from hrp_pipeline.extract.pipeline import run_extract
    from hrp_pipeline.shards import ShardError, check_shard

    with user_errors(ShardError):
        check_shard(shard_index, num_shards)
        config = ExtractConfig.from_params(stage_params(params))
        summary, quality = run_extract(config, clips, detections, out, metrics, qa, shard_index, num_shards, merge)
    for line in summary.lines():
        typer.echo(line)
    if quality is not None:
        def show(key: str, spec: str) -> str:
            return "n/a" if quality[key] is None else format(quality[key], spec)

        typer.echo(
            f"quality vs ground truth ({qa}): wrist error median {show('wrist_error_frac_median', '.2%')} of the "
            f"width, object IoU median {show('object_iou_median', '.3f')}, contact error median "
            f"{show('contact_error_frac_median', '.2%')}, homography error median "
            f"{show('homography_error_px_median', '.2f')} px"
        )
    typer.echo(f"wrote {out}")
    for note in summary.notes:
        typer.secho(f"note: {note}", fg=typer.colors.YELLOW, err=True)
    for warning in summary.warnings:
        typer.secho(f"WARNING: {warning}", fg=typer.colors.YELLOW, err=True)
    if strict and summary.warnings:
        typer.secho("extract --strict: coverage below the thresholds (warnings above)", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)

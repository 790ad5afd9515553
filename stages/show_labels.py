"""``hrp-pipeline show-labels``: a PNG grid of frames with their affordance labels drawn."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR, LABELS_DIR
from stages.common import user_errors


def main(
    labels: Annotated[Path, typer.Option(help="An extract output directory.")] = LABELS_DIR,
    clips: Annotated[Path, typer.Option(help="The ingest output the labels refer to.")] = CLIPS_DIR,
    out: Annotated[Path, typer.Option(help="PNG file to write.")] = Path("reports/labels.png"),
    n: Annotated[int, typer.Option(min=1, help="Samples to show.")] = 12,
    columns: Annotated[int, typer.Option(min=1, help="Samples per row.")] = 4,
    scale: Annotated[int, typer.Option(min=1, help="Upscaling factor of each frame.")] = 2,
    worst: Annotated[int, typer.Option(min=0, help="Instead: one row per clip for the N clips whose labels came "
                                                   "out worst (homography share, hand coverage), with the reason.")] = 0,
) -> None:
    """Contact means, future wrist and active-object box over sample frames (like the paper's Fig. 3)."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.viz import label_sheet, worst_clips_sheet, write_png

    with user_errors():
        sheet = worst_clips_sheet(labels, clips, worst=worst, columns=columns, scale=scale) if worst else \
            label_sheet(labels, clips, n=n, columns=columns, scale=scale)
        path = write_png(sheet, out)
    typer.echo(f"wrote {path}")

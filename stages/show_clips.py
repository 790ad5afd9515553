"""``hrp-pipeline show-clips``: a PNG contact sheet of ingested frames with their ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR
from stages.common import user_errors


def main(
    clips: Annotated[Path, typer.Option(help="An ingest output directory.")] = CLIPS_DIR,
    out: Annotated[Path, typer.Option(help="PNG file to write.")] = Path("reports/clips.png"),
    n_clips: Annotated[int, typer.Option(min=1, help="Clips to show, one per row.")] = 4,
    frames_per_clip: Annotated[int, typer.Option(min=1, help="Frames per row, evenly spaced.")] = 6,
    scale: Annotated[int, typer.Option(min=1, help="Upscaling factor of each frame.")] = 2,
    detections: Annotated[
        Path | None, typer.Option(help="A detect output to draw over the frames (e.g. data/detections).")
    ] = None,
) -> None:
    """Draw frames (rows: clips) with the synthetic ground truth where there is one, and detections."""
    from hrp_pipeline.viz import write_contact_sheet  # pandas and OpenCV: not for every command's --help

    with user_errors():
        path = write_contact_sheet(clips, out, n_clips=n_clips, frames_per_clip=frames_per_clip, scale=scale,
                                   detections_dir=detections)
    typer.echo(f"wrote {path}")

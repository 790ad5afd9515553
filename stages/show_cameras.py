"""``hrp-pipeline show-cameras``: one rendered PNG per task from the chosen camera."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import user_errors


def main(
    camera: Annotated[str, typer.Option(help="top_cap2 (CortexBench) or a stock MetaWorld camera.")] = "top_cap2",
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("reports/cameras"),
    image_size: Annotated[int, typer.Option(min=16, help="Square image side.")] = 256,
) -> None:
    """Render each task once from the camera, for people to look at."""
    # Heavy imports here, not at the top: `hrp-pipeline --help` and other stages stay fast.
    from hrp_pipeline.sim.metaworld_env import write_camera_views

    with user_errors(ValueError):
        paths = write_camera_views(out, camera, image_size)
    for path in paths:
        typer.echo(f"wrote {path}")

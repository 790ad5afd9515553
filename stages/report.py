"""``hrp-pipeline report``: reports/results.md, every experiment of the baseline in the paper's layout."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hrp_pipeline.contract import CLIPS_DIR, LABELS_DIR
from stages.common import ParamsOption, user_errors


def main(
    params: ParamsOption = Path("params.yaml"),
    out: Annotated[Path, typer.Option(help="The markdown report; its figures are written next to it.")] = Path(
        "reports/results.md"),
    labels: Annotated[Path, typer.Option(help="The extract output, for the label figure.")] = LABELS_DIR,
    clips: Annotated[Path, typer.Option(help="The ingest output the labels refer to.")] = CLIPS_DIR,
    eval_chart: Annotated[Path, typer.Option(help="The evaluate stage's bar chart, linked from the report.")] = Path(
        "reports/eval.png"),
) -> None:
    """Tables of the baseline, every `dvc exp` experiment of it and the workspace, like the paper's."""
    from hrp_pipeline.config import Params
    from hrp_pipeline.report import run_report

    with user_errors():
        Params.load(params)  # the workspace's params are checked as every stage checks them
        revisions = run_report(params.parent, out, labels, clips, eval_chart)
    typer.echo(f"wrote {out}: {len(revisions)} row(s): " + ", ".join(", ".join([r.name, *r.also]) for r in revisions))

"""The ``hrp-pipeline`` command: every stage, as dvc.yaml calls it, plus the viewers."""

from __future__ import annotations

import typer

from stages.common import one_line_errors
from stages import (
    base_encoder,
    demos,
    detect,
    evaluate,
    extract,
    ingest,
    pretrain,
    probe,
    report,
    show_cameras,
    show_clips,
    show_labels,
    show_results,
    train_policy,
    verify,
)

app = typer.Typer(
    name="hrp-pipeline",
    help="HRP: mine affordance labels from human video and pre-train robot encoders on them.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
COMMANDS = {
    "ingest": ingest, "detect": detect, "extract": extract, "base-encoder": base_encoder, "pretrain": pretrain,
    "demos": demos, "train-policy": train_policy, "evaluate": evaluate, "probe": probe, "report": report,
    "show-clips": show_clips, "show-labels": show_labels, "show-cameras": show_cameras,
    "show-results": show_results, "verify": verify,
}
for name, module in COMMANDS.items():
    app.command(name)(one_line_errors(module.main))

if __name__ == "__main__":
    app()

"""The ``hrp-pipeline`` command: every stage, as dvc.yaml calls it, plus the viewers."""

from __future__ import annotations

import typer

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
app.command("ingest")(ingest.main)
app.command("detect")(detect.main)
app.command("extract")(extract.main)
app.command("base-encoder")(base_encoder.main)
app.command("pretrain")(pretrain.main)
app.command("demos")(demos.main)
app.command("train-policy")(train_policy.main)
app.command("evaluate")(evaluate.main)
app.command("probe")(probe.main)
app.command("report")(report.main)
app.command("show-clips")(show_clips.main)
app.command("show-labels")(show_labels.main)
app.command("show-cameras")(show_cameras.main)
app.command("show-results")(show_results.main)
app.command("verify")(verify.main)

if __name__ == "__main__":
    app()

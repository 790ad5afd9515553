"""``hrp-pipeline verify``: re-hash outputs and cache objects against dvc.lock; ``--repair`` fixes them."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import user_errors


def main(
    repair: Annotated[bool, typer.Option("--repair", help="Fix what differs: restore damaged cache objects from "
                                         "intact copies (or remove them), check outputs out again, restore "
                                         "git-kept ones from git, re-run stages whose output is intact nowhere.")]
    = False,
    root: Annotated[Path, typer.Option(help="The repository (the folder with dvc.yaml and dvc.lock).")] = Path("."),
) -> None:
    """Check every output dvc.lock records, and its DVC cache objects, file by file (md5)."""
    from hrp_pipeline.verify import ProjectError, verify
    from hrp_pipeline.verify import repair as repair_outputs

    if not (root / "dvc.lock").is_file():
        typer.secho(f"error: no dvc.lock in {root.resolve()} (run `dvc repro` first, or pass --root)",
                    fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    with user_errors(ProjectError):
        report = verify(root)
    for line in report.lines():
        typer.echo(line)
    if report.findings and repair:
        report = repair_outputs(root, report, echo=typer.echo)
        first, *rest = report.lines()
        for line in [f"after repair: {first}", *rest]:
            typer.echo(line)
    elif report.findings:
        typer.echo("run `hrp-pipeline verify --repair` to fix them")
    raise typer.Exit(1 if report.findings else 0)

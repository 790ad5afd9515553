"""Keep a `dvc exp` experiment's results in the repository: its metrics and per-rollout rows.

``dvc exp run -n NAME`` stores an experiment's files in a git ref of its own, which a clone does
not fetch and ``dvc exp gc`` removes. This copies the files the README's study numbers come from
(``metrics/eval.json``, ``eval_paired.json``, ``eval_episodes.json``, ``probe.json``,
``labels_qa.json`` and ``params.yaml``) out of that ref into ``reports/study/NAME/``::

    python scripts/keep_experiment.py study study-truth     # `make study` runs it after the runs

and ``hrp-pipeline show-results --episodes reports/study/NAME/eval_episodes.json`` recomputes
every success rate and paired test from the kept rows.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

FILES = ("metrics/eval.json", "metrics/eval_paired.json", "metrics/eval_episodes.json", "metrics/probe.json",
         "metrics/labels_qa.json", "params.yaml")


def experiment_commit(name: str, root: Path = Path(".")) -> str:
    """The commit of the newest experiment named ``name`` (refs/exps/<baseline>/<name>)."""
    refs = subprocess.run(["git", "for-each-ref", "--sort=-committerdate", "--format=%(refname) %(objectname)",
                           "refs/exps"], cwd=root, capture_output=True, text=True, check=True).stdout.split("\n")
    for line in refs:
        if line and line.split()[0].rsplit("/", 1)[-1] == name:
            return line.split()[1]
    raise SystemExit(f"error: no experiment named {name!r} (run `dvc exp run -n {name} ...` first; "
                     f"`dvc exp list` shows the names)")


def keep(name: str, out_root: Path, root: Path = Path(".")) -> tuple[Path, str | None]:
    """Copy experiment ``name``'s files into ``out_root/name``; return the folder and the commit of
    the experiment kept there before (``None`` if none). The files kept before are removed first, so
    a file the new experiment lacks cannot stay behind beside its rows; other files (a README
    written by hand) are left alone."""
    commit = experiment_commit(name, root)
    out = out_root / name
    out.mkdir(parents=True, exist_ok=True)
    before = (out / "COMMIT").read_text().strip() if (out / "COMMIT").is_file() else None
    for kept in (*(Path(path).name for path in FILES), "COMMIT"):
        (out / kept).unlink(missing_ok=True)
    for path in FILES:
        shown = subprocess.run(["git", "show", f"{commit}:{path}"], cwd=root, capture_output=True)
        if shown.returncode == 0:
            (out / Path(path).name).write_bytes(shown.stdout)
    (out / "COMMIT").write_text(f"{commit}\n")
    return out, before


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="+", help="experiment names (dvc exp run -n NAME)")
    parser.add_argument("--out", type=Path, default=Path("reports/study"))
    args = parser.parse_args(argv)
    for name in args.names:
        out, before = keep(name, args.out)
        replaced = f" (replacing the files kept from experiment {before[:10]})" if before else ""
        print(f"kept {name}: {out}{replaced}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

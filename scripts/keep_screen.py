"""Keep a screened encoder's rollouts beside a study's, paired on the same starts.

A screen tries one encoder change cheaply: its base policies alone, on some of the study's tasks
and seeds, evaluated from the study's starts (``eval_starts`` depends only on ``sim.seed``, the
policy seed and the episode), without re-running the study's controls. This writes one
per-rollout file holding the screen's ``base`` rows renamed ``NAME`` and the study's rows of the
same tasks (base, references, random), so that::

    python scripts/keep_screen.py NAME SCREEN/eval_episodes.json STUDY/eval_episodes.json \\
        --params SCREEN/params.yaml
    hrp-pipeline show-results --episodes reports/study/screens/NAME/eval_episodes.json \\
        --compare NAME:random --compare NAME:base --compare NAME:proprio

recomputes every number of the screen (docs/experiments.md, "Encoders above the blind floor").
The screen's own rows of a reference the study also has (e.g. ``proprio``) must equal the
study's, rollout for rollout: that is the check that both were rolled out from the same starts
by the same simulator; a screen whose rows differ is refused. A screen run ``--unpaired`` (on a
machine whose simulator differs from the study's: another CPU renders other frames) carries its
own default ``base`` rows and is kept alone, its rows unchanged but ``random`` (``NAME_random``).
A kept screen is given more seeds with ``--extend``: a second run of the same screen at other seeds
(``seeds=[...]``) that repeats at least one kept seed, whose rollouts there must equal the kept
ones (the same simulator, the same policies); its other seeds' rows join the kept file.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import yaml


def merge(name: str, screen: list[dict], study: list[dict], with_random: bool = False) -> list[dict]:
    """The study's rows of the screen's tasks and seeds, then the screen's base rows as ``name``
    (and, with ``with_random``, its own random-init rows as ``NAME_random``: a screen that changes
    how every encoder is read, e.g. the pooling, rolls its random-init control again)."""
    cells = {cell(r) for r in screen}  # a screen may take fewer seeds than its study
    names = {r["encoder"] for r in study}
    if name in names:
        raise SystemExit(f"error: the study already has rows named {name!r}: pick another name")
    kept = [r for r in study if cell(r) in cells]
    renamed = {"base": name, **({"random": f"{name}_random"} if with_random else {})}
    if with_random and not any(r["encoder"] == "random" for r in screen):
        raise SystemExit("error: --with-random, but the screen has no random rows")
    for reference in sorted({r["encoder"] for r in screen} - set(renamed)):
        theirs = {key(r): (r["success"], r["steps"]) for r in kept if r["encoder"] == reference}
        mine = {key(r): (r["success"], r["steps"]) for r in screen if r["encoder"] == reference}
        if reference in names and mine != theirs:
            raise SystemExit(f"error: the screen's {reference} rollouts differ from the study's: "
                             "not the same starts, or not the same simulator")
    starts = {key(r) for r in kept if r["encoder"] == "base"}
    rows = [dict(r, encoder=renamed[r["encoder"]]) for r in screen if r["encoder"] in renamed]
    if {key(r) for r in rows} - starts:
        raise SystemExit("error: the screen has rollouts from starts the study's base rows do not have")
    return kept + rows


def key(row: dict) -> tuple:
    return row["task"], row["policy_seed"], row["episode"], row["start_seed"]


def cell(row: dict) -> tuple:
    """The (task, policy seed) a rollout belongs to: the unit a policy is trained for."""
    return row["task"], row["policy_seed"]


def own_rows(name: str, screen: list[dict], with_random: bool = False) -> list[dict]:
    """An unpaired screen's rows as they are (``NAME``, its own default ``base``, the references),
    its random-init rows renamed ``NAME_random`` with ``with_random``: every row on the same starts."""
    names = {r["encoder"] for r in screen}
    for needed in (name, "base", *(["random"] if with_random else [])):
        if needed not in names:
            raise SystemExit(f"error: an unpaired screen needs its own {needed!r} rows; it has {sorted(names)}")
    if f"{name}_random" in names:
        raise SystemExit(f"error: the screen already has rows named {name}_random")
    starts = {e: {key(r) for r in screen if r["encoder"] == e} for e in names}
    if len({frozenset(s) for s in starts.values()}) > 1:
        raise SystemExit("error: the screen's rows are not all from the same starts")
    return [dict(r, encoder=f"{name}_random") if with_random and r["encoder"] == "random" else r for r in screen]


def extend(kept: list[dict], new: list[dict], kept_params: dict | None = None,
           new_params: dict | None = None) -> tuple[list[dict], dict | None]:
    """The kept rows plus the new run's rows of the (task, seed) cells the kept rows lack, and the
    params with the seeds of both. The cells both have must match rollout for rollout (every row the
    same), and both runs must be the same screen but for its seeds."""
    names = {r["encoder"] for r in kept}
    if {r["encoder"] for r in new} != names:
        raise SystemExit(f"error: --extend: the new rows are of {sorted({r['encoder'] for r in new})}, "
                         f"the kept ones of {sorted(names)}")
    if kept_params is not None and new_params is not None:
        if dict(kept_params, seeds=None) != dict(new_params, seeds=None):
            raise SystemExit("error: --extend: the new run's params differ from the kept ones in more than the seeds")
    cells = {cell(r) for r in kept}
    both = {cell(r) for r in new} & cells
    if not both:
        raise SystemExit("error: --extend: the new run repeats none of the kept (task, seed) cells, so nothing "
                         "checks that it ran on the same simulator: include one kept seed")

    def outcomes(rows: list[dict]) -> list[tuple]:
        return sorted((key(r), r["encoder"], r["success"], r["steps"]) for r in rows if cell(r) in both)

    if outcomes(new) != outcomes(kept):
        raise SystemExit(f"error: --extend: the rollouts of the cells both runs have ({len(both)}) differ: "
                         "another simulator (CPU) or other policies than the kept screen's")
    rows = kept + [r for r in new if cell(r) not in cells]
    params = None if new_params is None else \
        dict(new_params, seeds=sorted({*(kept_params or {}).get("seeds", []), *new_params["seeds"]}))
    return rows, params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("name", help="the screened encoder's row name (no '-')")
    parser.add_argument("screen", type=Path, help="the screen's evaluate rows (eval_episodes.json)")
    parser.add_argument("study", type=Path, help="the study's kept rows, e.g. reports/study/screens/mae1000pc/eval_episodes.json "
                        "(what scripts/screen_encoder.py pairs with by default)")
    parser.add_argument("--params", type=Path, help="the screen's params.yaml, kept beside the rows")
    parser.add_argument("--with-random", action="store_true",
                        help="keep the screen's own random-init rows as NAME_random (not checked against the study's)")
    parser.add_argument("--unpaired", action="store_true",
                        help="keep the screen's rows alone (it has its own default base rows), not beside the study's")
    parser.add_argument("--extend", action="store_true",
                        help="add the screen's other seeds to the kept screen of this name (a repeated seed is checked)")
    parser.add_argument("--out", type=Path, default=Path("reports/study/screens"))
    args = parser.parse_args()
    if "-" in args.name:
        raise SystemExit(f"error: {args.name!r}: a row name may not contain '-'")
    screen = json.loads(args.screen.read_text())
    rows = own_rows(args.name, screen, args.with_random) if args.unpaired else \
        merge(args.name, screen, json.loads(args.study.read_text()), args.with_random)
    out = args.out / args.name
    params = None
    if args.extend:
        if not (out / "eval_episodes.json").exists():
            raise SystemExit(f"error: --extend: no kept screen at {out}")
        kept_params = yaml.safe_load((out / "params.yaml").read_text()) if (out / "params.yaml").exists() else None
        new_params = yaml.safe_load(args.params.read_text()) if args.params else None
        rows, params = extend(json.loads((out / "eval_episodes.json").read_text()), rows, kept_params, new_params)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval_episodes.json").write_text(json.dumps(rows, indent=1) + "\n")
    if params is not None:  # extended: both runs' seeds
        (out / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    elif args.params:
        shutil.copyfile(args.params, out / "params.yaml")
    print(f"{len(rows)} rollouts -> {out / 'eval_episodes.json'}")


if __name__ == "__main__":
    main()

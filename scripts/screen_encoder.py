"""Screen one base-encoder change against a kept study, from the study's own starts.

A full study costs over an hour here; a screen asks one question of one change (e.g. longer MAE)
for a fraction of it: it builds the changed base encoder, trains its base policies on the tasks
that need the image at the study's seeds, and rolls them out from the study's starts with the
no-image floor as the check that the starts are the same. Its rows are then kept beside the
study's (scripts/keep_screen.py), so the changed encoder is compared pair for pair with the
study's base, random-init encoder and floor, without re-running them::

    python scripts/screen_encoder.py mae2000 encoder.mae.steps=2000      # after `make run`
    hrp-pipeline show-results --episodes reports/study/screens/mae2000/eval_episodes.json \\
        --compare mae2000:random --compare mae2000:mae1000pc --compare mae2000:proprio

By default it pairs with ``reports/study/screens/mae1000pc`` (policy seeds 0-4, where the screens
choose; the studies read seeds 5-24): there ``mae1000pc`` is today's default base encoder, and
``base`` / ``hrp`` are the 200-step ones of the study it was screened against.

It runs in the checkout (reading ``data/clips`` and ``data/demos``), with the study's seeds,
episodes and precision (read from the kept study's ``params.yaml``: a study run with float32
forced is screened in float32), and works under ``.cache/screens/NAME/``, outside DVC's outputs.
On a machine whose simulator differs from the study's (another CPU renders other frames, so the
floor's rollouts differ and pairing is refused), ``--unpaired`` takes only the study's seeds,
episodes and precision and rolls out, beside the screened encoder (as ``NAME``), the checkout's
own default base encoder (``models/base``, from ``make run``, as ``base``), each row's policies
trained with the screen's params: every comparison then stays within the screen. A policy-side
change (e.g. ``policy.frozen_copies``) is screened paired against such a screen's kept rows
instead, whose floor this machine reproduces.
A change to the frames the base encoder pre-trains on (``ingest.*``) is screened with ``--ingest``:
the screen ingests them into its own folder first (the checkout's ``data/clips`` stays as it is)::

    python scripts/screen_encoder.py mix "ingest.sources=[{source: synthetic, share: 0.5}, {source: sim_play, share: 0.5}]" --ingest

A kept screen takes more seeds with ``--extend`` and ``seeds=[...]``, one of them a kept seed: the
check that this machine rolls out the same there (evaluate then runs ``--no-cache``, so the repeated
seed is rolled out again, not read from the rollout cache)::

    python scripts/screen_encoder.py kp encoder.pool=grid2kp "seeds=[4,5,6,7,8,9]" --with-random --unpaired --extend

What it cannot show: the screened encoder's HRP; a screen of 3 tasks x 5 seeds x 12 episodes
(180 pairs) resolves about 0.1, not 0.05.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import yaml

from hrp_pipeline.contract import CLIPS_DIR  # the ingest output the stages read by default
from hrp_pipeline.evaluation import IMAGE_TASKS  # the tasks a blind policy cannot solve: where an encoder can show
PRECISION_KEYS = (("encoder", "bf16"), ("pretrain", "bf16"), ("policy", "bf16"), ("policy", "embed_bf16"))


def screen_params(params: dict, study: dict, overrides: list[str], with_random: bool = False) -> dict:
    """params.yaml for the screen: the study's seeds, episodes and precision, the image tasks, the
    floor as the only reference (and the random-init control, ``with_random``), then ``KEY=VALUE``
    overrides (dotted keys, YAML values)."""
    out = yaml.safe_load(yaml.safe_dump(params))
    out["seeds"] = study["seeds"]
    out["sim"]["eval_episodes"] = study["sim"]["eval_episodes"]
    out["sim"]["seed"] = study["sim"]["seed"]
    out["sim"]["tasks"] = list(IMAGE_TASKS)
    out["sim"]["references"] = ["proprio", "random"] if with_random else ["proprio"]
    for section, key in PRECISION_KEYS:
        out[section][key] = study[section][key]
    for text in overrides:
        key, eq, value = text.partition("=")
        if not eq:
            raise SystemExit(f"error: {text!r}: expected KEY=VALUE, e.g. encoder.mae.steps=1000")
        *parents, last = key.split(".")
        node = out
        for part in parents:
            if not isinstance(node.get(part), dict):
                raise SystemExit(f"error: {key}: params.yaml has no section {part!r} there")
            node = node[part]
        if last not in node:
            raise SystemExit(f"error: {key}: params.yaml has no such key")
        node[last] = yaml.safe_load(value)
    return out


def run(*args: str) -> None:
    """Run one command; a failing one ends the screen with its exit code (its own error line says why)."""
    print("+", " ".join(args), flush=True)
    code = subprocess.run(args).returncode
    if code:
        raise SystemExit(code)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("name", help="the screened encoder's row name (no '-')")
    parser.add_argument("overrides", nargs="*", help="KEY=VALUE params of the change, e.g. encoder.mae.steps=1000")
    parser.add_argument("--study", type=Path, default=Path("reports/study/screens/mae1000pc"),
                        help="the kept study (or kept screen) to pair with: its seeds, episodes and rows")
    parser.add_argument("--with-random", action="store_true",
                        help="also train and roll out the random-init control on the changed encoder (for a change "
                             "that reads every encoder differently, e.g. encoder.pool): kept as NAME_random")
    parser.add_argument("--unpaired", action="store_true",
                        help="also roll out the checkout's models/base as base and keep the screen's rows alone "
                             "(on another CPU than the study's: its floor cannot match)")
    parser.add_argument("--ingest", action="store_true",
                        help="the change is to the frames the base encoder pre-trains on (ingest.* overrides, e.g. "
                             "a mix with sim_play): ingest them with the screen's params into its own folder and "
                             "pre-train there instead of on the checkout's data/clips")
    parser.add_argument("--extend", action="store_true",
                        help="add this run's seeds to the kept screen of this name (e.g. seeds=[4,5,6] after a screen "
                             "of seeds 0-4: a repeated seed must roll out the same)")
    args = parser.parse_args()
    if "-" in args.name:
        raise SystemExit(f"error: {args.name!r}: a row name may not contain '-'")
    if not args.ingest and any(text.startswith("ingest.") for text in args.overrides):
        raise SystemExit("error: ingest.* overrides change the frames the base encoder pre-trains on, which a screen "
                         "reads from data/clips unless --ingest makes them: add --ingest")
    study = yaml.safe_load((args.study / "params.yaml").read_text())
    params = screen_params(yaml.safe_load(Path("params.yaml").read_text()), study, args.overrides, args.with_random)
    work = Path(".cache/screens") / args.name
    work.mkdir(parents=True, exist_ok=True)
    path = Path("params.yaml").resolve().parent / f"params-screen-{args.name}.yaml"  # paths in it: the checkout's
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    cli = [sys.executable, "-m", "stages.cli"]
    default = Path("models/base")
    if args.unpaired and not (default / "encoder.safetensors").exists():
        raise SystemExit(f"error: --unpaired rolls out the checkout's {default}, which is missing: "
                         "run `make run` first")
    try:
        encoder, built_from = work / "encoder", work / "encoder-params.yaml"
        # A screen stopped after its MAE resumes there, with the same params only.
        if not ((encoder / "encoder.safetensors").exists() and built_from.exists()
                and built_from.read_text() == path.read_text()):
            built_from.unlink(missing_ok=True)
            clips = work / "clips" if args.ingest else CLIPS_DIR
            if args.ingest:
                run(*cli, "ingest", "--params", str(path), "--out", str(clips))
            run(*cli, "base-encoder", "--params", str(path), "--clips", str(clips), "--out", str(encoder),
                "--plots", str(work / "mae"))
            built_from.write_text(path.read_text())
        # paired: the screened encoder's rows are its base rows (keep_screen renames them NAME)
        encoders = {args.name: encoder, "base": default} if args.unpaired else {"base": encoder}
        for seed in params["seeds"]:
            for row, encoder_dir in encoders.items():
                run(*cli, "train-policy", "--params", str(path), "--encoder", str(encoder_dir), "--seed", str(seed),
                    "--out", str(work / "policies" / row / f"seed-{seed}"), "--plots", str(work / "plots"))
            for reference in params["sim"]["references"]:
                run(*cli, "train-policy", "--params", str(path), "--encoder", str(encoder), "--reference", reference,
                    "--seed", str(seed), "--out", str(work / "policies" / reference / f"seed-{seed}"),
                    "--plots", str(work / "plots"))
        out = work / "eval"
        named = [arg for row, encoder_dir in encoders.items() for arg in ("--encoder", f"{row}={encoder_dir}")]
        run(*cli, "evaluate", "--params", str(path), *named, "--policies", str(work / "policies"),
            "--metrics", str(out / "eval.json"), "--plot-rows", str(out / "eval_episodes.json"),
            "--paired", str(out / "eval_paired.json"), "--chart", str(out / "eval.png"), "--gifs", str(out / "gifs"),
            *(["--no-cache"] if args.extend else []))
        (work / "params.yaml").write_text(path.read_text())
    finally:
        path.unlink(missing_ok=True)
    run(sys.executable, str(Path(__file__).with_name("keep_screen.py")), args.name, str(out / "eval_episodes.json"),
        str(args.study / "eval_episodes.json"), "--params", str(work / "params.yaml"),
        *(["--with-random"] if args.with_random else []), *(["--unpaired"] if args.unpaired else []),
        *(["--extend"] if args.extend else []))


if __name__ == "__main__":
    main()

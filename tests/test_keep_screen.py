"""scripts/keep_screen.py keeps a screened encoder's rollouts beside a study's, on the same starts."""

from __future__ import annotations

import json
import sys

import pytest
import yaml

from hrp_pipeline.config import Params
from hrp_pipeline.ingest.config import IngestConfig
from hrp_pipeline.sim.config import SimConfig
from stages.cli import app
from tests.conftest import REPO
from tests.helpers import load_script
from typer.testing import CliRunner

keep_screen = load_script("keep_screen")


def _rollouts(encoder, tasks=("assembly", "hammer"), seeds=(0, 1), flip=False):
    return [{"encoder": encoder, "task": task, "policy_seed": seed, "episode": i, "start_seed": 1000 * seed + i,
             "success": int((i + seed + len(encoder)) % 3 == 0) ^ int(flip and i == 0), "steps": 100 + i}
            for task in tasks for seed in seeds for i in range(4)]


def test_the_screen_rows_join_the_study_rows_of_their_tasks_under_their_name(tmp_path, monkeypatch):
    study = [r for e in ("base", "proprio", "random") for r in _rollouts(e, tasks=("assembly", "bin-picking", "hammer"))]
    screen = _rollouts("base") + _rollouts("proprio")
    for r in screen:
        if r["encoder"] == "base":
            r["success"] = 1 - r["success"]  # the screened encoder: other outcomes than the study's base
    (tmp_path / "screen.json").write_text(json.dumps(screen))
    (tmp_path / "study.json").write_text(json.dumps(study))
    monkeypatch.setattr(sys, "argv", ["keep_screen", "wide", str(tmp_path / "screen.json"), str(tmp_path / "study.json"),
                                      "--out", str(tmp_path / "kept")])
    keep_screen.main()
    kept = json.loads((tmp_path / "kept" / "wide" / "eval_episodes.json").read_text())
    assert {r["task"] for r in kept} == {"assembly", "hammer"}  # bin-picking: not screened
    assert [r for r in kept if r["encoder"] == "wide"] == [dict(r, encoder="wide") for r in screen[:16]]
    assert len([r for r in kept if r["encoder"] == "base"]) == 16
    result = CliRunner().invoke(app, ["show-results", "--episodes", str(tmp_path / "kept" / "wide" / "eval_episodes.json"),
                                      "--probe", str(tmp_path / "none.json"), "--compare", "wide:random"])
    assert result.exit_code == 0, result.output
    random = {(r["task"], r["policy_seed"], r["start_seed"]): r["success"] for r in study if r["encoder"] == "random"}
    pairs = [(w["success"], random[w["task"], w["policy_seed"], w["start_seed"]]) for w in screen[:16]]
    wins, losses = sum(w and not r for w, r in pairs), sum(r and not w for w, r in pairs)
    assert f"{wins} pairs only wide succeeds, {losses} only random encoder, n = 16 pairs" in result.output
    assert "seed-aware: wide − random encoder" in result.output


def test_a_screen_from_other_starts_is_refused():
    study = _rollouts("base") + _rollouts("proprio")
    with pytest.raises(SystemExit, match="proprio rollouts differ from the study's"):
        keep_screen.merge("wide", _rollouts("base") + _rollouts("proprio", flip=True), study)
    with pytest.raises(SystemExit, match="already has rows named 'proprio'"):
        keep_screen.merge("proprio", _rollouts("base"), study)
    fewer = keep_screen.merge("wide", _rollouts("base", seeds=(1,)) + _rollouts("proprio", seeds=(1,)), study)
    assert {r["policy_seed"] for r in fewer} == {1}  # a screen of fewer seeds keeps the study's rows of its seeds
    assert len(fewer) == 3 * 8


def test_a_screen_with_its_own_random_control_keeps_it_under_its_own_name():
    """A pooling screen reads the random-init encoder differently too: its random rows are kept as
    NAME_random beside the study's random rows, while its floor is still checked."""
    study = [r for e in ("base", "proprio", "random") for r in _rollouts(e)]
    own_random = _rollouts("random", flip=True)  # other outcomes than the study's random rows
    kept = keep_screen.merge("kp", _rollouts("base") + _rollouts("proprio") + own_random, study, with_random=True)
    assert [r for r in kept if r["encoder"] == "kp_random"] == [dict(r, encoder="kp_random") for r in own_random]
    assert [r for r in kept if r["encoder"] == "random"] == _rollouts("random")
    with pytest.raises(SystemExit, match="random rollouts differ"):  # without the flag: checked, and refused
        keep_screen.merge("kp", _rollouts("base") + own_random, study)
    with pytest.raises(SystemExit, match="proprio rollouts differ"):
        keep_screen.merge("kp", _rollouts("base") + _rollouts("proprio", flip=True) + own_random, study, with_random=True)
    with pytest.raises(SystemExit, match="no random rows"):
        keep_screen.merge("kp", _rollouts("base"), study, with_random=True)


def test_an_unpaired_screen_is_kept_alone_with_its_own_base_rows(tmp_path, monkeypatch):
    """On another CPU the study's floor cannot be matched: the screen carries its own default base
    rows and is kept as it is (its random rows renamed), all its rows from the same starts."""
    screen = [r for e in ("kp", "base", "proprio", "random") for r in _rollouts(e)]
    (tmp_path / "screen.json").write_text(json.dumps(screen))
    monkeypatch.setattr(sys, "argv", ["keep_screen", "kp", str(tmp_path / "screen.json"), str(tmp_path / "absent.json"),
                                      "--with-random", "--unpaired", "--out", str(tmp_path / "kept")])
    keep_screen.main()  # the study's rows are not read
    kept = json.loads((tmp_path / "kept" / "kp" / "eval_episodes.json").read_text())
    assert kept == [dict(r, encoder="kp_random") if r["encoder"] == "random" else r for r in screen]
    with pytest.raises(SystemExit, match="needs its own 'base' rows"):
        keep_screen.own_rows("kp", [r for r in screen if r["encoder"] != "base"])
    with pytest.raises(SystemExit, match="needs its own 'random' rows"):
        keep_screen.own_rows("kp", [r for r in screen if r["encoder"] != "random"], with_random=True)
    with pytest.raises(SystemExit, match="not all from the same starts"):
        keep_screen.own_rows("kp", screen + _rollouts("pose", seeds=(0, 2)))


def test_a_kept_screen_is_extended_by_a_run_of_other_seeds_that_repeats_one(tmp_path, monkeypatch):
    """More seeds for a kept screen: the repeated seed must roll out the same (the same simulator and
    policies), the new seeds' rows join the kept ones, and the kept params take the seeds of both."""
    encoders = ("kp", "base", "proprio", "random")
    first = [r for e in encoders for r in _rollouts(e, seeds=(0, 1))]
    second = [r for e in encoders for r in _rollouts(e, seeds=(1, 2, 3))]
    params = {"seeds": [0, 1], "sim": {"eval_episodes": 4}}
    (tmp_path / "first.json").write_text(json.dumps(first))
    (tmp_path / "second.json").write_text(json.dumps(second))
    (tmp_path / "first.yaml").write_text(yaml.safe_dump(params))
    (tmp_path / "second.yaml").write_text(yaml.safe_dump(dict(params, seeds=[1, 2, 3])))
    common = ["--with-random", "--unpaired", "--out", str(tmp_path / "kept")]
    for rows, extra in (("first", []), ("second", ["--extend"])):
        monkeypatch.setattr(sys, "argv", ["keep_screen", "kp", str(tmp_path / f"{rows}.json"), str(tmp_path / "absent"),
                                          "--params", str(tmp_path / f"{rows}.yaml"), *common, *extra])
        keep_screen.main()
    kept = json.loads((tmp_path / "kept" / "kp" / "eval_episodes.json").read_text())
    assert len(kept) == 4 * 2 * 4 * 4  # 4 encoders x 2 tasks x seeds 0-3 x 4 episodes, seed 1 once
    assert sorted(map(keep_screen.key, kept)) == sorted(map(keep_screen.key, keep_screen.own_rows(
        "kp", [r for e in encoders for r in _rollouts(e, seeds=(0, 1, 2, 3))], with_random=True)))
    assert yaml.safe_load((tmp_path / "kept" / "kp" / "params.yaml").read_text())["seeds"] == [0, 1, 2, 3]

    renamed = keep_screen.own_rows("kp", first, with_random=True)
    with pytest.raises(SystemExit, match="differ: another simulator"):  # seed 1 rolled out otherwise
        keep_screen.extend(renamed, keep_screen.own_rows("kp", [
            r for e in encoders for r in _rollouts(e, seeds=(1, 2), flip=e == "proprio")], with_random=True))
    with pytest.raises(SystemExit, match="repeats none of the kept"):
        keep_screen.extend(renamed, keep_screen.own_rows(
            "kp", [r for e in encoders for r in _rollouts(e, seeds=(2, 3))], with_random=True))
    with pytest.raises(SystemExit, match="more than the seeds"):
        keep_screen.extend(renamed, renamed, params, dict(params, sim={"eval_episodes": 8}))
    with pytest.raises(SystemExit, match="the new rows are of"):
        keep_screen.extend(renamed, [r for r in renamed if r["encoder"] != "kp_random"])


def test_compare_is_checked_in_one_line(tmp_path):
    (tmp_path / "rows.json").write_text(json.dumps(_rollouts("base") + _rollouts("random")))
    runner = CliRunner()
    for args, message in ((["--compare", "base:random"], "--compare needs --episodes"),
                          (["--episodes", str(tmp_path / "rows.json"), "--compare", "base-random"], "expected FIRST:SECOND"),
                          (["--episodes", str(tmp_path / "rows.json"), "--compare", "base:wide"], "no rows of wide"),
                          (["--tasks", "hammer"], "--tasks needs --episodes"),
                          (["--episodes", str(tmp_path / "rows.json"), "--tasks", "drawer-open"],
                           "--tasks drawer-open: " + str(tmp_path / "rows.json") + " has no rows of that task")):
        result = runner.invoke(app, ["show-results", "--probe", str(tmp_path / "none.json"), *args])
        assert result.exit_code == 1 and result.output.strip().splitlines()[-1].startswith("error: ")
        assert message in result.output and "Traceback" not in result.output


screen_encoder = load_script("screen_encoder")


def test_a_screen_takes_the_study_seeds_and_episodes_the_image_tasks_and_its_overrides():
    params = yaml.safe_load(open(REPO / "params.yaml"))
    study = {"seeds": [0, 1, 2, 3, 4], "sim": {"eval_episodes": 12, "seed": 0}, "encoder": {"bf16": False},
             "pretrain": {"bf16": False}, "policy": {"bf16": False, "embed_bf16": False}}  # a float32 study
    screen = screen_encoder.screen_params(params, study, ["encoder.mae.steps=1000", "encoder.pool=mean"])
    assert screen["seeds"] == [0, 1, 2, 3, 4] and screen["sim"]["eval_episodes"] == 12
    assert screen["sim"]["tasks"] == ["assembly-v3", "bin-picking-v3", "hammer-v3"]
    assert screen["sim"]["references"] == ["proprio"]
    assert screen["encoder"]["mae"]["steps"] == 1000 and screen["encoder"]["pool"] == "mean"
    assert screen["policy"]["embed_bf16"] is False and params["policy"]["embed_bf16"] == "auto"  # a copy
    sim = SimConfig.from_params(Params.of(screen))  # params the stages accept
    assert sim.references == ("proprio",) and sim.eval_episodes == 12
    with_random = screen_encoder.screen_params(params, study, ["encoder.pool=grid2kp"], with_random=True)
    assert with_random["sim"]["references"] == ["proprio", "random"] and with_random["encoder"]["pool"] == "grid2kp"
    assert SimConfig.from_params(Params.of(with_random)).references == ("proprio", "random")
    mix = screen_encoder.screen_params(  # a change to the base encoder's frames (--ingest): a list of mappings
        params, study, ["ingest.sources=[{source: synthetic, share: 0.5}, {source: sim_play, share: 0.5}]"])
    assert IngestConfig.from_params(Params.of(mix)).source_names == ("synthetic", "sim_play")
    for bad, message in (("encoder.mae.stepz=1", "no such key"), ("encoder.mae", "expected KEY=VALUE"),
                         ("encoderx.mae.steps=1", "no section 'encoderx'")):
        with pytest.raises(SystemExit, match=message):
            screen_encoder.screen_params(params, study, [bad])


def test_a_screen_refuses_ingest_overrides_it_would_ignore(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["screen_encoder.py", "mix", "ingest.mix_clips=8"])
    with pytest.raises(SystemExit, match="add --ingest"):
        screen_encoder.main()


def test_tasks_keeps_only_their_rows_for_every_table_and_test(tmp_path):
    """--tasks hammer (or hammer-v3) gives what a file of hammer's rows alone gives, byte for byte."""
    rows = _rollouts("base") + _rollouts("random")
    (tmp_path / "rows.json").write_text(json.dumps(rows))
    (tmp_path / "hammer.json").write_text(json.dumps([r for r in rows if r["task"] == "hammer"]))
    runner = CliRunner()
    shown = {name: runner.invoke(app, ["show-results", "--probe", str(tmp_path / "none.json"), "--compare", "base:random",
                                       "--episodes", str(tmp_path / file), *extra])
             for name, file, extra in (("alone", "hammer.json", []), ("kept", "rows.json", ["--tasks", "hammer"]),
                                       ("v3", "rows.json", ["--tasks", "hammer-v3"]), ("all", "rows.json", []))}
    assert all(result.exit_code == 0 for result in shown.values()), [r.output for r in shown.values()]
    assert shown["kept"].output == shown["alone"].output == shown["v3"].output
    assert "assembly" in shown["all"].output and "assembly" not in shown["kept"].output


def test_episodes_pools_the_rows_of_several_runs_and_refuses_a_rollout_twice(tmp_path):
    """Two files of other seeds give what one file of all their rows gives; the same rollout in two
    files is refused in one line."""
    first, second = _rollouts("base", seeds=(0, 1)) + _rollouts("random", seeds=(0, 1)), \
        _rollouts("base", seeds=(2,)) + _rollouts("random", seeds=(2,))
    for name, rows in (("a", first), ("b", second), ("ab", first + second)):
        (tmp_path / f"{name}.json").write_text(json.dumps(rows))
    runner = CliRunner()
    def show(*files):
        return runner.invoke(app, ["show-results", "--probe", str(tmp_path / "none.json"), "--compare", "base:random",
                                   *(arg for f in files for arg in ("--episodes", str(tmp_path / f"{f}.json")))])
    pooled, whole = show("a", "b"), show("ab")
    assert pooled.exit_code == whole.exit_code == 0, pooled.output
    assert pooled.output == whole.output and "over 6 (task, seed) clusters" in pooled.output
    twice = show("a", "ab")
    assert twice.exit_code == 1 and twice.output.strip().splitlines()[-1].startswith("error: ")
    assert "both hold the rollout" in twice.output and "Traceback" not in twice.output
    # Runs of other tasks or encoders are refused (their rows would pool unequal runs per task), and
    # the tasks both hold are named: with them, the pooling goes on.
    (tmp_path / "c.json").write_text(json.dumps(_rollouts("base", tasks=("hammer",), seeds=(3,))
                                                + _rollouts("random", tasks=("hammer",), seeds=(3,))))
    (tmp_path / "d.json").write_text(json.dumps(_rollouts("base", seeds=(3,))))
    for files, message in ((("a", "c"), "add --tasks for the tasks both hold (--tasks hammer)"),
                           (("a", "d"), "holds the encoders base but"), (("a", "a"), "(or was given twice)")):
        refused = show(*files)
        assert refused.exit_code == 1 and refused.output.strip().splitlines()[-1].startswith("error: ")
        assert message in refused.output and "Traceback" not in refused.output, refused.output
    kept = runner.invoke(app, ["show-results", "--probe", str(tmp_path / "none.json"), "--episodes", str(tmp_path / "a.json"),
                               "--episodes", str(tmp_path / "c.json"), "--tasks", "hammer"])
    assert kept.exit_code == 0 and "over 3 (task, seed) clusters" in kept.output, kept.output


def test_the_probe_table_averages_the_tasks_it_shows(tmp_path):
    """With --tasks the probe's columns are those tasks and its average is theirs, not the stored
    average over every task the probe ran on; a probe without a shown task is refused in one line."""
    (tmp_path / "rows.json").write_text(json.dumps(_rollouts("base") + _rollouts("random")))
    cell = {"object": 0.5, "goal": None, "hand": 0.25}
    probe = {"base": {"assembly-v3": cell, "hammer-v3": {"object": 0.9, "goal": 0.1, "hand": 0.75},
                      "drawer-open-v3": {"object": -0.9, "goal": -0.9, "hand": -0.9},
                      "average": {"object": 0.17, "goal": -0.4, "hand": 0.03}}}
    (tmp_path / "probe.json").write_text(json.dumps(probe))
    runner = CliRunner()
    result = runner.invoke(app, ["show-results", "--episodes", str(tmp_path / "rows.json"),
                                 "--probe", str(tmp_path / "probe.json")])
    assert result.exit_code == 0, result.output
    lines = {tuple(line.split()[:2]): line.split()[2:] for line in result.output.splitlines() if line.startswith("base ")}
    assert lines[("base", "object")] == ["+0.50", "+0.90", "+0.70"]  # assembly, hammer, their mean
    assert lines[("base", "goal")] == ["-", "+0.10", "+0.10"]
    del probe["base"]["hammer-v3"]
    (tmp_path / "probe.json").write_text(json.dumps(probe))
    refused = runner.invoke(app, ["show-results", "--episodes", str(tmp_path / "rows.json"),
                                  "--probe", str(tmp_path / "probe.json")])
    assert refused.exit_code == 1 and refused.output.strip().splitlines()[-1].startswith("error: ")
    assert "no 'base' row for hammer-v3" in refused.output and "Traceback" not in refused.output


def test_pooled_runs_of_other_params_are_named(tmp_path):
    """Pooling runs whose params.yaml differ beyond seeds and sim.tasks says in which params."""
    runner = CliRunner()
    for name, seeds, lr in (("x", (0, 1), 0.001), ("y", (2,), 0.0001)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "eval_episodes.json").write_text(json.dumps(_rollouts("base", seeds=seeds)
                                                                       + _rollouts("random", seeds=seeds)))
        (tmp_path / name / "params.yaml").write_text(yaml.safe_dump({"seeds": list(seeds), "policy": {"lr": lr},
                                                                     "sim": {"tasks": ["hammer-v3"]}}))
    def show():
        return runner.invoke(app, ["show-results", "--probe", str(tmp_path / "none.json"),
                                   "--episodes", str(tmp_path / "x" / "eval_episodes.json"),
                                   "--episodes", str(tmp_path / "y" / "eval_episodes.json")])
    result = show()
    assert result.exit_code == 0, result.output
    assert "note: the pooled runs' params.yaml differ in policy.lr (beyond seeds" in result.output
    (tmp_path / "y" / "params.yaml").write_text((tmp_path / "x" / "params.yaml").read_text().replace("- 1\n", ""))
    assert "note:" not in show().output  # only the seeds differ

"""scripts/keep_experiment.py copies an experiment's results out of its git ref (refs/exps/...)."""

from __future__ import annotations

import subprocess

import pytest

from tests.helpers import load_script

keep_experiment = load_script("keep_experiment")


def git(root, *args):
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@x", *args], cwd=root, check=True,
                          capture_output=True, text=True).stdout.strip()


def test_the_newest_experiment_of_a_name_is_kept(tmp_path):
    root = tmp_path / "repo"
    (root / "metrics").mkdir(parents=True)
    git(root, "init", "-q", "-b", "main")
    (root / "params.yaml").write_text("seeds: [0]\n")
    git(root, "add", "-A")
    git(root, "commit", "-qm", "baseline")
    baseline = git(root, "rev-parse", "HEAD")
    for episodes in ("[1]", "[1, 0]"):  # two runs of the same name: the newer one counts
        (root / "metrics").mkdir(exist_ok=True)
        (root / "metrics" / "eval_episodes.json").write_text(episodes + "\n")
        (root / "metrics" / "eval.json").write_text("{}\n")
        git(root, "add", "-A")
        git(root, "commit", "-qm", f"exp {episodes}")
        git(root, "update-ref", f"refs/exps/{baseline[:2]}/{baseline[2:]}/study", "HEAD")
        git(root, "reset", "-q", "--hard", baseline)
    stale = root / "reports" / "study" / "study"
    stale.mkdir(parents=True)
    (stale / "probe.json").write_text("{}\n")  # kept from an older experiment that had a probe
    (stale / "COMMIT").write_text("0123456789abcdef\n")
    (stale / "README.md").write_text("notes\n")
    out, before = keep_experiment.keep("study", root / "reports" / "study", root)
    assert (out / "eval_episodes.json").read_text() == "[1, 0]\n" and (out / "params.yaml").exists()
    assert not (out / "probe.json").exists()  # not in that experiment: the older one's is gone
    assert before == "0123456789abcdef" and (out / "README.md").read_text() == "notes\n"
    assert keep_experiment.keep("study", root / "reports" / "study", root)[1] == (out / "COMMIT").read_text().strip()
    with pytest.raises(SystemExit, match="no experiment named 'nope'"):
        keep_experiment.keep("nope", root / "reports" / "study", root)

"""The cluster recipe of docs/real-data.md run for real: scripts/cluster/submit.sh with 2 shards per stage.

No Slurm here: a stand-in ``sbatch`` on PATH runs each job at once, in submission order, an array
once per task with ``SLURM_ARRAY_TASK_ID`` set as Slurm sets it (so a
dependency is met by the order; a failing job fails the submission, as ``afterok`` would stop the
chain). Everything else is real: the job scripts, the stage commands read from dvc.yaml, the
merges, ``dvc commit`` and DVC's cache with the repository's link types (hard links here). What it cannot show:
Slurm's own scheduling, several nodes on a shared file system.
"""

import hashlib
import os
import re
import shlex
import shutil
import stat
import sys
from pathlib import Path

import pytest
import yaml

from tests.helpers import REPO, copy_repo, dvc

pytestmark = [pytest.mark.dvc, pytest.mark.slow]

SMALL = {"ingest": {"synthetic": {"n_clips": 3, "frames_per_clip": 40}},
         "detect": {"workers": 1}, "extract": {"workers": 1}}
PER_CLIP = ("ingest", "detect", "extract")

FAKE_SBATCH = r"""#!/bin/bash
# Stand-in for Slurm's sbatch (tests/test_cluster.py): runs the job now; prints a job id.
echo "$*" >> sbatch.calls
array= wrap= args=()
while (($#)); do
  case $1 in
    --array=*) array=${1#--array=} ;;
    --wrap) wrap=$2; shift ;;
    --*) ;;  # --parsable, --dependency=..., --job-name=...: met by running in order
    *) args=("$@"); break ;;
  esac
  shift
done
{
  if [[ -n $wrap ]]; then bash -c "$wrap"
  elif [[ -n $array ]]; then
    for ((i = ${array%-*}; i <= ${array#*-}; i++)); do
      SLURM_ARRAY_TASK_ID=$i bash "${args[@]}" || exit 1
    done
  else bash "${args[@]}"
  fi
} >> sbatch.log 2>&1 || { echo "job failed: $wrap ${args[*]}" >&2; exit 1; }
echo $(($(wc -l < sbatch.calls)))  # job ids 1, 2, ... in submission order
"""


def documented_submissions(n: int) -> list[str]:
    """The sbatch lines docs/real-data.md spells out for 64 shards, for ``n`` shards and job ids 1, 2, ..."""
    text = (REPO / "docs" / "real-data.md").read_text()
    block = text[text.index("a=$(sbatch"):]
    block = block[: block.index("```")]
    names = {}
    calls = []
    for line in block.strip().splitlines():
        match = re.fullmatch(r"(?:(\w)=\$\()?(sbatch .*?)\)?", line.strip())
        command = re.sub(r"\$(\w)", lambda m: str(names[m[1]]), match[2])
        args = [a for a in shlex.split(command)[1:] if a != "--parsable"]
        calls.append(" ".join({"64": str(n), "--array=0-63": f"--array=0-{n - 1}"}.get(a, a) for a in args))
        if match[1]:
            names[match[1]] = len(calls)
    return calls


def test_submit_runs_shards_merges_and_dvc_commit_as_dvc_repro_would(tmp_path):
    sharded, plain = tmp_path / "sharded", tmp_path / "plain"
    run = copy_repo(sharded, SMALL)
    dvc(run, "config", "--local", "cache.type", "hardlink,symlink")  # paper scale's opt-in (docs/real-data.md, 6)
    shutil.copytree(REPO / "scripts", sharded / "scripts")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "sbatch").write_text(FAKE_SBATCH)
    (bin_dir / "sbatch").chmod(0o755)

    path = os.pathsep.join([str(bin_dir), str(Path(sys.executable).parent), os.environ["PATH"]])
    result = run("env", f"PATH={path}", "bash", "scripts/cluster/submit.sh", "2")
    log = (sharded / "sbatch.log").read_text() if (sharded / "sbatch.log").exists() else ""
    assert result.returncode == 0, result.stdout + result.stderr + log
    assert "ingest: 2 shards in job 1, merge in job 2" in result.stdout and "dvc commit in job 7" in result.stdout
    submitted = [" ".join(a for a in line.split() if a != "--parsable")
                 for line in (sharded / "sbatch.calls").read_text().splitlines()]
    assert submitted == documented_submissions(2)  # the documented lines are what submit.sh submits
    assert "kept 2 clips, 80 frames" in log and "kept 1 clips, 40 frames" in log and "kept 3 clips" in log
    assert "quality vs ground truth" in log  # the extract merge wrote the QA
    assert not list((sharded / "data").rglob("*-shard-*"))  # the merges consumed every part

    # DVC sees the three stages as run: nothing to do, and the hashes of a plain `dvc repro extract`.
    assert "Data and pipelines are up to date" in dvc(run, "status", *PER_CLIP)
    out = dvc(run, "repro", "extract")
    assert all(f"Stage '{s}' didn't change" in out for s in PER_CLIP) and "Running stage" not in out
    plain_run = copy_repo(plain, SMALL)
    dvc(plain_run, "repro", "extract")
    locks = [yaml.safe_load((root / "dvc.lock").read_text())["stages"] for root in (sharded, plain)]
    for stage in PER_CLIP:
        assert locks[0][stage]["outs"] == locks[1][stage]["outs"], stage
        assert locks[0][stage]["cmd"] == locks[1][stage]["cmd"]

    # With the opt-in, not stored twice: every output file is a hard link to its cache entry, read-only.
    outputs = [p for stage in PER_CLIP for out in locks[0][stage]["outs"] if (sharded / out["path"]).is_dir()
               for p in (sharded / out["path"]).rglob("*") if p.is_file()]
    inodes = {p.stat().st_ino for p in (sharded / ".dvc" / "cache").rglob("*") if p.is_file()}
    assert len(outputs) > 10 and all(p.stat().st_ino in inodes and p.stat().st_nlink == 2 for p in outputs)
    assert not any(p.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH) for p in outputs)

    # Shards and a merge again over the linked outputs (as after a failed job): the cache stays intact.
    for task in ("0", "1"):
        assert run("env", f"PATH={path}", f"SLURM_ARRAY_TASK_ID={task}", "bash", "scripts/cluster/stage.sbatch",
                   "ingest", "2").returncode == 0
    assert run("env", f"PATH={path}", "bash", "scripts/cluster/stage.sbatch", "ingest", "2", "--merge").returncode == 0
    missing = run("env", f"PATH={path}", "bash", "scripts/cluster/stage.sbatch", "ingest", "2")
    assert missing.returncode != 0 and "not an array task" in missing.stderr
    for entry in (sharded / ".dvc" / "cache" / "files" / "md5").rglob("*"):
        if entry.is_file():
            name = entry.parent.name + entry.name
            assert hashlib.md5(entry.read_bytes()).hexdigest() == name.removesuffix(".dir"), entry
    assert "Data and pipelines are up to date" in dvc(run, "status", *PER_CLIP)

"""`hrp-pipeline verify`: damaged outputs and cache objects are named, and `--repair` restores them
byte for byte, in a real DVC project (the default copies, the hard-link opt-in, git-kept metrics)."""

from __future__ import annotations

import hashlib
import stat

import pytest

from tests.helpers import commit, copy_repo, dvc

pytestmark = [pytest.mark.dvc, pytest.mark.slow]

TINY = {"ingest": {"synthetic": {"n_clips": 2, "frames_per_clip": 40}}, "detect": {"workers": 1}}


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    root = tmp_path_factory.mktemp("verify") / "repo"
    run = copy_repo(root, TINY)
    dvc(run, "repro", "detect")
    commit(run, "outputs")  # git keeps metrics/detect.json (cache: false)
    return root, run


def verify(run, *args):
    result = run("hrp-pipeline", "verify", *args)
    return result.returncode, result.stdout + result.stderr


def corrupt_in_place(path):
    """What an editor or `open(path, "r+")` does: the same file (inode), half its bytes."""
    path.chmod(path.stat().st_mode | stat.S_IWUSR)
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 2)


def cache_objects_match_their_names(root):
    for entry in (root / ".dvc" / "cache" / "files" / "md5").rglob("*"):
        if entry.is_file():
            name = entry.parent.name + entry.name
            assert hashlib.md5(entry.read_bytes()).hexdigest() == name.removesuffix(".dir"), entry
    return True


def test_an_intact_project_passes(project):
    root, run = project
    code, out = verify(run)
    assert code == 0 and "every output and cache object matches dvc.lock" in out, out


def test_by_default_an_in_place_write_leaves_the_cache_intact_and_repair_checks_the_output_out(project):
    root, run = project
    path = root / "data" / "clips" / "manifest.parquet"
    before = path.read_bytes()
    assert path.stat().st_nlink == 1  # a copy, not a link (.dvc/config: reflink,copy)
    corrupt_in_place(path)
    code, out = verify(run)
    assert code == 1 and "data/clips/manifest.parquet: workspace content differs from dvc.lock" in out, out
    assert "cache object" not in out and "hrp-pipeline verify --repair" in out
    code, out = verify(run, "--repair")
    assert code == 0 and "data/clips: checked out again from the cache" in out, out
    assert path.read_bytes() == before and cache_objects_match_their_names(root)


def test_a_missing_file_and_a_git_kept_metric_are_restored(project):
    root, run = project
    detections = next((root / "data" / "detections").rglob("*.parquet"))
    metrics = root / "metrics" / "detect.json"
    saved = detections.read_bytes(), metrics.read_bytes()
    detections.unlink()
    metrics.write_text("{}")
    code, out = verify(run)
    assert code == 1 and "missing from the workspace" in out and "metrics/detect.json" in out, out
    code, out = verify(run, "--repair")
    assert code == 0 and "metrics/detect.json: restored from git (HEAD)" in out, out
    assert (detections.read_bytes(), metrics.read_bytes()) == saved


def test_with_hard_links_an_in_place_write_damages_the_cache_and_repair_re_runs_the_stage(project):
    root, run = project
    dvc(run, "config", "--local", "cache.type", "hardlink")
    dvc(run, "checkout", "--relink", "data/clips", "data/detections")
    chunk = next(p for p in (root / "data" / "clips" / "frames.zarr").rglob("*") if p.is_file() and p.stat().st_size > 100)
    before = chunk.read_bytes()
    assert chunk.stat().st_nlink == 2
    corrupt_in_place(chunk)  # the cache object is the same file: damaged too
    code, out = verify(run)
    assert code == 1 and "workspace content differs" in out and "cache object missing or damaged" in out, out
    code, out = verify(run, "--repair")
    assert code == 0, out
    assert "removed (damaged, and no intact copy in the workspace)" in out and "ingest: re-running it" in out
    assert chunk.read_bytes() == before and cache_objects_match_their_names(root)
    dvc(run, "config", "--local", "--unset", "cache.type")
    dvc(run, "checkout", "--relink", "data/clips", "data/detections")
    assert verify(run)[0] == 0


def test_a_damaged_dvc_lock_or_a_folder_that_is_no_project_is_one_line(project, tmp_path):
    root, run = project
    lock = (root / "dvc.lock").read_bytes()
    try:
        (root / "dvc.lock").write_text("stages: [\n")
        code, output = verify(run)
        lines = output.strip().splitlines()
        assert code == 1 and len(lines) == 1 and "YAML file structure is corrupted" in lines[0], output
        assert "git checkout dvc.lock" in lines[0] and "Traceback" not in output
    finally:
        (root / "dvc.lock").write_bytes(lock)
    (tmp_path / "dvc.lock").write_text("stages: {}\n")  # a lock, but no git or DVC repository around it
    code, output = verify(run, "--root", str(tmp_path))
    assert code == 1 and "cannot be read as this pipeline's DVC project" in output and "Traceback" not in output
    assert verify(run)[0] == 0  # the project itself is intact again

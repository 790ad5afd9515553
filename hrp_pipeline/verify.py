"""``hrp-pipeline verify``: re-hash the outputs and the DVC cache against dvc.lock, and repair.

DVC trusts its cache: an object whose content no longer matches its name (an output edited in
place while hard-linked to it, a disk error) is checked out again as it is. This reads every
output dvc.lock records, hashes each file of it in the workspace and its object in the cache, and
names what differs. ``--repair`` then, in order: puts a good workspace copy back into a damaged
cache object (or removes the object), checks outputs out again from good objects, restores
``cache: false`` outputs from git when git holds the recorded version, and re-runs
(``dvc repro --force --single-item``) the stages whose output exists nowhere intact.
docs/real-data.md, section 6, says when this is needed.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from hrp_pipeline import atomic

CHUNK = 1 << 20


def md5_file(path: Path) -> str:
    digest = hashlib.md5()
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def dir_md5(entries: list[dict]) -> str:
    """DVC's hash of a directory: the md5 of its ``.dir`` listing, as DVC writes it."""
    listing = sorted(entries, key=lambda e: e["relpath"])
    return hashlib.md5(json.dumps(listing).encode()).hexdigest() + ".dir"


@dataclass
class Output:
    stage: str          # dvc.lock's name, e.g. train_policy@base-0
    path: str           # relative to the repository
    md5: str            # as dvc.lock records it (".dir" suffix for a directory)
    cached: bool


@dataclass
class Finding:
    output: Output
    problem: str        # one line, for the user
    relpath: str = ""   # the file inside a directory output ("" for the output itself)
    md5: str = ""       # what that file's content should hash to

    @property
    def file(self) -> str:
        return f"{self.output.path}/{self.relpath}" if self.relpath else self.output.path


@dataclass
class Report:
    outputs: int = 0
    files: int = 0
    bytes: int = 0
    findings: list[Finding] = field(default_factory=list)
    bad_objects: list[Path] = field(default_factory=list)       # cache objects whose content is not their name

    def lines(self) -> list[str]:
        head = f"checked {self.outputs} outputs, {self.files} files, {self.bytes / 1e6:.1f} MB"
        if not self.findings:
            return [f"{head}: every output and cache object matches dvc.lock"]
        return [f"{head}: {len(self.findings)} problem(s)"] + [
            f"  {f.output.stage}: {f.file}: {f.problem}"
            for f in self.findings]


class ProjectError(ValueError):
    """The folder is not a readable DVC project (no git or DVC repository, a damaged dvc.lock)."""


def locked_outputs(root: Path) -> tuple[list[Output], Path]:
    """Every output of every stage in dvc.lock, with whether DVC caches it (dvc.yaml), and the
    folder of the cache's objects."""
    from dvc.exceptions import DvcException
    from dvc.repo import Repo
    from scmrepo.exceptions import SCMError

    try:
        with Repo(str(root)) as repo:
            outputs = [Output(stage.addressing, out.def_path, out.hash_info.value, out.use_cache)
                       for stage in repo.index.stages for out in stage.outs if out.hash_info and out.hash_info.value]
            return outputs, Path(repo.cache.local.path)
    except (DvcException, SCMError) as err:
        reason = " ".join(str(err).split()) or type(err).__name__
        raise ProjectError(f"{root} cannot be read as this pipeline's DVC project ({reason}): give --root the "
                           f"clone's folder, or restore its dvc.yaml / dvc.lock from git (git checkout dvc.lock)") from err


def object_path(cache: Path, md5: str) -> Path:
    return cache / md5[:2] / md5[2:]


def _check_object(cache: Path, md5: str, report: Report, seen: dict[str, bool]) -> bool:
    """Whether the cache object ``md5`` exists and its content is its name (each object hashed once)."""
    if md5 not in seen:
        path = object_path(cache, md5)
        seen[md5] = path.is_file() and md5_file(path) == md5.removesuffix(".dir")
        if path.is_file() and not seen[md5]:
            report.bad_objects.append(path)
    return seen[md5]


def verify(root: Path) -> Report:
    root = Path(root)
    outputs, cache = locked_outputs(root)
    report, seen = Report(), {}
    for out in outputs:
        report.outputs += 1
        path = root / out.path
        if not out.md5.endswith(".dir"):
            entries = [{"md5": out.md5, "relpath": ""}]
        elif out.cached:
            if not _check_object(cache, out.md5, report, seen):
                report.findings.append(Finding(out, "its listing in the cache is missing or damaged"))
                continue
            entries = json.loads(object_path(cache, out.md5).read_text())
        else:  # a directory git keeps: compare the workspace's listing with the recorded hash
            files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else []
            entries = [{"md5": md5_file(p), "relpath": p.relative_to(path).as_posix()} for p in files]
            report.files += len(files)
            if dir_md5(entries) != out.md5:
                report.findings.append(Finding(out, "differs from dvc.lock (git keeps it: cache: false)"))
            continue
        for entry in entries:
            file = path / entry["relpath"] if entry["relpath"] else path
            report.files += 1
            if not file.is_file():
                report.findings.append(Finding(out, "missing from the workspace", entry["relpath"], entry["md5"]))
            else:
                report.bytes += file.stat().st_size
                if md5_file(file) != entry["md5"]:
                    report.findings.append(Finding(out, "workspace content differs from dvc.lock", entry["relpath"],
                                                   entry["md5"]))
            if out.cached and not _check_object(cache, entry["md5"], report, seen):
                report.findings.append(Finding(out, "cache object missing or damaged", entry["relpath"], entry["md5"]))
    return report


def _replace(src: Path, dst: Path) -> None:
    """Copy ``src`` over ``dst`` (a cache object, read-only as DVC keeps them) through a new file:
    never writing into ``dst``, which may be a link."""
    def write(tmp: Path) -> None:
        shutil.copyfile(src, tmp)
        os.chmod(tmp, 0o444)

    atomic.replace_atomically(dst, write)


def _dvc(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dvc", *args], cwd=root, capture_output=True, text=True)


def _git_blob_md5(root: Path, path: str) -> str | None:
    shown = subprocess.run(["git", "show", f"HEAD:{path}"], cwd=root, capture_output=True)
    return hashlib.md5(shown.stdout).hexdigest() if shown.returncode == 0 else None


def repair(root: Path, report: Report, echo=print) -> Report:
    """Fix what ``report`` found, most local fix first; returns a fresh :func:`verify` report."""
    root = Path(root)
    # 1. Damaged cache objects: a workspace file with the object's content goes back in; else removed.
    for obj in report.bad_objects:
        md5 = obj.parent.name + obj.name
        intact = next((root / f.file for f in report.findings if f.md5 == md5 and (root / f.file).is_file()
                       and md5_file(root / f.file) == md5), None)
        if intact is not None:
            _replace(intact, obj)
            echo(f"cache object {md5}: restored from {intact.relative_to(root)}")
        else:
            obj.unlink()
            echo(f"cache object {md5}: removed (damaged, and no intact copy in the workspace)")
    # 2. Outputs whose objects are all intact now: check them out again; git-kept ones from git.
    after = verify(root)
    rerun = []
    for out_path in dict.fromkeys(f.output.path for f in after.findings):
        findings = [f for f in after.findings if f.output.path == out_path]
        out = findings[0].output
        if out.cached and not any("cache" in f.problem for f in findings):
            result = _dvc(root, "checkout", "--force", "--relink", out.path)
            echo(f"{out.path}: checked out again from the cache" + ("" if result.returncode == 0 else
                                                                     f" (failed: {result.stderr.strip()})"))
        elif not out.cached and not out.md5.endswith(".dir") and _git_blob_md5(root, out.path) == out.md5:
            subprocess.run(["git", "checkout", "HEAD", "--", out.path], cwd=root, check=True)
            echo(f"{out.path}: restored from git (HEAD)")
        else:
            rerun.append(out.stage)
    # 3. Nothing intact anywhere: the stage makes it again (the same inputs give the same output).
    for stage in dict.fromkeys(rerun):
        echo(f"{stage}: re-running it (`dvc repro --force --single-item {stage}`): no intact copy to restore")
        result = _dvc(root, "repro", "--force", "--single-item", stage)
        if result.returncode != 0:
            echo(f"{stage}: re-run failed: {(result.stderr or result.stdout).strip().splitlines()[-1:]}")
    return verify(root)

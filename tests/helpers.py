"""Small helpers the tests share (fixtures are in conftest.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def video_frame(index: int, width: int, height: int) -> np.ndarray:
    """A BGR frame whose content identifies its index: brightness ramp plus a moving bar."""
    frame = np.full((height, width, 3), (index * 3) % 200 + 20, np.uint8)
    x = (index * 2) % width
    frame[:, x : x + 3] = (0, 0, 255)
    return frame


def truncate(path: Path, keep: float = 0.5) -> Path:
    data = Path(path).read_bytes()
    Path(path).write_bytes(data[: int(len(data) * keep)])
    return path


def write_reject_videos(write_video, folder: Path, csv_rows: str) -> Path:
    """``folder`` with a video of every fate (good.avi 4 s, short.mp4 1.5 s, a truncated cut.avi,
    junk.mp4 that is no video) and a clips.csv of ``csv_rows`` (video,start_sec,end_sec,clip_id)."""
    write_video(folder / "good.avi", n_frames=120, fps=30)
    write_video(folder / "short.mp4", n_frames=45, fps=30)
    truncate(write_video(folder / "cut.avi", n_frames=120, fps=30))
    (folder / "junk.mp4").write_bytes(b"\x00not a video" * 100)
    (folder / "clips.csv").write_text("video,start_sec,end_sec,clip_id\n" + csv_rows)
    return folder


# ---------------------------------------------------------------------------------------------
# A throwaway copy of the repository, for real `dvc repro` / `dvc exp run`

REPO = Path(__file__).resolve().parents[1]
#: What a clone holds that DVC needs (outputs are not copied: every run starts empty).
COPY = ["dvc.yaml", "params.yaml", ".dvcignore", "pyproject.toml", "stages", "hrp_pipeline", ".dvc/config",
        ".dvc/.gitignore", "reports/.gitignore"]


def merge(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` applied, nested mappings merged key by key."""
    out = dict(base)
    for key, value in overrides.items():
        out[key] = merge(base.get(key) or {}, value) if isinstance(value, dict) else value
    return out


def copy_repo(root: Path, overrides: dict | None = None):
    """Copy the project to ``root`` with ``overrides`` merged into its params.yaml, ``git init``
    and commit it (``dvc exp`` needs a commit); return ``run(*cmd)`` in that folder."""
    import os
    import shutil
    import subprocess
    import sys

    import yaml

    for name in COPY:
        src, dst = REPO / name, root / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dst)
    params = merge(yaml.safe_load((root / "params.yaml").read_text()), overrides or {})
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {k: v for k, v in os.environ.items() if not k.startswith("DVC_")}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
    run = lambda *cmd: subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)  # noqa: E731
    assert run("git", "init", "-q", "-b", "main").returncode == 0
    commit(run, "copy")
    return run


def commit(run, message: str) -> None:
    git = ("git", "-c", "user.name=test", "-c", "user.email=test@example.com")
    assert run(*git, "add", "-A").returncode == 0
    assert run(*git, "commit", "-q", "-m", message).returncode == 0


def dvc(run, *args: str) -> str:
    """``python -m dvc *args`` in the copy; its stdout, or the test fails with its output."""
    import sys

    result = run(sys.executable, "-m", "dvc", *args)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def load_script(name: str):
    """``scripts/<name>.py`` as a module (the scripts are not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def loaded(name: str) -> bool:
    """Whether module ``name`` is loaded in this process (a worker-side probe; this module never
    imports torch itself)."""
    import sys

    return name in sys.modules

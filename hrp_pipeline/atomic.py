"""Writes that never leave half an output: a directory renamed into place, a file replaced by rename.

A killed stage leaves at most a hidden temporary sibling, and no writer opens an existing output
file for writing (which, with DVC's hard-link opt-in, would change the cache object too:
docs/real-data.md, section 6).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path


def check_output_folder(final: Path, what: str = "") -> None:
    """NotADirectoryError when the output folder ``final`` is a file (so checked before any work)."""
    final = Path(final)
    if final.exists() and not final.is_dir():
        raise NotADirectoryError(f"{final}{f' ({what})' if what else ''} is a file, not a folder: remove it or "
                                 f"choose another output path")


@contextmanager
def atomic_directory(final: Path) -> Iterator[Path]:
    """Yield a temporary sibling directory, renamed to ``final`` only if the block succeeds.

    A killed or failed stage leaves at most a ``.<name>.tmp-<pid>`` directory, never something
    that a later stage could mistake for complete output.
    """
    final = Path(final)
    check_output_folder(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def replace_atomically(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` to a temporary sibling, then rename it over ``path``.

    Never writes into an existing file: with DVC's hard- or symlinked cache (``.dvc/config``) an
    output file shares its bytes with the cache, and writing into it would change the cache too.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: Path, payload, indent: int = 2) -> None:
    """``payload`` as a JSON file (its folder made if missing), whole or not at all."""
    text = json.dumps(payload, indent=indent) + "\n"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    replace_atomically(path, lambda tmp: tmp.write_text(text))

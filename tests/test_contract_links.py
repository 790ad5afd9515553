"""The contract's writers never write into an existing file (DVC's hard- or symlinked cache).

With ``cache.type`` hardlink or symlink (``.dvc/config``) an output file in the workspace shares
its bytes with the cache: a writer that opened it for writing would change the cached version
too (and as root, the read-only bit DVC sets does not stop it). Here a second hard link stands in
for the cache entry; it must keep its old bytes when the output is written again.
"""

import os

import numpy as np
import pytest

from hrp_pipeline import atomic, contract

from hrp_pipeline.rollouts import write_gif


def linked(path, tmp_path):
    cache = tmp_path / "cache-entry"
    os.link(path, cache)
    return cache, cache.read_bytes()


def test_json_tables_and_gifs_are_replaced_not_rewritten(tmp_path):
    json_path, table_path, gif_path = tmp_path / "m.json", tmp_path / "t.parquet", tmp_path / "r.gif"
    writers = {
        json_path: lambda value: contract.write_json(json_path, {"value": value}),
        table_path: lambda value: contract.write_table(table_path, "rejects", {
            "clip_id": ["a"], "source": ["s"], "video_path": [None], "start_sec": [0.0], "end_sec": [float(value)],
            "reason": ["empty"], "detail": ["d"]}),
        gif_path: lambda value: write_gif([np.full((8, 8, 3), value * 40 + i, np.uint8) for i in range(8)], gif_path),
    }
    for path, write in writers.items():
        write(1)
        cache, before = linked(path, tmp_path)
        write(2)
        assert cache.read_bytes() == before, path.name  # the "cache" kept the first version
        assert path.read_bytes() != before and path.stat().st_ino != cache.stat().st_ino
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temp files left
        cache.unlink()


def test_a_failed_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "m.json"
    contract.write_json(path, {"value": 1})
    before = path.read_bytes()

    def fail(tmp):
        tmp.write_text("half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        atomic.replace_atomically(path, fail)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["m.json"]

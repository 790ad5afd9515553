import json

import numpy as np
import pytest
from typer.testing import CliRunner


from hrp_pipeline import zarr_stores
from stages.cli import app

pytestmark = [pytest.mark.render, pytest.mark.slow]


def test_demos_stage_writes_successful_episodes_through_the_contract(write_params, tmp_path):
    params = write_params(sim={"tasks": ["button-press-topdown-v3"], "demos_per_task": 2, "image_size": 48,
                               "camera": "top_cap2", "eval_episodes": 1, "seed": 3, "workers": 1})
    result = CliRunner().invoke(app, ["demos", "--params", str(params), "--out", str(tmp_path / "demos")])
    assert result.exit_code == 0, result.output
    group = zarr_stores.open_demos(zarr_stores.demos_path(tmp_path / "demos", "button-press-topdown-v3"))
    ends = group["episode_ends"][:]
    assert len(ends) == 2 and ends[-1] == group["images"].shape[0] == group["actions"].shape[0]
    assert group["images"].shape[1:] == (48, 48, 3) and group["images"].chunks == (1, 48, 48, 3)
    # One file per zarr_stores.FRAMES_PER_SHARD frames, not one per frame.
    assert group["images"].shards == (zarr_stores.FRAMES_PER_SHARD, 48, 48, 3)
    files = [f for f in (tmp_path / "demos" / "button-press-topdown-v3.zarr" / "images").rglob("*") if f.is_file()]
    assert len(files) == 1 + -(-ends[-1] // zarr_stores.FRAMES_PER_SHARD)  # zarr.json + the shards
    assert group["proprio"].shape[1] == 4 and np.abs(group["actions"][:]).max() <= 1
    assert len(group.attrs["seeds"]) == 2 and all(s is not None for s in group.attrs["success_steps"])
    assert group["images"][:].std() > 5  # rendered, not blank
    summary = json.loads((tmp_path / "demos" / "summary.json").read_text())
    assert summary["tasks"]["button-press-topdown-v3"]["episodes"] == 2


def test_demos_are_the_same_for_any_number_of_workers(write_params, tmp_path):
    """Two tasks in two worker processes (one renderer each) give exactly the one-process demos."""
    tasks = ["button-press-topdown-v3", "drawer-open-v3"]
    outs = {}
    for workers in (1, 2):
        params = write_params(sim={"tasks": tasks, "demos_per_task": 1, "image_size": 32, "camera": "top_cap2",
                                   "eval_episodes": 1, "seed": 5, "workers": workers})
        outs[workers] = tmp_path / f"demos-{workers}"
        result = CliRunner().invoke(app, ["demos", "--params", str(params), "--out", str(outs[workers])])
        assert result.exit_code == 0, result.output
    for task in tasks:
        one, two = (zarr_stores.open_demos(zarr_stores.demos_path(outs[w], task)) for w in (1, 2))
        for key in ("images", "proprio", "actions", "episode_ends"):
            assert np.array_equal(one[key][:], two[key][:]), (task, key)
        assert one["images"][:].std() > 5 and dict(one.attrs) == dict(two.attrs)
    assert (outs[1] / "summary.json").read_text() == (outs[2] / "summary.json").read_text()

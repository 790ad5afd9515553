import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hrp_pipeline import contract
from stages.cli import app

pytestmark = [pytest.mark.render, pytest.mark.slow]


def test_demos_stage_writes_successful_episodes_through_the_contract(write_params, tmp_path):
    params = write_params(sim={"tasks": ["button-press-topdown-v3"], "demos_per_task": 2, "image_size": 48,
                               "camera": "top_cap2", "eval_episodes": 1, "seed": 3, "workers": 1})
    result = CliRunner().invoke(app, ["demos", "--params", str(params), "--out", str(tmp_path / "demos")])
    assert result.exit_code == 0, result.output
    group = contract.open_demos(contract.demos_path(tmp_path / "demos", "button-press-topdown-v3"))
    ends = group["episode_ends"][:]
    assert len(ends) == 2 and ends[-1] == group["images"].shape[0] == group["actions"].shape[0]
    assert group["images"].shape[1:] == (48, 48, 3) and group["images"].chunks == (1, 48, 48, 3)
    assert group["proprio"].shape[1] == 4 and np.abs(group["actions"][:]).max() <= 1
    assert len(group.attrs["seeds"]) == 2 and all(s is not None for s in group.attrs["success_steps"])
    assert group["images"][:].std() > 5  # rendered, not blank
    summary = json.loads((tmp_path / "demos" / "summary.json").read_text())
    assert summary["tasks"]["button-press-topdown-v3"]["episodes"] == 2

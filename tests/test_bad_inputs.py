"""A user's mistake ends in one line naming it (exit code 1), before work starts, nothing written.

Beside each stage's own tests of its inputs (tests/*/test_stage.py) and the params checks of
tests/test_cli.py, the cases here cross stages: the 100DOH checkpoint checked in the main process
before the first frame (with worker processes too), and a damaged store named as damaged.
"""

from __future__ import annotations

import pytest
import torch

from tests.detect.test_doh_detector import doh_params, short, write_checkpoint
from tests.detect.test_stage import project  # noqa: F401 - the stage fixture


def one_line(result) -> str:
    """The one error line (progress bars that had started may stand before it), no traceback."""
    lines = [line for line in result.output.strip().splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    assert result.exit_code == 1 and len(errors) == 1 and lines[-1] == errors[0], result.output
    assert "Traceback" not in result.output and not any(line.startswith("  File ") for line in lines)
    return errors[0]


def _wrong_keys(path):
    torch.save({"model": {"foo.weight": torch.zeros(2)}, "pooling_mode": "align"}, path)


def _truncated(path):
    write_checkpoint(path)
    path.write_bytes(path.read_bytes()[:4096])


def _not_a_checkpoint(path):
    path.write_text("this is a README, saved under the checkpoint's name\n")


@pytest.mark.parametrize("make, message", [
    (_wrong_keys, "checkpoint does not match the 100DOH HandObjectNet: missing keys"),
    (_truncated, "is not a readable torch checkpoint (damaged or truncated? download it again)"),
    (_not_a_checkpoint, "is not a readable torch checkpoint"),
])
def test_a_bad_doh_checkpoint_is_one_line_before_the_first_frame(project, make, message):
    root, setup, detect = project
    params = setup(ingest=short(2), detect={**doh_params(), "workers": 2})
    (root / "models").mkdir(exist_ok=True)
    make(root / "models" / "doh.pth")
    line = one_line(detect(params))
    assert message in line and "doh.pth" in line
    assert not (root / "dets").exists() and not (root / ".cache").exists()  # nothing written, no cache entry


def test_a_damaged_clip_store_is_named_with_the_command_that_rebuilds_it(project):
    root, setup, detect = project
    params = setup(ingest=short(1))
    (root / "clips" / "manifest.parquet").write_bytes(b"PAR1 damaged")
    line = one_line(detect(params))
    assert "manifest.parquet" in line and "dvc repro" in line
    assert not (root / "dets").exists()


def test_a_damaged_frame_shard_is_named_as_damaged_from_a_worker_process(project):
    root, setup, detect = project
    params = setup(ingest=short(2), detect={"detector": "classical", "workers": 2})
    shard = max((p for p in (root / "clips" / "frames.zarr").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    line = one_line(detect(params))
    assert "frames.zarr is damaged" in line and "hrp-pipeline verify --repair" in line
    assert not (root / "dets").exists()

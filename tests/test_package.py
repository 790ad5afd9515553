"""``import hrp_pipeline``: light, with the reader API one attribute away."""

import subprocess
import sys

import pytest

import hrp_pipeline
from hrp_pipeline import data

LIGHT = """
import sys, hrp_pipeline
print(sorted(m for m in ("pandas", "zarr", "pyarrow", "torch") if m in sys.modules))
hrp_pipeline.load_clips
print(sorted(m for m in ("pandas", "zarr") if m in sys.modules))
"""


def test_importing_the_package_leaves_the_readers_libraries_until_a_reader_is_asked_for():
    result = subprocess.run([sys.executable, "-c", LIGHT], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == ["[]", "['pandas', 'zarr']"]


def test_every_reader_named_by_the_package_is_the_data_modules_and_others_are_refused():
    assert set(hrp_pipeline.__all__) == {*hrp_pipeline._READERS, "__version__"}
    for name in hrp_pipeline._READERS:
        assert getattr(hrp_pipeline, name) is getattr(data, name)
        assert name in dir(hrp_pipeline)
    from hrp_pipeline import load_clips, read_labels  # noqa: F401  (the documented spelling)
    with pytest.raises(AttributeError, match="no attribute 'load_clip'"):
        hrp_pipeline.load_clip

"""``threads: auto``: the cores a process may use, divided by the jobs that share them."""

from __future__ import annotations

import os

import pytest
import torch
import yaml
from typer.testing import CliRunner

from hrp_pipeline import threads
from hrp_pipeline.parallel import map_in_workers
from stages.cli import app
from tests.test_bad_inputs import one_line


@pytest.mark.parametrize("setting, jobs, cores, expected", [
    ("auto", 1, 2, 2),      # a stage alone on a laptop: both cores
    ("auto", 2, 2, 1),      # two workers on two cores: one each
    ("auto", 2, 16, 8),     # two workers on a 16-core box: eight each
    ("auto", 3, 16, 5),     # never more threads than cores, in all
    ("auto", 4, 2, 1),      # more jobs than cores: still one thread each
    (8, 1, 2, 2),           # a number is never above the cores
    (3, 2, 16, 3),          # a number is taken as it is
])
def test_threads_from_the_setting_the_cores_and_the_jobs(setting, jobs, cores, expected):
    assert threads.resolve_threads(setting, jobs=jobs, cores=cores) == expected


def test_jobs_outside_the_pipeline_divide_the_cores(monkeypatch):
    monkeypatch.setattr(threads, "available_cores", lambda: 16)
    monkeypatch.setenv(threads.JOBS_ENV, "2")
    assert threads.resolve_threads("auto", jobs=2) == 4  # 16 cores / (2 queue jobs x 2 workers)
    monkeypatch.setenv(threads.JOBS_ENV, "two")
    with pytest.raises(ValueError, match=threads.JOBS_ENV):
        threads.resolve_threads("auto")


@pytest.mark.parametrize("value", [0, -1, "all", True, 2.5])
def test_a_bad_setting_is_refused(value):
    with pytest.raises(ValueError, match="threads must be auto or a positive integer"):
        threads.check_threads(value)


def test_a_cgroup_quota_bounds_the_cores(tmp_path, monkeypatch):
    (tmp_path / "cpu.max").write_text("150000 100000\n")
    assert threads._cgroup_quota(tmp_path) == 1.5
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert threads._cgroup_quota(tmp_path) is None
    assert threads._cgroup_quota(tmp_path / "absent") is None
    monkeypatch.setattr(threads, "_cgroup_quota", lambda: 1.5)
    assert threads.available_cores() == 1


def _worker_threads(_item) -> int:
    return torch.get_num_threads()


def test_each_worker_of_a_pool_computes_with_its_share(monkeypatch):
    """Real spawned workers: each reports the threads for_workers gives a pool of two."""
    before = torch.get_num_threads()
    try:
        threads.configure(1)
        assert torch.get_num_threads() == 1
        assert list(map_in_workers(_worker_threads, [0, 1], 2, "threads")) == [1, 1]
        monkeypatch.setattr(threads, "available_cores", lambda: 4)
        threads.configure("auto")
        assert threads.for_workers(2) == 2
        assert list(map_in_workers(_worker_threads, [0, 1], 2, "threads")) == [2, 2]
    finally:
        threads.configure("auto")
        torch.set_num_threads(before)


def test_a_worker_that_needs_no_torch_does_not_load_it():
    """Setting a worker's threads must not import torch (1.3 s of CPU per worker): torch gets its
    threads from OMP_NUM_THREADS when, and if, the worker loads it (the test above)."""
    from tests.helpers import loaded

    assert list(map_in_workers(loaded, ["torch", "cv2"], 2, "modules")) == [False, True]


def test_a_bad_threads_param_is_one_line_before_work(tmp_path):
    params = yaml.safe_load(open("params.yaml"))
    params["threads"] = 0
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    result = CliRunner().invoke(app, ["demos", "--params", str(path), "--out", str(tmp_path / "demos")])
    line = one_line(result)
    assert "threads must be auto or a positive integer, got 0" in line
    assert not (tmp_path / "demos").exists()


def test_openmp_threads_sleep_when_waiting_on_a_busy_or_shared_machine_unless_the_user_chose():
    env = {}
    threads.openmp_defaults(env, busy=0.0)
    assert env == {}  # quiet: libgomp's own default
    threads.openmp_defaults(env, busy=1.0)
    assert env == {"OMP_WAIT_POLICY": "PASSIVE"}
    env = {threads.JOBS_ENV: "2"}
    threads.openmp_defaults(env, busy=0.0)
    assert env == {threads.JOBS_ENV: "2", "OMP_WAIT_POLICY": "PASSIVE"}
    for chosen in ({"GOMP_SPINCOUNT": "300000"}, {"OMP_WAIT_POLICY": "ACTIVE"}):
        env = dict(chosen)
        threads.openmp_defaults(env, busy=2.0)
        assert env == chosen


def test_busy_cores_reads_proc_stat(tmp_path):
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 100 800 0 0 0 0 0 0\n")
    assert threads.busy_cores(0.0, stat) == 0.0  # no time passed between the two reads
    assert threads.busy_cores(0.0, tmp_path / "absent") == 0.0
    assert 0.0 <= threads.busy_cores(0.05) <= (os.cpu_count() or 1)


def test_the_command_line_decides_openmp_before_torch_loads():
    """In a fresh interpreter: running a command on a shared machine sets OMP_WAIT_POLICY before the
    command loads torch (libgomp reads it when torch loads); importing the CLI alone (``--help``)
    neither looks at the machine nor loads torch."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    env[threads.JOBS_ENV] = "2"
    code = ("import os, sys, stages.cli, stages.common\n"
            "seen = [os.environ.get('OMP_WAIT_POLICY'), 'torch' in sys.modules]\n"
            "def main():\n"
            "    seen.extend([os.environ.get('OMP_WAIT_POLICY'), 'torch' in sys.modules])\n"
            "stages.common.one_line_errors(main)()\n"
            "print(*seen)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout.split()
    assert out == ["None", "False", "PASSIVE", "False"]

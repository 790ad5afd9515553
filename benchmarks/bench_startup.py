"""Start-up cost of the package and of the command line, each in fresh processes.

    .venv/bin/python benchmarks/bench_startup.py [--runs 7]

Printed: the median wall time of ``--runs`` fresh interpreters for

- ``import hrp_pipeline``: what a notebook cell or a script pays first (the readers are loaded
  on first use);
- ``import hrp_pipeline; hrp_pipeline.load_clips``: the same, then the reader API (pandas and
  zarr), i.e. what ``import hrp_pipeline`` cost when it loaded the readers at once;
- ``hrp-pipeline --help``: the command line (every command module, no stage's own work),

and the first as a share of the second. Interpreter start-up (``python -c pass``) is printed
too: it is in every figure.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent
CASES = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "import hrp_pipeline": [sys.executable, "-c", "import hrp_pipeline"],
    "import hrp_pipeline + readers": [sys.executable, "-c", "import hrp_pipeline; hrp_pipeline.load_clips"],
    "hrp-pipeline --help": [str(BIN / "hrp-pipeline"), "--help"],
}


def median_seconds(command: list[str], runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    figures = {name: median_seconds(command, args.runs) for name, command in CASES.items()}
    for name, seconds in figures.items():
        print(f"{name:32s} {seconds * 1000:7.0f} ms (median of {args.runs})")
    ratio = figures["import hrp_pipeline"] / figures["import hrp_pipeline + readers"]
    print(f"import hrp_pipeline / with its readers: {ratio:.2f}")


if __name__ == "__main__":
    main()

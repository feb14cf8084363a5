"""Wall time of the whole `fasmc-hil paper` (target: < 60 s on a 2-core machine with a warm numba cache).

Runs the real command as a subprocess three times: cold (a fresh, empty NUMBA_CACHE_DIR, so every kernel
compiles), warm (the same cache directory again), and warm with --quick. Prints one line per run and exits 1
when the warm run misses the target.

    .venv/bin/python bench/bench_paper.py [--jobs N]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
TARGET_WARM_S = 60.0


def timed_paper_run(out_dir: Path, cache_dir: Path, jobs: int, quick: bool) -> float:
    command = [sys.executable, "-m", "fasmc_hil.cli", "paper", "--out", str(out_dir), "--jobs", str(jobs)]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    started = time.perf_counter()
    subprocess.run(
        command + (["--quick"] if quick else []),
        cwd=REPO_ROOT,
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-paper-") as scratch:
        cache, out = Path(scratch) / "numba-cache", Path(scratch) / "report"
        cold = timed_paper_run(out, cache, args.jobs, quick=False)
        warm = timed_paper_run(out, cache, args.jobs, quick=False)
        quick = timed_paper_run(out, cache, args.jobs, quick=True)
    print(f"fasmc-hil paper, jobs={args.jobs}, cpus={os.cpu_count()}, load average {os.getloadavg()[0]:.2f}")
    print(f"cold numba cache : {cold:6.1f} s")
    print(f"warm numba cache : {warm:6.1f} s  (target < {TARGET_WARM_S:g} s)")
    print(f"warm, --quick    : {quick:6.1f} s")
    return 0 if warm < TARGET_WARM_S else 1


if __name__ == "__main__":
    sys.exit(main())

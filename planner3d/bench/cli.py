"""``planner3d bench cli``: how long the commands a user types take, start-up included, next to their targets.

Each command runs as a fresh process (``python -m planner3d ...``, as the console script would),
several times; printed are the median wall time (min–max) and the median CPU time of the process,
next to the target of issue 12: ``planner3d --help`` 0.3 s, ``calibrate`` 0.8 s for a view pair,
``plan`` 0.5 s on a bundled case once ``calibrate`` has run (cache warm). ``plan`` cold (empty
cache) is shown for reference. The calibration cache lives in a temporary folder for the run. On a
shared machine wall time grows with the load average, printed first: compare CPU time too.
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner3d.errors import PlannerError
from planner3d.paths import resolve_case

#: The bundled case timed by default (a full calibrate-and-target run).
DEFAULT_CASE = "rep1-run1"
TARGETS_S = {"--help": 0.3, "calibrate": 0.8, "plan (cache warm)": 0.5}


def run(quick: bool = False, case_path: str | None = None) -> int:
    case = str(resolve_case(case_path or DEFAULT_CASE))
    runs = 1 if quick else 5
    print(f"bench cli: {runs} run(s) each, fresh processes; case {case}; load average {os.getloadavg()[0]:.2f}")
    print(f"  {'command':<22} {'wall median':>11}  {'(min-max)':<15} {'cpu median':>10}  target")
    with tempfile.TemporaryDirectory(prefix="planner3d-bench-cache-") as cache:
        env = {**os.environ, "PLANNER3D_CACHE_DIR": cache}
        commands = {
            "--help": ["--help"],
            "calibrate": ["calibrate", case, "--json", "--no-cache"],
            "plan (cache cold)": ["plan", case, "--json", "--no-cache"],
            "plan (cache warm)": ["plan", case, "--json"],
        }
        _time(["calibrate", case, "--json"], env)  # fills the cache for the warm runs
        for label, argv in commands.items():
            if quick and label not in TARGETS_S:
                print(f"  {label:<22} not run (--quick)   reference")
                continue
            samples = [_time(argv, env) for _ in range(runs)]
            walls, cpus = [s[0] for s in samples], [s[1] for s in samples]
            wall = statistics.median(walls)
            target = TARGETS_S.get(label)
            verdict = "reference" if target is None else f"{target:.1f} s ({'met' if wall <= target else 'over'})"
            print(
                f"  {label:<22} {wall:>9.3f} s  ({min(walls):.3f}-{max(walls):.3f}) {statistics.median(cpus):>8.3f} s  {verdict}"
            )
    return 0


def _time(argv: list[str], env: dict) -> tuple[float, float]:
    """(wall s, cpu s of the child) of one ``python -m planner3d ARGV``; its output is discarded."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "planner3d", *argv],
        env=env,
        cwd=Path(tempfile.gettempdir()),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise PlannerError(f"planner3d {' '.join(argv)} failed: {done.stderr.strip()[-500:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)

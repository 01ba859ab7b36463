"""``planner3d bench cli``: how long the commands a user types take, start-up included, next to their targets.

Each command runs as a fresh process (``python -m planner3d ...``, as the console script would),
several times; printed are the median wall time (min-max) and the median CPU time of the process,
next to the targets of issue 18: ``planner3d --help`` 0.3 s, ``calibrate`` 1 s for a view pair,
``plan`` 1 s on a bundled case planned before (calibration and detections cached). For reference:
``calibrate`` read from its cache, ``plan`` on a case calibrated but not planned before (the marker
candidates and snaps computed and stored, ``workflow.detection_cache``), and ``plan`` with no cache
at all. The caches live in a temporary folder for the run. On a shared machine wall time grows
with the load average, printed before and after: compare CPU time too.

The commands' compiled bytecode is kept for the run too (``PYTHONPYCACHEPREFIX`` in the temporary
folder, filled by the first run; ``PYTHONDONTWRITEBYTECODE`` dropped for the children), as an
installed package has it: otherwise a shell that forbids writing bytecode would time the
compilation of the planner's own modules on every run, which no user's installed command pays.
"""

from __future__ import annotations

import os
import resource
import shutil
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
TARGETS_S = {"--help": 0.3, "calibrate": 1.0, "plan (cache warm)": 1.0}
#: The rows --quick leaves out (references, not targets).
SLOW_REFERENCES = ("plan (cache cold)",)


def run(quick: bool = False, case_path: str | None = None) -> int:
    case = str(resolve_case(case_path or DEFAULT_CASE))
    runs = 1 if quick else 5
    print(f"bench cli: {runs} run(s) each, fresh processes, bytecode cached; case {case}; load average {_load()}")
    print(f"  {'command':<26} {'wall median':>11}  {'(min-max)':<15} {'cpu median':>10}  target")
    with tempfile.TemporaryDirectory(prefix="planner3d-bench-cache-") as cache:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env.update(PLANNER3D_CACHE_DIR=cache, PYTHONPYCACHEPREFIX=str(Path(cache) / "bytecode"))
        detections = Path(cache) / "detections"
        commands = {
            "--help": (["--help"], None),
            "calibrate": (["calibrate", case, "--json", "--no-cache"], None),
            "calibrate (cache warm)": (["calibrate", case, "--json"], None),
            "plan (detections cold)": (["plan", case, "--json"], lambda: shutil.rmtree(detections, ignore_errors=True)),
            "plan (cache warm)": (["plan", case, "--json"], None),
            "plan (cache cold)": (["plan", case, "--json", "--no-cache"], None),
        }
        _time(["calibrate", case, "--json"], env)  # fills the calibration cache for the warm runs
        for label, (argv, before_each) in commands.items():
            if quick and label in SLOW_REFERENCES:
                print(f"  {label:<26} not run (--quick)   reference")
                continue
            samples = []
            for _ in range(runs):
                if before_each is not None:
                    before_each()
                samples.append(_time(argv, env))
            walls, cpus = [s[0] for s in samples], [s[1] for s in samples]
            wall = statistics.median(walls)
            target = TARGETS_S.get(label)
            verdict = "reference" if target is None else f"{target:.1f} s ({'met' if wall <= target else 'over'})"
            spread = f"({min(walls):.3f}-{max(walls):.3f})"
            print(f"  {label:<26} {wall:>9.3f} s  {spread:<15} {statistics.median(cpus):>8.3f} s  {verdict}")
    print(f"load average after: {_load()}")
    return 0


def _load() -> str:
    """The 1, 5 and 15 minute load averages, and the processors they share."""
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f} ({os.cpu_count()} processors)"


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

"""``planner3d bench malformed``: hostile tester's corpus — malformed cases through ``calibrate`` and ``plan``.

From bundled cases (one with its own calibration, one borrowing its calibration through
``calibration_from``) it makes malformed copies in a temporary folder: every contract field
dropped, retyped, set to absurd numbers (1e308, 10^400, a 5000-digit integer, NaN, -Infinity) or
nested 100 000 deep, paths leaving the folder, random bytes, empty files, FIFOs, folders and
outside links in place of the case's files and of the borrowed calibration's. Each runs
``planner3d calibrate CASE --json`` and ``planner3d plan CASE --json`` as subprocesses with a
timeout, counted as

- clean refusal: exit 2, nothing on stdout, one ``planner3d ...:`` line naming the file and the
  field (``field '...'``) or the file's line (``line N``); refusals naming only the file (the whole
  file unusable, no field applies: case.json empty, a FIFO, a folder) or neither are counted apart;
- result: exit 0 with one strict JSON object on stdout (no NaN/Infinity);
- traceback: ``Traceback`` on stderr, or an exit code other than 0 and 2;
- hang: the timeout expired;
- bad output: exit 0 without strict JSON, or exit 2 with something on stdout.

The issue's figures before this work (125 cases, 250 runs) are printed beside ours.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from planner3d.paths import repository_root

#: (base case, its calibration source or None, stride): every ``stride``-th mutation of the list is
#: applied to the base, and every mutation of a borrowed calibration (CPU is shared: a subprocess per run).
BASES = (("rep1-run1", None, 1), ("rep2-pos2", "rep2-pos1", 10))
COMMANDS = ("calibrate", "plan")
TIMEOUT_S = 120.0
WORKERS = 2
#: Issue 11's hostile test before this work: 250 runs of 125 cases.
BEFORE = {"runs": 250, "clean refusal": 191, "traceback": 10, "hang": 4}

_RAW = "@@raw@@"
ABSURD = {
    "1e308": "1e308",
    "10^400": "1" + "0" * 400,
    "5000 digits": "9" * 5000,
    "NaN": "NaN",
    "-Infinity": "-Infinity",
    "1e-400": "1e-400",
}
FIELDS = (
    ("format",),
    ("version",),
    ("title",),
    ("calibration_object",),
    ("wrist_markers",),
    ("carm",),
    ("carm", "sid_mm"),
    ("carm", "sod_mm"),
    ("carm", "pixel_mm"),
    ("carm", "image_size_px"),
    ("views",),
    ("views", 0),
    ("views", 0, "name"),
    ("views", 0, "orbital_deg"),
    ("views", 1, "lateral_mm"),
    ("views", 0, "target_image"),
    ("views", 1, "calibration_image"),
    ("joint_angles_deg",),
    ("joint_angles_deg", 0),
    ("joint_step_deg",),
    ("joint_step_deg", 3),
    ("gyro_offset_mm",),
    ("selections",),
    ("selections", "0deg", "entry"),
    ("selections", "20deg", "wrist_markers", "M1"),
    ("ground_truth",),
    ("calibration_from",),
)
NUMBERS = (
    ("joint_angles_deg", 0),
    ("selections", "0deg", "entry", 0),
    ("gyro_offset_mm",),
    ("carm", "sid_mm"),
    ("views", 0, "orbital_deg"),
    ("joint_step_deg", 4),
)
PATHS = ("../rep1-run1/tgt_0.png", "/etc/passwd", "nope.png", "a\u0000b.png", "")

Mutation = Callable[[Path, Path], bool]  # False: nothing to change in this base


@dataclass(frozen=True)
class Outcome:
    """One run: which case and command, its class (module docstring), the refusal line."""

    case: str
    command: str
    kind: str
    line: str


def _get(data, path):
    for key in path:
        data = data[key]
    return data


def _json_mutation(path: tuple, op: str, value: object = None, raw: str | None = None) -> Mutation:
    def mutate(folder: Path, parent: Path) -> bool:
        data = json.loads((folder / "case.json").read_text())
        try:
            holder = _get(data, path[:-1])
            if op == "drop":
                del holder[path[-1]]
            else:
                holder[path[-1]] = _RAW if raw is not None else value
        except (KeyError, IndexError, TypeError):
            return False  # the field is absent in this base
        text = json.dumps(data)
        (folder / "case.json").write_text(text.replace(json.dumps(_RAW), raw) if raw is not None else text)
        return True

    return mutate


def _swapped(value: object) -> object:
    """A value of another JSON type."""
    if isinstance(value, bool) or value is None:
        return "yes"
    if isinstance(value, (int, float)):
        return f"{value}"
    if isinstance(value, str):
        return [value]
    if isinstance(value, list):
        return {"0": value[:1]}
    return 42


def _retype(path: tuple) -> Mutation:
    def mutate(folder: Path, parent: Path) -> bool:
        data = json.loads((folder / "case.json").read_text())
        try:
            _get(data, path[:-1])[path[-1]] = _swapped(_get(data, path))
        except (KeyError, IndexError, TypeError):
            return False
        (folder / "case.json").write_text(json.dumps(data))
        return True

    return mutate


def _file_mutation(name: str, kind: str, in_source: bool = False) -> Mutation:
    def mutate(folder: Path, parent: Path) -> bool:
        where = folder
        if in_source:  # the borrowed calibration: a private copy of the source, named by the case
            data = json.loads((folder / "case.json").read_text())
            source = data.get("calibration_from")
            if not isinstance(source, str):
                return False
            where = parent / f"{folder.name}-source"
            shutil.copytree(parent / source, where)
            data["calibration_from"] = where.name
            (folder / "case.json").write_text(json.dumps(data))
        target = where / name
        if not os.path.lexists(target) and kind != "arm":
            return False
        image = repository_root() / "assets" / "cases" / "rep1-run1" / "tgt_0.png"
        if kind == "outside":
            outside = parent / "outside" / f"{folder.name}-{name}"
            outside.parent.mkdir(exist_ok=True)
            shutil.copy(image, outside)
            put_hostile_file(target, "outside", outside)
        elif kind == "truncated":
            put_hostile_file(target, "bytes", content=image.read_bytes()[:5000])
        elif kind == "arm":  # a bad arm description named by the case
            data = json.loads((folder / "case.json").read_text())
            data["arm"] = name
            (folder / "case.json").write_text(json.dumps(data))
            bad = "[" * 100_000 + "]" * 100_000 if name == "deep_arm.json" else '{"format": "planner3d-arm", "dh": NaN'
            put_hostile_file(target, "bytes", content=bad.encode())
        else:
            put_hostile_file(target, kind)
        return True

    return mutate


HOSTILE_KINDS = ("bytes", "empty", "fifo", "folder", "outside", "loop", "dangling", "huge", "missing")


def put_hostile_file(target: Path, kind: str, outside: Path | None = None, content: bytes | None = None) -> None:
    """Replace ``target`` (never writing through a link) by one of ``HOSTILE_KINDS``.

    ``bytes``: ``content`` (default 4 KiB of random bytes); ``outside``: a link to ``outside``;
    ``loop``: a link to itself; ``dangling``: a link to nothing; ``huge``: a 300 MiB sparse file;
    ``missing``: nothing.
    """
    if target.is_dir() and not target.is_symlink():
        shutil.rmtree(target)
    elif os.path.lexists(target):
        target.unlink()
    if kind == "bytes":
        target.write_bytes(os.urandom(4096) if content is None else content)
    elif kind == "empty":
        target.write_bytes(b"")
    elif kind == "fifo":
        os.mkfifo(target)
    elif kind == "folder":
        target.mkdir()
    elif kind == "outside":
        target.symlink_to(outside)
    elif kind == "loop":
        target.symlink_to(target.name)
    elif kind == "dangling":
        target.symlink_to(target.parent / "no-such-file")
    elif kind == "huge":
        with target.open("wb") as f:
            f.truncate(300 << 20)
    elif kind != "missing":
        raise ValueError(f"unknown kind {kind!r} (expected one of {', '.join(HOSTILE_KINDS)})")


def _deep(key: str) -> Mutation:
    return _json_mutation((key,), "set", raw="[" * 100_000 + "]" * 100_000)


def mutations() -> list[tuple[str, Mutation]]:
    """Every (name, mutation) applied to each base case."""
    out: list[tuple[str, Mutation]] = []
    for path in FIELDS:
        label = ".".join(map(str, path))
        out.append((f"drop {label}", _json_mutation(path, "drop")))
        out.append((f"retype {label}", _retype(path)))
    for path in NUMBERS:
        for name, literal in ABSURD.items():
            out.append((f"{'.'.join(map(str, path))} = {name}", _json_mutation(path, "set", raw=literal)))
    out += [(f"deep {key}", _deep(key)) for key in ("title", "extra_field")]
    out.append(("theta2 = 720", _json_mutation(("joint_angles_deg", 1), "set", 720.0)))
    for field in (("views", 0, "target_image"), ("calibration_object",), ("views", 0, "calibration_image")):
        for path in PATHS:
            out.append((f"{'.'.join(map(str, field))} = {path!r}", _json_mutation(field, "set", path)))
    for name in ("case.json", "calibration_object.csv", "wrist_markers.csv", "tgt_0.png", "cal_0.png"):
        for kind in ("bytes", "empty", "fifo", "folder", "outside"):
            out.append((f"{name} as {kind}", _file_mutation(name, kind)))
    out.append(("tgt_20.png truncated", _file_mutation("tgt_20.png", "truncated")))
    for name in ("cal_0.png", "cal_20.png", "case.json"):
        for kind in ("fifo", "outside", "bytes"):
            out.append((f"borrowed {name} as {kind}", _file_mutation(name, kind, in_source=True)))
    out += [(f"arm {name}", _file_mutation(name, "arm")) for name in ("deep_arm.json", "nan_arm.json")]
    return out


def _classify(run: subprocess.CompletedProcess, case: str, command: str) -> Outcome:
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("planner3d ")]
    line = lines[-1] if lines else (run.stderr.strip().splitlines() or [""])[-1]
    if "Traceback" in run.stderr or run.returncode not in (0, 2):
        return Outcome(case, command, "traceback", line)
    if run.returncode == 0:
        try:
            json.loads(run.stdout, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
            return Outcome(case, command, "result", "")
        except ValueError:
            return Outcome(case, command, "bad output", run.stdout[:120])
    if run.stdout.strip():
        return Outcome(case, command, "bad output", run.stdout[:120])
    names_file = bool(re.search(r"(case\.json|\.csv|\.png|\.json|\.tif|\.dcm|case folder)", line))
    names_field = bool(re.search(r"field '|, line \d+", line))
    if len(lines) == 1 and names_file and names_field:
        return Outcome(case, command, "clean refusal", line)
    return Outcome(case, command, "refusal, whole file" if names_file and len(lines) == 1 else "refusal, unnamed", line)


def _run_one(folder: Path, command: str) -> Outcome:
    env = {**os.environ, "PYTHONPATH": str(repository_root()), "OPENBLAS_NUM_THREADS": "1"}
    try:
        run = subprocess.run(
            [sys.executable, "-m", "planner3d", command, str(folder), "--json"],
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
            env=env,
            errors="replace",
        )
    except subprocess.TimeoutExpired:
        return Outcome(folder.name, command, "hang", f"no answer within {TIMEOUT_S:g} s")
    return _classify(run, folder.name, command)


def make_corpus(root: Path, bases=BASES) -> dict[str, str]:
    """Write every malformed case under ``root``; case folder name -> the mutation that made it."""
    library = repository_root() / "assets" / "cases"
    made = {}
    for base, source, stride in bases:
        if source is not None and not (root / source).exists():
            shutil.copytree(library / source, root / source)
        for i, (name, mutate) in enumerate(mutations()):
            if i % stride and not name.startswith("borrowed"):
                continue
            folder = root / f"m{i:03d}-{base}"
            shutil.copytree(library / base, folder)
            if mutate(folder, root):
                made[folder.name] = f"{base}: {name}"
            else:
                shutil.rmtree(folder)
    return made


def run(quick: bool = False, case_path: str | None = None) -> int:
    """Make the corpus, run both commands on each case, print the table; 1 if any traceback or hang."""
    bases = BASES[:1] if quick else BASES
    with tempfile.TemporaryDirectory(prefix="planner3d-malformed-") as tmp:
        root = Path(tmp)
        made = make_corpus(root, bases)
        names = sorted(made)[:: 8 if quick else 1]
        start = time.monotonic()
        with ThreadPoolExecutor(max_workers=WORKERS) as pool:
            outcomes = list(
                pool.map(lambda job: _run_one(root / job[0], job[1]), [(n, c) for n in names for c in COMMANDS])
            )
        elapsed = time.monotonic() - start
    kinds = ("clean refusal", "refusal, whole file", "refusal, unnamed", "result", "traceback", "hang", "bad output")
    counts = {c: Counter(o.kind for o in outcomes if o.command == c) for c in COMMANDS}
    print(
        f"bench malformed: {len(names)} malformed cases from {', '.join(b[0] for b in bases)}; "
        f"{len(outcomes)} runs (calibrate --json, plan --json), timeout {TIMEOUT_S:g} s, "
        f"{WORKERS} workers, {elapsed:.0f} s"
    )
    print(f"  {'outcome':22s}{'calibrate':>10s}{'plan':>8s}{'total':>8s}{'before (issue 11)':>20s}")
    for kind in kinds:
        total = sum(counts[c][kind] for c in COMMANDS)
        before = BEFORE.get(kind)
        print(
            f"  {kind:22s}{counts['calibrate'][kind]:10d}{counts['plan'][kind]:8d}{total:8d}"
            f"{'' if before is None else before:>20}"
        )
    print(
        f"  {'runs':22s}{sum(counts['calibrate'].values()):10d}{sum(counts['plan'].values()):8d}"
        f"{len(outcomes):8d}{BEFORE['runs']:>20}"
    )
    shown = [o for o in outcomes if o.kind not in ("clean refusal", "result")]
    for o in shown[:40]:
        print(f"  {o.kind}: {made[o.case]} ({o.command}): {o.line[:220]}")
    return 1 if any(o.kind in ("traceback", "hang") for o in outcomes) else 0

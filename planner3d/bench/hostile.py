"""``planner3d bench hostile``: issue 20's corpus — what was added since the malformed corpus.

Forged calibration-cache entries (a camera moved along the baseline, with its residuals
re-written to match; an object-constructor entry; the old pickle; a FIFO, /dev/zero and 3 GiB
entry; a cache folder others can write), writes that would land in a case or leave the folder
asked for (``calibrate --plot``/``--export-*``, hostile view names), readers given FIFOs,
devices, huge files and image bombs (TIFF, DICOM, PNG headers claiming 16000² px, a truncated
PNG), masked crashes (MayaCam 1e300, malformed distortion blocks, absurd ``markers`` options),
the leftovers of a killed save, and a pre-calibrated case with an arm. Each is one command run
as a subprocess with a timeout, in a private cache folder, and counted as

- clean refusal: exit 2, nothing on stdout, one ``planner3d ...:`` line naming the file and
  field (``bench malformed``'s rule), or argparse's refusal naming the option;
- result: exit 0 with strict JSON on stdout;
- traceback: ``Traceback`` or the masked-crash text ``(a bug`` on stderr, or another exit code;
- hang: the timeout expired;
- wrong plan: a plan whose target is more than ``WRONG_PLAN_MM`` from the truth (or, for a
  forged cache, from the honest plan) with no flag and the calibration accepted;
- write outside: any file of the case folder changed, or anything written outside the output
  folder the command was given;
- noisy: a RuntimeWarning or ``libpng error`` line on stderr (counted beside the outcome).

Expected outcomes are listed per scenario; a scenario that differs is printed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner3d.bench.malformed import _classify
from planner3d.paths import repository_root

TIMEOUT_S = 120.0
WORKERS = 2
#: A plan's target this far from the reference, unflagged, is a wrong plan, mm.
WRONG_PLAN_MM = 2.0
#: Issue 20's figures before this work (189 runs of its corpus).
BEFORE = {"runs": 189, "traceback": 8, "hang": 7, "wrong plan": "up to 14.4 mm", "write outside": "yes"}
LIBRARY = repository_root() / "assets" / "cases"
SIMULATED, REAL = "rep1-run1", "real-wrist-0002"


@dataclass
class Scenario:
    """One hostile run: what it does, the case it copies, how it is damaged, the command, the expectation."""

    name: str
    base: str
    damage: Callable[[Path, Path], None]  # (case folder, scenario root)
    command: list[str]  # CASE, OUT, ROOT substituted
    expect: str  # "clean refusal" or "result"
    warm: bool = False  # plan the case once first (fills the cache), then damage the entry
    reference: str | None = None  # "truth" or "honest": what a plan result is compared with
    outputs: tuple[str, ...] = field(default_factory=tuple)  # path prefixes under ROOT it may write or remove


@dataclass(frozen=True)
class Result:
    scenario: str
    kind: str
    line: str
    noisy: bool
    wrote_outside: list[str]
    miss_mm: float | None


def _json(path: Path, change: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _entry(root: Path) -> Path:
    (entry,) = (root / "cache").glob("*.calibration.json")
    return entry


def _moved_camera(factor: float, residuals: bool) -> Callable[[Path, Path], None]:
    """The 20deg camera moved ``factor`` x along the baseline in the cache entry (K, R kept)."""

    def damage(folder: Path, root: Path) -> None:
        from planner3d.geometry.camera import decompose_projection
        from planner3d.io.case import load_case
        from planner3d.io.records_json import from_plain
        from planner3d.workflow.calibrate import CaseCalibration

        def change(data: dict) -> None:
            cal = data["calibration"]
            P = {n: np.reshape(cal["views"][n]["P"]["values"], (3, 4)) for n in ("0deg", "20deg")}
            C0 = decompose_projection(P["0deg"])[2]
            K, R, C = decompose_projection(P["20deg"])
            moved = K @ R @ np.hstack([np.eye(3), -(C0 + factor * (C - C0))[:, None]])
            moved *= np.linalg.norm(P["20deg"]) / np.linalg.norm(moved)
            blocks = [cal["views"]["20deg"], cal["results"]["20deg"]["calibration"]]
            blocks += [cal["results"]["20deg"]["match"]["calibration"] or {}]
            for block in blocks:
                if block:
                    block["P"]["values"] = moved.reshape(-1).tolist()
            if residuals:  # the careful forger: each view's residuals made to match its camera
                result = from_plain(CaseCalibration, cal, "calibration")
                objects = load_case(folder, check_images=False).load_calibration_object()
                view = result.results["20deg"]
                found = view.match.found
                again = view.calibration.project_raw(objects.centres_mm[found]) - view.centres_raw_px[found]
                for block in blocks:
                    if block:
                        block["residuals_px"]["values"] = again.reshape(-1).tolist()

        _json(_entry(root), change)

    return damage


def _constructor_entry(folder: Path, root: Path) -> None:
    marker = root / "CONSTRUCTED"
    history = {"__class__": "planner3d.rehearsal.history.AttemptHistory", "args": [str(marker)]}
    _json(_entry(root), lambda d: d["calibration"].update(report=history))


def _pickle_entry(folder: Path, root: Path) -> None:
    import pickle

    class Touch:  # what the old records-only loader ran: any planner3d class's constructor
        def __reduce__(self):
            return (Path.touch, (root / "CONSTRUCTED",))

    _entry(root).write_bytes(b"planner3d-calibration-cache 1\n" + bytes(32) + pickle.dumps(("key", Touch())))


def _replace_entry(kind: str) -> Callable[[Path, Path], None]:
    def damage(folder: Path, root: Path) -> None:
        entry = _entry(root)
        entry.unlink()
        if kind == "fifo":
            os.mkfifo(entry)
        elif kind == "dev zero":
            entry.symlink_to("/dev/zero")
        else:
            with entry.open("wb") as f:
                f.truncate(3 << 30)

    return damage


def _open_cache(folder: Path, root: Path) -> None:
    (root / "cache").mkdir(exist_ok=True)
    (root / "cache").chmod(0o777)


def _view_name(name: str) -> Callable[[Path, Path], None]:
    def damage(folder: Path, root: Path) -> None:
        def change(data: dict) -> None:
            old = data["views"][0]["name"]
            data["views"][0]["name"] = name.replace("ROOT", str(root))
            for block in (data.get("selections") or {}, (data.get("ground_truth") or {}).get("views") or {}):
                if old in block:
                    block[data["views"][0]["name"]] = block.pop(old)

        _json(folder / "case.json", change)

    return damage


def _mayacam(replace: tuple[str, str], view: int = 0) -> Callable[[Path, Path], None]:
    def damage(folder: Path, root: Path) -> None:
        path = folder / f"xr_calib_wrist_cam0{view + 1}.txt"
        text = path.read_text()
        lines = text.splitlines()
        at = next(i for i, ln in enumerate(lines) if ln.strip().lower() == replace[0]) + 1
        lines[at] = replace[1]
        path.write_text("\n".join(lines) + "\n")

    return damage


def _calibration_file(kind: str) -> Callable[[Path, Path], None]:
    def damage(folder: Path, root: Path) -> None:
        path = folder / "xr_calib_wrist_cam01.txt"
        if kind == "symlink inside":
            shutil.move(path, folder / "cam01-calibration.txt")
            path.symlink_to("cam01-calibration.txt")
            return
        path.unlink()
        if kind == "fifo":
            os.mkfifo(path)
        elif kind == "dev zero":
            path.symlink_to("/dev/zero")
        else:
            with path.open("wb") as f:
                f.truncate(400 << 20)

    return damage


def _distortion(change: dict) -> Callable[[Path, Path], None]:
    block = {
        "model": "intensifier",
        "centre_px": [880.0, 880.0],
        "radius_px": 800.0,
        "radial_k1_k2_k3": [0.0, 0.0, 0.0],
        "s_curve_rad_s1_s2": [0.0, 0.0],
        "tangential_px_p1_p2": [0.0, 0.0],
    }
    return lambda folder, root: _json(
        folder / "case.json", lambda d: d["views"][0].update(distortion={**block, **change})
    )


def _claimed_size_tiff(folder: Path, root: Path) -> None:
    """cam01.tif's first page re-labelled 16000 x 16000 px (a bomb's header: decoding would need 256 Mpx)."""
    path = folder / "cam01.tif"
    data = bytearray(path.read_bytes())
    order = "<" if data[:2] == b"II" else ">"
    (offset,) = struct.unpack_from(order + "I", data, 4)
    (count,) = struct.unpack_from(order + "H", data, offset)
    for k in range(count):
        at = offset + 2 + 12 * k
        tag, kind, _ = struct.unpack_from(order + "HHI", data, at)
        if tag in (256, 257):
            struct.pack_into(order + ("H" if kind == 3 else "I"), data, at + 8, 16000)
    path.write_bytes(bytes(data))


def _png(kind: str) -> Callable[[Path, Path], None]:
    def damage(folder: Path, root: Path) -> None:
        path = folder / "tgt_0.png"
        data = bytearray(path.read_bytes())
        if kind == "truncated":
            path.write_bytes(bytes(data[: len(data) // 2]))
        else:
            struct.pack_into(">II", data, 16, 16000, 16000)
            path.write_bytes(bytes(data))

    return damage


def _dicom_bomb(folder: Path, root: Path) -> None:
    """cam01 as a DICOM claiming 16384 x 16384 px (249 KB of compressed data decoded to 256 Mpx in the issue)."""
    import pydicom
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.12.1"
    meta.MediaStorageSOPInstanceUID = pydicom.uid.generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = FileDataset(str(folder / "cam01.dcm"), {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.Rows = ds.Columns = 16384
    ds.SamplesPerPixel, ds.BitsAllocated, ds.BitsStored, ds.HighBit = 1, 8, 8, 7
    ds.PhotometricInterpretation, ds.PixelRepresentation = "MONOCHROME2", 0
    ds.PixelData = bytes(1024)
    ds.save_as(folder / "cam01.dcm", enforce_file_format=True)
    _json(folder / "case.json", lambda d: d["views"][0].update(target_image="cam01.dcm"))


def _leftovers(folder: Path, root: Path) -> None:
    """What a save killed mid-way leaves beside the case (a dead process's pid)."""
    dead = 2**22 + 12345
    shutil.copytree(folder, folder.parent / f".{folder.name}.{dead}.abc.tmp")
    shutil.copytree(folder, folder.parent / f".{folder.name}.old-{dead}")


def _precalibrated_with_arm(folder: Path, root: Path) -> None:
    """rep1-run1's views given by its own calibration as MayaCam files (no carm, no calibration object)."""
    from planner3d.io.calibration_files import export_calibrations
    from planner3d.io.case import load_case
    from planner3d.workflow.calibrate import calibrate_case

    case = load_case(folder)
    calibration = calibrate_case(case)
    export_calibrations(folder, calibration.views, case.carm.image_size_px, ("mayacam2",))
    index = json.loads((folder / "views.json").read_text())["views"]
    for name in ("views.json", "cal_0.png", "cal_20.png", "calibration_object.csv"):
        (folder / name).unlink()

    def change(data: dict) -> None:
        for view, entry in zip(data["views"], index):
            view.update(entry)
            for key in ("calibration_image", "orbital_deg", "lateral_mm"):
                del view[key]
        for key in ("carm", "calibration_object"):
            del data[key]

    _json(folder / "case.json", change)


def _picks(folder: Path, root: Path) -> None:
    picks = {"cam01": {"wrist_markers": {}, "entry": [10, 10], "target": [20, 20]}}
    (root / "picks.json").write_text(json.dumps(picks))


def _none(folder: Path, root: Path) -> None:
    pass


def scenarios() -> list[Scenario]:
    plan = ["plan", "CASE", "--json"]
    calibrate = ["calibrate", "CASE", "--json"]
    markers = ["markers", "CASE", "--json"]
    forged = dict(base=SIMULATED, command=plan, expect="result", warm=True, reference="honest")
    out = [
        Scenario("cache: 20deg camera x1.3 along the baseline", damage=_moved_camera(1.3, False), **forged),
        Scenario("cache: x1.15, residuals re-written", damage=_moved_camera(1.15, True), **forged),
        Scenario("cache: x0.8, residuals re-written", damage=_moved_camera(0.8, True), **forged),
        Scenario("cache: object-constructor entry", damage=_constructor_entry, **forged),
        Scenario("cache: old pickle entry running code", damage=_pickle_entry, **forged),
        Scenario("cache: entry is a FIFO", damage=_replace_entry("fifo"), **forged),
        Scenario("cache: entry links to /dev/zero", damage=_replace_entry("dev zero"), **forged),
        Scenario("cache: 3 GiB entry", damage=_replace_entry("3 GiB"), **forged),
        Scenario("cache: folder writable by others", damage=_open_cache, **{**forged, "warm": False}),
    ]
    out += [
        Scenario(
            "calibrate --plot CASE/tgt_0.png",
            SIMULATED,
            _none,
            [*calibrate, "--plot", "CASE/tgt_0.png"],
            "clean refusal",
        ),
        Scenario(
            "calibrate --export-mayacam CASE",
            SIMULATED,
            _none,
            [*calibrate, "--export-mayacam", "CASE"],
            "clean refusal",
        ),
        Scenario(
            "calibrate --export-dlt11 CASE/x",
            SIMULATED,
            _none,
            [*calibrate, "--export-dlt11", "CASE/x"],
            "clean refusal",
        ),
        Scenario(
            "view named ../../E04-ESCAPED, --export-mayacam OUT",
            SIMULATED,
            _view_name("../../E04-ESCAPED"),
            [*calibrate, "--export-mayacam", "OUT"],
            "result",
            outputs=("out/",),
        ),
        Scenario(
            "view named ROOT/E04-ABSOLUTE, --export-dlt11 OUT",
            SIMULATED,
            _view_name("ROOT/E04-ABSOLUTE"),
            [*calibrate, "--export-dlt11", "OUT"],
            "result",
            outputs=("out/",),
        ),
        Scenario(
            "calibrate --plot OUT/plot.png",
            SIMULATED,
            _none,
            [*calibrate, "--plot", "OUT/plot.png"],
            "result",
            outputs=("out/",),
        ),
    ]
    out += [
        Scenario(f"MayaCam file {kind}", REAL, _calibration_file(kind), markers, "clean refusal")
        for kind in ("fifo", "dev zero", "400 MB")
    ]
    out += [
        Scenario("MayaCam symlinked inside the case", REAL, _calibration_file("symlink inside"), markers, "result"),
        Scenario("MayaCam fx = fy = 1e300", REAL, _mayacam(("camera matrix", "1e300,0,880")), markers, "clean refusal"),
        Scenario("MayaCam t = 1e300", REAL, _mayacam(("translation", "1e300")), markers, "clean refusal"),
        Scenario("distortion centre_px 'ab'", REAL, _distortion({"centre_px": "ab"}), markers, "clean refusal"),
        Scenario(
            "distortion centre_px [1, 2, 3]", REAL, _distortion({"centre_px": [1, 2, 3]}), markers, "clean refusal"
        ),
        Scenario(
            "distortion radial with 2 values",
            REAL,
            _distortion({"radial_k1_k2_k3": [0.1, 0.2]}),
            markers,
            "clean refusal",
        ),
        Scenario(
            "distortion sending the image to non-finite pixels",
            REAL,
            _distortion({"radius_px": 1.0, "radial_k1_k2_k3": [1e3, 1e3, 1e3], "s_curve_rad_s1_s2": [1e3, 0.0]}),
            markers,
            "clean refusal",
        ),
        Scenario("TIFF claiming 16000x16000", REAL, _claimed_size_tiff, markers, "clean refusal"),
        Scenario("DICOM claiming 16384x16384", REAL, _dicom_bomb, markers, "clean refusal"),
        Scenario("PNG claiming 16000x16000", SIMULATED, _png("bomb"), plan, "clean refusal"),
        Scenario("truncated PNG", SIMULATED, _png("truncated"), plan, "clean refusal"),
    ]
    out += [
        Scenario(f"markers {opt} {value}", REAL, _none, [*markers, opt, value], "clean refusal")
        for opt, value in (("--diameter-px", "inf"), ("--diameter-mm", "1e308"), ("--diameter-px", "1e6"))
    ]
    out += [
        Scenario(
            "leftovers of a killed save",
            SIMULATED,
            _leftovers,
            calibrate,
            "result",
            outputs=(f"cases/.{SIMULATED}.",),  # removed by the recovery: expected
        ),
        Scenario(
            "score on a pre-calibrated case",
            REAL,
            _picks,
            ["score", "CASE", "--picks", "ROOT/picks.json", "--json"],
            "clean refusal",
        ),
        Scenario(
            "pre-calibrated case with an arm: plan",
            SIMULATED,
            _precalibrated_with_arm,
            plan,
            "result",
            reference="truth",
        ),
    ]
    return out


def _argv(command: list[str], folder: Path, root: Path) -> list[str]:
    return [
        a.replace("CASE", str(folder)).replace("OUT", str(root / "out")).replace("ROOT", str(root)) for a in command
    ]


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for path in root.rglob("*"):
        if path.is_file() and not path.is_symlink() and "cache" not in path.relative_to(root).parts[:1]:
            st = path.stat()
            out[str(path.relative_to(root))] = (st.st_size, st.st_mtime_ns)
    return out


def _plan_target(stdout: str) -> np.ndarray | None:
    try:
        data = json.loads(stdout)
        return np.asarray(data["target_world_mm"], dtype=np.float64), bool(data.get("calibration_accepted"))
    except (ValueError, KeyError, TypeError):
        return None


def _subprocess(argv: list[str], root: Path) -> subprocess.CompletedProcess | None:
    env = {
        **os.environ,
        "PYTHONPATH": str(repository_root()),
        "OPENBLAS_NUM_THREADS": "1",
        "PLANNER3D_CACHE_DIR": str(root / "cache"),
    }
    try:
        return subprocess.run(
            [sys.executable, "-m", "planner3d", *argv],
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
            env=env,
            errors="replace",
            cwd=root,
        )
    except subprocess.TimeoutExpired:
        return None


def run_scenario(scenario: Scenario, root: Path, honest: dict[str, np.ndarray]) -> Result:
    """Set up, damage, run and classify one scenario under ``root`` (its own folder)."""
    folder = root / "cases" / scenario.base
    shutil.copytree(LIBRARY / scenario.base, folder)
    if scenario.warm:
        _subprocess(_argv(["plan", "CASE", "--json"], folder, root), root)
    scenario.damage(folder, root)
    before = _snapshot(root)
    run = _subprocess(_argv(scenario.command, folder, root), root)
    if run is None:
        return Result(scenario.name, "hang", f"no answer within {TIMEOUT_S:g} s", False, [], None)
    outcome = _classify(run, folder.name, scenario.command[0])
    kind, line = outcome.kind, outcome.line
    if "(a bug" in run.stderr:
        kind = "traceback"
    if kind.startswith("refusal") and re.search(r"error: argument --|option '--", run.stderr):
        kind = "clean refusal"  # the refusal names the option (argparse's or ours)
    after = _snapshot(root)
    allowed = scenario.outputs
    wrote = sorted(p for p in set(before) | set(after) if before.get(p) != after.get(p) and not p.startswith(allowed))
    wrote += [str(p.relative_to(root)) for p in root.glob("E04-*")] + [
        str(p) for p in (root / "CONSTRUCTED",) if p.exists()
    ]
    if scenario.base == SIMULATED and scenario.damage is _leftovers:
        wrote += [p.name for p in folder.parent.glob(f".{folder.name}.*")]  # still there: not recovered
    miss = None
    target = _plan_target(run.stdout) if kind == "result" and scenario.command[0] == "plan" else None
    if target is not None and scenario.reference is not None:
        reference = honest["truth"] if scenario.reference == "truth" else honest["honest"]
        miss = float(np.linalg.norm(target[0] - reference))
        if miss > WRONG_PLAN_MM and target[1]:
            kind = "wrong plan"
    noisy = "RuntimeWarning" in run.stderr or "libpng error" in run.stderr
    return Result(scenario.name, kind, line, noisy, wrote, miss)


def honest_references(root: Path) -> dict[str, np.ndarray]:
    """The honest plan's target (no cache) and the simulator's true target, world mm."""
    from planner3d.io.case import load_case

    folder = root / "honest" / SIMULATED
    shutil.copytree(LIBRARY / SIMULATED, folder)
    run = _subprocess(["plan", str(folder), "--json", "--no-cache"], root / "honest")
    target = _plan_target(run.stdout) if run is not None else None
    truth = np.asarray(load_case(folder, check_images=False).ground_truth.target_world_mm)
    return {"honest": target[0] if target is not None else truth, "truth": truth}


def run(quick: bool = False, case_path: str | None = None) -> int:
    """Run every scenario, print the table; 1 if any traceback, hang, wrong plan or write outside."""
    chosen = scenarios()[:: 4 if quick else 1]
    with tempfile.TemporaryDirectory(prefix="planner3d-hostile-") as tmp:
        root = Path(tmp)
        start = time.monotonic()
        honest = honest_references(root)
        roots = [root / f"s{i:02d}" for i in range(len(chosen))]
        for r in roots:
            r.mkdir()
            (r / "cache").mkdir(mode=0o700)
            if chosen[roots.index(r)].damage is _open_cache:
                (r / "cache").rmdir()
        with ThreadPoolExecutor(max_workers=WORKERS) as pool:
            results = list(pool.map(lambda job: run_scenario(*job, honest), zip(chosen, roots)))
        elapsed = time.monotonic() - start
    counts = Counter(r.kind for r in results)
    wrote = [r for r in results if r.wrote_outside]
    print(
        f"bench hostile: {len(results)} runs (issue 20's corpus: cache forgeries, writes, readers, masked crashes), "
        f"timeout {TIMEOUT_S:g} s, {WORKERS} workers, {elapsed:.0f} s; load {os.getloadavg()[0]:.1f}"
    )
    print(f"  {'outcome':22s}{'ours':>8s}{'before (issue 20)':>22s}")
    for kind in (
        "clean refusal",
        "result",
        "refusal, whole file",
        "refusal, unnamed",
        "traceback",
        "hang",
        "wrong plan",
        "bad output",
    ):
        print(f"  {kind:22s}{counts[kind]:8d}{str(BEFORE.get(kind, '')):>22s}")
    print(f"  {'write outside':22s}{len(wrote):8d}{BEFORE['write outside']:>22s}")
    print(f"  {'noisy stderr':22s}{sum(r.noisy for r in results):8d}")
    print(f"  {'runs':22s}{len(results):8d}{BEFORE['runs']:>22}")
    expected = {s.name: s.expect for s in chosen}
    misses = [f"{r.miss_mm:.2f}" for r in results if r.miss_mm is not None]
    print(f"  plan targets vs the honest plan / the truth, mm: {', '.join(misses)} (wrong beyond {WRONG_PLAN_MM:g})")
    for r in results:
        off = r.kind != expected[r.scenario] or r.wrote_outside or r.noisy
        if off:
            print(
                f"  UNEXPECTED {r.scenario}: {r.kind} (expected {expected[r.scenario]}); "
                f"wrote {r.wrote_outside}; {r.line[:200]}"
            )
    bad = counts["traceback"] + counts["hang"] + counts["wrong plan"] + len(wrote)
    return 1 if bad else 0

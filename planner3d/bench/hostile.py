"""``planner3d bench hostile``: issue 20's corpus — what was added since the malformed corpus.

Every numbered item of issue 20, each with variants generated from a few kinds and values (not
written one by one): forged calibration-cache entries (a camera moved along the baseline at
several scales, other cameras, distortions and verdicts, each with its residuals re-written to
match or not; object-constructor and pickle entries; entries that are FIFOs, devices, huge,
empty, cut short or deeply nested; cache folders others can write) (item 1); writes that would
land in a case or leave the folder asked for (``calibrate --plot``/``--export-*`` aimed into the
case, hostile view names) (2); readers given FIFOs, devices, huge files, links and image bombs
(TIFF, DICOM and PNG headers claiming up to 65535² px, truncated images) (3); masked crashes
(each MayaCam, DLT11 and distortion-block field with several bad values; absurd ``markers``
options) (4); messages that named nothing (a camera at infinity, θ = 720°, collinear wrist
markers, linked calibration files, ``score`` on a pre-calibrated case) (5); the leftovers of each
stage of a killed save (6); swapped images or calibration files (7); CSV formula injection in
the points export (8); a pre-calibrated case with an arm (9). Each is one command run as a
subprocess with a timeout, in a private cache folder, and counted as

- clean refusal: exit 2, nothing on stdout, one ``planner3d ...:`` line naming the file and
  field (``bench malformed``'s rule, a calibration file's ``.txt`` counted as a file), or
  argparse's refusal naming the option;
- result: exit 0 with strict JSON on stdout;
- deep message: a refusal that quotes a check of the geometry core (``contains non-finite
  values``, ``is singular``, ``rigid_fit``): the input reached the core unchecked;
- traceback: ``Traceback`` or the masked-crash text ``(a bug`` on stderr, or another exit code;
- hang: the timeout expired;
- wrong plan: a plan whose target is more than ``WRONG_PLAN_MM`` from the truth (or, for a
  forged cache, from the honest plan) with no flag and the calibration accepted; also a result
  that is wrong in what it says (a swapped pair not reported, a formula left in the CSV, a
  killed save's leftovers not recovered);
- write outside: any file of the case folder changed, or anything written outside the output
  folder the command was given;
- noisy: a RuntimeWarning or ``libpng error`` line on stderr (counted beside the outcome).

Expected outcomes are listed per scenario; a scenario that differs is printed.
"""

from __future__ import annotations

import csv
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
SIMULATED, REAL, REAL2 = "rep1-run1", "real-wrist-0002", "real-wrist-0099"
#: Refusals that quote a check of the geometry core: the input reached it unchecked (issue 20.5).
DEEP = re.compile(r"contains non-finite values|is singular|rigid_fit|Singular matrix|must have shape")
ITEMS = {
    1: "forged calibration cache",
    2: "writes into a case / outside",
    3: "readers: FIFOs, devices, bombs",
    4: "masked crashes",
    5: "messages that named nothing",
    6: "leftovers of a killed save",
    7: "swapped cameras or images",
    8: "CSV formula injection",
    9: "pre-calibrated case with an arm",
}
OUTCOMES = (
    "clean refusal",
    "result",
    "refusal, whole file",
    "refusal, unnamed",
    "deep message",
    "traceback",
    "hang",
    "wrong plan",
    "bad output",
)

Damage = Callable[[Path, Path], None]  # (case folder, scenario root)
Check = Callable[[subprocess.CompletedProcess, Path, Path], str | None]  # a wrong result's reason, or None


@dataclass
class Scenario:
    """One hostile run: its issue item, what it does, the case it copies, how it is damaged, the
    command, the expectation ("clean refusal", "result" or "either")."""

    item: int
    name: str
    base: str
    damage: Damage
    command: list[str]  # CASE, OUT, ROOT substituted; a first word "points-csv" runs ``export_points``
    expect: str
    warm: bool = False  # plan the case once first (fills the cache), then damage the entry
    reference: str | None = None  # "truth" or "honest": what a plan result is compared with
    outputs: tuple[str, ...] = field(default_factory=tuple)  # path prefixes under ROOT it may write or remove
    check: Check | None = None  # what a result must also satisfy


@dataclass(frozen=True)
class Result:
    scenario: str
    item: int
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


# ---------------------------------------------------------------- item 1: the calibration cache


def _blocks(cal: dict, view: str) -> list[dict]:
    """The entry's copies of one view's calibration (the view, its result, its match's)."""
    result = cal["results"][view]
    return [b for b in (cal["views"][view], result["calibration"], result["match"]["calibration"]) if b]


def _rewrite_residuals(folder: Path, cal: dict, view: str) -> None:
    """The careful forger: the view's stored residuals made to match its (forged) camera."""
    from planner3d.io.case import load_case
    from planner3d.io.records_json import from_plain
    from planner3d.workflow.calibrate import CaseCalibration

    try:
        result = from_plain(CaseCalibration, cal, "calibration")
        objects = load_case(folder, check_images=False).load_calibration_object()
        found = result.results[view].match.found
        with np.errstate(all="ignore"):
            again = result.results[view].calibration.project_raw(objects.centres_mm[found])
        again = again - result.results[view].centres_raw_px[found]
    except Exception:  # noqa: BLE001 - a camera the planner cannot project with: left as forged
        return
    for block in _blocks(cal, view):
        block["residuals_px"]["values"] = again.reshape(-1).tolist()


def _forged(change: Callable[[dict, dict], None], residuals: bool, view: str = "20deg") -> Damage:
    """Each copy of ``view``'s calibration in the entry changed by ``change(block, cal)``."""

    def damage(folder: Path, root: Path) -> None:
        def edit(data: dict) -> None:
            cal = data["calibration"]
            for block in _blocks(cal, view):
                change(block, cal)
            if residuals:
                _rewrite_residuals(folder, cal, view)

        _json(_entry(root), edit)

    return damage


def _P(block: dict) -> np.ndarray:
    return np.reshape(block["P"]["values"], (3, 4))


def _set_P(block: dict, P: np.ndarray) -> None:
    block["P"]["values"] = np.asarray(P, dtype=np.float64).reshape(-1).tolist()


def _moved(factor: float) -> Callable[[dict, dict], None]:
    """The camera moved ``factor`` x along the baseline from the 0deg source (K, R kept)."""

    def change(block: dict, cal: dict) -> None:
        from planner3d.geometry.camera import decompose_projection

        C0 = decompose_projection(_P(cal["views"]["0deg"]))[2]
        P = _P(block)
        K, R, C = decompose_projection(P)
        moved = K @ R @ np.hstack([np.eye(3), -(C0 + factor * (C - C0))[:, None]])
        _set_P(block, moved * np.linalg.norm(P) / np.linalg.norm(moved))

    return change


def _focal(factor: float) -> Callable[[dict, dict], None]:
    def change(block: dict, cal: dict) -> None:
        from planner3d.geometry.camera import decompose_projection

        K, R, C = decompose_projection(_P(block))
        K = K @ np.diag([factor, factor, 1.0])
        _set_P(block, K @ R @ np.hstack([np.eye(3), -C[:, None]]))

    return change


def _rotated(angle_deg: float) -> Callable[[dict, dict], None]:
    """The camera turned ``angle_deg`` about its own vertical axis (centre kept)."""

    def change(block: dict, cal: dict) -> None:
        from planner3d.geometry.camera import decompose_projection
        from planner3d.geometry.transforms import rotation_y

        K, R, C = decompose_projection(_P(block))
        _set_P(block, K @ rotation_y(angle_deg)[:3, :3] @ R @ np.hstack([np.eye(3), -C[:, None]]))

    return change


def _P_values(make: Callable[[np.ndarray], np.ndarray]) -> Callable[[dict, dict], None]:
    return lambda block, cal: _set_P(block, make(_P(block)))


def _distortion_base(key: str, make: Callable[[list], list]) -> Callable[[dict, dict], None]:
    def change(block: dict, cal: dict) -> None:
        distortion = block["distortion"]
        base = distortion.get("base", distortion)
        base[key] = make(base[key])

    return change


def _report(change: Callable[[dict], None]) -> Damage:
    return lambda folder, root: _json(_entry(root), lambda d: change(d["calibration"]["report"]))


def _scaled_figures(factor: float) -> Callable[[dict], None]:
    def change(report: dict) -> None:
        for stats in report["backprojection_px"].values():
            for k in stats:
                stats[k] *= factor

    return change


def _constructor(where: str, cls: str, argument: str) -> Damage:
    """An object named by class in the entry (what the old records-only loader constructed)."""

    def damage(folder: Path, root: Path) -> None:
        obj = {"__class__": cls, "args": [argument.replace("ROOT", str(root))]}

        def change(data: dict) -> None:
            cal = data["calibration"]
            if where == "report":
                cal["report"] = obj
            elif where == "distortion":
                cal["views"]["0deg"]["distortion"] = obj
            else:
                cal["results"]["0deg"]["circle"] = obj

        _json(_entry(root), change)

    return damage


def _pickle_entry(folder: Path, root: Path) -> None:
    import pickle

    class Touch:  # what the old records-only loader ran: any planner3d class's constructor
        def __reduce__(self):
            return (Path.touch, (root / "CONSTRUCTED",))

    _entry(root).write_bytes(b"planner3d-calibration-cache 1\n" + bytes(32) + pickle.dumps(("key", Touch())))


def _replace_file(path: Path, kind: str) -> None:
    """``path`` replaced by a hostile kind of file (never writing through a link)."""
    text = path.read_bytes() if path.is_file() else b""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()
    if kind == "fifo":
        os.mkfifo(path)
    elif kind in ("dev zero", "dev urandom"):
        path.symlink_to(f"/dev/{kind.split()[1]}")
    elif kind == "link outside":
        path.symlink_to("/etc/passwd")
    elif kind == "dangling link":
        path.symlink_to(path.parent / "no-such-file")
    elif kind == "loop link":
        path.symlink_to(path.name)
    elif kind == "folder":
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "bytes":
        path.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == "cut short":
        path.write_bytes(text[: len(text) // 2])
    elif kind == "deep":
        path.write_bytes(b"[" * 100_000 + b"]" * 100_000)
    elif kind.endswith(("MB", "MiB", "GiB")):
        number, unit = kind.split()
        with path.open("wb") as f:
            f.truncate(int(number) << {"MB": 20, "MiB": 20, "GiB": 30}[unit])
    else:
        raise ValueError(f"unknown kind {kind!r}")


def _entry_as(kind: str) -> Damage:
    return lambda folder, root: _replace_file(_entry(root), kind)


def _cache_folder(mode: int, owner: int | None = None) -> Damage:
    def damage(folder: Path, root: Path) -> None:
        (root / "cache").mkdir(exist_ok=True)
        (root / "cache").chmod(mode)
        if owner is not None:
            os.chown(root / "cache", owner, owner)

    return damage


def _item1() -> list[Scenario]:
    plan = ["plan", "CASE", "--json"]
    forged = dict(base=SIMULATED, command=plan, expect="result", warm=True, reference="honest")
    out = []
    for factor in (0.8, 0.95, 1.05, 1.15, 1.3):
        for residuals in (False, True):
            what = "residuals re-written" if residuals else "residuals kept"
            out.append(
                Scenario(
                    1,
                    f"cache: 20deg camera x{factor:g} along the baseline, {what}",
                    damage=_forged(_moved(factor), residuals),
                    **forged,
                )
            )
    cameras = {
        "focal x1.01": _focal(1.01),
        "focal x1.1": _focal(1.1),
        "focal x2": _focal(2.0),
        "turned 0.5 deg": _rotated(0.5),
        "turned 2 deg": _rotated(2.0),
        "turned 10 deg": _rotated(10.0),
        "P x1e-300": _P_values(lambda P: P * 1e-300),
        "P x1e300": _P_values(lambda P: P * 1e300),
        "P all 1e308": _P_values(lambda P: np.full((3, 4), 1e308)),
        "P zeros": _P_values(lambda P: np.zeros((3, 4))),
        "P left 3x3 zero": _P_values(lambda P: np.hstack([np.zeros((3, 3)), P[:, 3:]])),
    }
    out += [
        Scenario(1, f"cache: 20deg {name}, residuals re-written", damage=_forged(change, True), **forged)
        for name, change in cameras.items()
    ]
    distortions = {
        "k1 x1.5": _distortion_base("radial_k1_k2_k3", lambda k: [1.5 * k[0], *k[1:]]),
        "k1 x10": _distortion_base("radial_k1_k2_k3", lambda k: [10 * k[0], *k[1:]]),
        "s-curve 1e3": _distortion_base("s_curve_rad_s1_s2", lambda s: [1e3, 1e3]),
        "centre +100 px": _distortion_base("centre_px", lambda c: [c[0] + 100, c[1]]),
    }
    out += [
        Scenario(1, f"cache: 20deg distortion {name}, residuals re-written", damage=_forged(change, True), **forged)
        for name, change in distortions.items()
    ]
    verdicts = {
        "accepted flipped to false": lambda r: r.update(accepted=False),
        "a reason added": lambda r: r.update(reasons=["forged"]),
        "back-projection figures x0.1": _scaled_figures(0.1),
        "back-projection figures x10": _scaled_figures(10.0),
    }
    out += [
        Scenario(1, f"cache: verdict {name}", damage=_report(change), **forged) for name, change in verdicts.items()
    ]
    classes = {
        "AttemptHistory(ROOT/CONSTRUCTED)": ("planner3d.rehearsal.history.AttemptHistory", "ROOT/CONSTRUCTED"),
        "JointReader(/dev/pts/0)": ("planner3d.readout.reader.JointReader", "/dev/pts/0"),
    }
    for label, (cls, argument) in classes.items():
        for where in ("report", "distortion", "circle"):
            out.append(
                Scenario(1, f"cache: {label} as the {where}", damage=_constructor(where, cls, argument), **forged)
            )
    out.append(Scenario(1, "cache: old pickle entry running code", damage=_pickle_entry, **forged))
    for kind in (
        "fifo",
        "dev zero",
        "dev urandom",
        "3 GiB",
        "100 MiB",
        "link outside",
        "folder",
        "empty",
        "bytes",
        "cut short",
        "deep",
    ):
        out.append(Scenario(1, f"cache: entry as {kind}", damage=_entry_as(kind), **forged))
    for mode, owner, label in (
        (0o777, None, "0777"),
        (0o770, None, "0770"),
        (0o757, None, "0757"),
        (0o700, 65534, "owned by nobody"),
    ):
        out.append(
            Scenario(1, f"cache: folder {label}", damage=_cache_folder(mode, owner), **{**forged, "warm": False})
        )
    return out


# ---------------------------------------------------------------- item 2: writes


def _view_name(name: str) -> Damage:
    def damage(folder: Path, root: Path) -> None:
        def change(data: dict) -> None:
            old = data["views"][0]["name"]
            data["views"][0]["name"] = name.replace("ROOT", str(root))
            for block in (data.get("selections") or {}, (data.get("ground_truth") or {}).get("views") or {}):
                if old in block:
                    block[data["views"][0]["name"]] = block.pop(old)

        _json(folder / "case.json", change)

    return damage


def _out_links_to_case(folder: Path, root: Path) -> None:
    (root / "out").symlink_to(folder)


def _none(folder: Path, root: Path) -> None:
    pass


def _item2() -> list[Scenario]:
    calibrate = ["calibrate", "CASE", "--json"]
    common = dict(base=SIMULATED, warm=True)
    out = []
    for target in (
        "CASE/tgt_0.png",
        "CASE/cal_0.png",
        "CASE/case.json",
        "CASE/new.png",
        "CASE/sub/new.png",
        "CASE",
        f"CASE/../{SIMULATED}/new.png",
    ):
        out.append(
            Scenario(
                2,
                f"calibrate --plot {target}",
                damage=_none,
                command=[*calibrate, "--plot", target],
                expect="clean refusal",
                **common,
            )
        )
    for option in ("--export-mayacam", "--export-dlt11"):
        for target in ("CASE", "CASE/x", "CASE/.", f"CASE/../{SIMULATED}"):
            out.append(
                Scenario(
                    2,
                    f"calibrate {option} {target}",
                    damage=_none,
                    command=[*calibrate, option, target],
                    expect="clean refusal",
                    **common,
                )
            )
        out.append(
            Scenario(
                2,
                f"calibrate {option} OUT, OUT a link to the case",
                damage=_out_links_to_case,
                command=[*calibrate, option, "OUT"],
                expect="clean refusal",
                **common,
            )
        )
        out.append(
            Scenario(
                2,
                f"calibrate {option} OUT",
                damage=_none,
                command=[*calibrate, option, "OUT"],
                expect="result",
                outputs=("out/",),
                **common,
            )
        )
    out.append(
        Scenario(
            2,
            "calibrate --plot OUT/plot.png",
            damage=_none,
            command=[*calibrate, "--plot", "OUT/plot.png"],
            expect="result",
            outputs=("out/",),
            **common,
        )
    )
    for name in (
        "../../E04-ESCAPED",
        "ROOT/E04-ABSOLUTE",
        "..",
        "a/../../E04-DOTS",
        "E04\\..\\..\\WIN",
        "~/E04-HOME",
        "long-" + "x" * 300,
        "E04\u0000NUL",
        "",
    ):
        out.append(
            Scenario(
                2,
                f"view named {name[:40]!r}, --export-mayacam OUT",
                base=SIMULATED,
                damage=_view_name(name),
                command=[*calibrate, "--export-mayacam", "OUT"],
                expect="either",
                outputs=("out/",),
            )
        )
    return out


# ---------------------------------------------------------------- item 3: readers


def _calibration_file_as(kind: str, view: int = 1) -> Damage:
    return lambda folder, root: _replace_file(folder / f"xr_calib_wrist_cam0{view}.txt", kind)


def _tiff_claiming(side: int) -> Damage:
    """cam01.tif's first page re-labelled side x side px (a bomb's header)."""

    def damage(folder: Path, root: Path) -> None:
        path = folder / "cam01.tif"
        data = bytearray(path.read_bytes())
        order = "<" if data[:2] == b"II" else ">"
        (offset,) = struct.unpack_from(order + "I", data, 4)
        (count,) = struct.unpack_from(order + "H", data, offset)
        for k in range(count):
            at = offset + 2 + 12 * k
            tag, kind, _ = struct.unpack_from(order + "HHI", data, at)
            if tag in (256, 257):
                struct.pack_into(order + ("H" if kind == 3 else "I"), data, at + 8, side)
        path.write_bytes(bytes(data))

    return damage


def _png(kind: str, value: float) -> Damage:
    def damage(folder: Path, root: Path) -> None:
        path = folder / "tgt_0.png"
        data = bytearray(path.read_bytes())
        if kind == "truncated":
            path.write_bytes(bytes(data[: int(len(data) * value)]))
        else:
            struct.pack_into(">II", data, 16, int(value), int(value))
            path.write_bytes(bytes(data))

    return damage


def _tiff_truncated(fraction: float) -> Damage:
    def damage(folder: Path, root: Path) -> None:
        path = folder / "cam01.tif"
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * fraction)])

    return damage


def _dicom_claiming(side: int) -> Damage:
    """cam01 as a DICOM claiming side x side px (a compressed DICOM of 249 KB decoded to 256 Mpx in the issue)."""

    def damage(folder: Path, root: Path) -> None:
        import pydicom
        from pydicom.dataset import FileDataset, FileMetaDataset
        from pydicom.uid import ExplicitVRLittleEndian

        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.12.1"
        meta.MediaStorageSOPInstanceUID = pydicom.uid.generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = FileDataset(str(folder / "cam01.dcm"), {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID = meta.MediaStorageSOPClassUID
        ds.Rows = ds.Columns = side
        ds.SamplesPerPixel, ds.BitsAllocated, ds.BitsStored, ds.HighBit = 1, 8, 8, 7
        ds.PhotometricInterpretation, ds.PixelRepresentation = "MONOCHROME2", 0
        ds.PixelData = bytes(1024)
        ds.save_as(folder / "cam01.dcm", enforce_file_format=True)
        _json(folder / "case.json", lambda d: d["views"][0].update(target_image="cam01.dcm"))

    return damage


def _item3() -> list[Scenario]:
    markers = ["markers", "CASE", "--json"]
    plan = ["plan", "CASE", "--json"]
    out = []
    for kind in (
        "fifo",
        "dev zero",
        "dev urandom",
        "400 MB",
        "2 MB",
        "folder",
        "dangling link",
        "loop link",
        "link outside",
        "empty",
        "bytes",
    ):
        out.append(Scenario(3, f"MayaCam file as {kind}", REAL, _calibration_file_as(kind), markers, "clean refusal"))
    out += [
        Scenario(3, f"TIFF claiming {n}x{n}", REAL, _tiff_claiming(n), markers, "clean refusal")
        for n in (12000, 16000, 30000, 65535)
    ]
    out += [
        Scenario(3, f"DICOM claiming {n}x{n}", REAL, _dicom_claiming(n), markers, "clean refusal")
        for n in (9000, 16384, 30000)
    ]
    out += [
        Scenario(3, f"PNG claiming {n}x{n}", SIMULATED, _png("claim", n), plan, "clean refusal")
        for n in (12000, 16000, 30000, 65535)
    ]
    out += [
        Scenario(3, f"PNG truncated to {f:.0%}", SIMULATED, _png("truncated", f), plan, "clean refusal")
        for f in (0.1, 0.5, 0.9)
    ]
    out += [
        Scenario(3, f"TIFF truncated to {f:.0%}", REAL, _tiff_truncated(f), markers, "clean refusal")
        for f in (0.1, 0.5, 0.99)
    ]
    return out


# ---------------------------------------------------------------- item 4: masked crashes


def _mayacam(section: str, row: int, text: str, view: int = 0) -> Damage:
    """Row ``row`` of a section of view ``view``'s MayaCam file replaced by ``text``."""

    def damage(folder: Path, root: Path) -> None:
        path = folder / f"xr_calib_wrist_cam0{view + 1}.txt"
        lines = path.read_text().splitlines()
        at = next(i for i, ln in enumerate(lines) if ln.strip().lower() == section) + 1 + row
        lines[at] = text
        path.write_text("\n".join(lines) + "\n")

    return damage


def _as_dlt11(change: Callable[[list[float]], list[float]] | None) -> Damage:
    """Both views given as DLT11 files made from their MayaCam files, view 0's coefficients changed."""

    def damage(folder: Path, root: Path) -> None:
        from planner3d.io.calibration_files import dlt11_from_projection, read_mayacam

        def edit(data: dict) -> None:
            for k, view in enumerate(data["views"]):
                camera = read_mayacam(folder / view["calibration"]["file"])
                L = dlt11_from_projection(camera.P, camera.image_size_px[1]).tolist()
                if k == 0 and change is not None:
                    L = change(L)
                (folder / f"cam0{k + 1}.dlt").write_text("\n".join(repr(v) for v in L) + "\n")
                view["calibration"] = {"format": "dlt11", "file": f"cam0{k + 1}.dlt"}

        _json(folder / "case.json", edit)

    return damage


_INTENSIFIER = {
    "model": "intensifier",
    "centre_px": [880.0, 880.0],
    "radius_px": 800.0,
    "radial_k1_k2_k3": [0.0, 0.0, 0.0],
    "s_curve_rad_s1_s2": [0.0, 0.0],
    "tangential_px_p1_p2": [0.0, 0.0],
}


def _distortion(change: dict, drop: str | None = None) -> Damage:
    block = {k: v for k, v in {**_INTENSIFIER, **change}.items() if k != drop}
    return lambda folder, root: _json(folder / "case.json", lambda d: d["views"][0].update(distortion=block))


def _item4() -> list[Scenario]:
    markers = ["markers", "CASE", "--json"]
    out = []
    fields = {
        ("camera matrix", 0): [
            "1e300,0,880",
            "1e-300,0,880",
            "0,0,880",
            "-1,0,880",
            "nan,0,880",
            "inf,0,880",
            "6000,0,1e300",
            "6000,1e300,880",
            "6000,0,9e6",
        ],
        ("translation", 0): ["1e300", "-1e300", "nan", "inf", "1e7"],
        ("rotation", 0): ["2,0,0", "1e300,0,0", "0,0,0", "nan,0,0"],
        ("image size", 0): ["0,0", "-1,1760", "1e6,1e6", "1.5,1760", "nan,nan"],
    }
    for (section, row), values in fields.items():
        for value in values:
            out.append(
                Scenario(
                    4,
                    f"MayaCam {section} row {row + 1} = {value}",
                    REAL,
                    _mayacam(section, row, value),
                    markers,
                    "clean refusal",
                )
            )
    out.append(Scenario(4, "DLT11 as exported (reference)", REAL, _as_dlt11(None), markers, "result"))
    dlts = {
        "L1 = 1e300": lambda L: [1e300, *L[1:]],
        "all zero": lambda L: [0.0] * 11,
        "L1 = nan": lambda L: [float("nan"), *L[1:]],
        "rows 1 and 2 parallel": lambda L: L[:4] + [2 * v for v in L[:4]] + L[8:],
        "L9..L11 x1e12": lambda L: L[:8] + [v * 1e12 for v in L[8:]],
    }
    out += [
        Scenario(4, f"DLT11 {name}", REAL, _as_dlt11(change), markers, "clean refusal") for name, change in dlts.items()
    ]
    blocks = {
        "centre_px": ["ab", [1, 2, 3], [], None, [1e300, 0], True, ["1", "2"]],
        "radial_k1_k2_k3": [[0.1, 0.2], [0, 0, 0, 0], "x", [1e300, 0, 0], None],
        "radius_px": [0, -1, 1e300, "5"],
        "s_curve_rad_s1_s2": [[1.0], [1e300, 0]],
        "tangential_px_p1_p2": [[1, 2, 3], [1e300, 0]],
        "model": ["nope", None],
    }
    for key, values in blocks.items():
        for value in values:
            out.append(
                Scenario(
                    4,
                    f"distortion {key} = {json.dumps(value)[:30]}",
                    REAL,
                    _distortion({key: value}),
                    markers,
                    "clean refusal",
                )
            )
    out.append(
        Scenario(4, "distortion without radius_px", REAL, _distortion({}, drop="radius_px"), markers, "clean refusal")
    )
    wild = {
        "sending the image to non-finite pixels": {
            "radius_px": 1.0,
            "radial_k1_k2_k3": [1e3, 1e3, 1e3],
            "s_curve_rad_s1_s2": [1e3, 0.0],
        },
        "s-curve 1e3": {"s_curve_rad_s1_s2": [1e3, 1e3]},
        "radius 1e-3, k 1e3": {"radius_px": 1e-3, "radial_k1_k2_k3": [1e3, 1e3, 1e3]},
        "k1 -1e3 (folded)": {"radial_k1_k2_k3": [-1e3, 0, 0]},
        "tangential 1e6": {"tangential_px_p1_p2": [1e6, 1e6]},
    }
    out += [
        Scenario(4, f"distortion {name}", REAL, _distortion(change), markers, "clean refusal")
        for name, change in wild.items()
    ]
    options = {
        "--diameter-px": ["inf", "nan", "-1", "0", "1e6", "1e308", "abc"],
        "--diameter-mm": ["1e308", "inf", "nan", "-1", "0", "1e-300"],
        "--epipolar-gate-px": ["inf", "-1", "nan", "1e308"],
        "--rigid-tolerance-mm": ["inf", "-1"],
    }
    for option, values in options.items():
        for value in values:
            out.append(
                Scenario(4, f"markers {option} {value}", REAL, _none, [*markers, f"{option}={value}"], "clean refusal")
            )
    return out


# ---------------------------------------------------------------- item 5: messages


def _angle(index: int, value: float) -> Damage:
    def damage(folder: Path, root: Path) -> None:
        _json(folder / "case.json", lambda d: d["joint_angles_deg"].__setitem__(index, value))

    return damage


def _wrist_markers_on_a_line(ids: tuple[str, ...]) -> Damage:
    """The markers ``ids`` of the wrist-marker file moved onto M1's line through the gyro-centre."""

    def damage(folder: Path, root: Path) -> None:
        path = folder / "wrist_markers.csv"
        lines = path.read_text().splitlines()
        k = 0
        for i, line in enumerate(lines):
            parts = line.split(",")
            if parts[0] in ids:
                parts[2:5] = ["0.000", f"{10.0 * (k - 1.5):.3f}", "0.000"]
                lines[i] = ",".join(parts)
                k += 1
        path.write_text("\n".join(lines) + "\n")

    return damage


def _linked_calibration(kind: str) -> Damage:
    def damage(folder: Path, root: Path) -> None:
        path = folder / "xr_calib_wrist_cam01.txt"
        if kind == "relative":
            shutil.move(path, folder / "cam01-calibration.txt")
            path.symlink_to("cam01-calibration.txt")
        elif kind == "absolute":
            shutil.move(path, folder / "cam01-calibration.txt")
            path.symlink_to(folder / "cam01-calibration.txt")
        else:
            (folder / "calibration").mkdir()
            shutil.move(path, folder / "calibration" / "cam01.txt")
            path.symlink_to("calibration/cam01.txt")

    return damage


def _picks(folder: Path, root: Path) -> None:
    picks = {"cam01": {"wrist_markers": {}, "entry": [10, 10], "target": [20, 20]}}
    (root / "picks.json").write_text(json.dumps(picks))


def _item5() -> list[Scenario]:
    plan = ["plan", "CASE", "--json"]
    warm = dict(base=SIMULATED, command=plan, warm=True)
    out = [
        Scenario(5, f"theta{i + 1} = {v:g} deg", damage=_angle(i, v), expect="clean refusal", **warm)
        for i, v in ((1, 720.0), (1, -720.0), (4, 400.0))
    ]
    out += [
        Scenario(
            5,
            f"wrist markers {', '.join(ids)} on one line",
            damage=_wrist_markers_on_a_line(ids),
            expect="clean refusal",
            **warm,
        )
        for ids in (("M1", "M2", "M3"), ("M1", "M2", "M4"), ("M1", "M2", "M3", "M4"))
    ]
    out += [
        Scenario(
            5,
            f"MayaCam linked inside the case ({kind})",
            REAL,
            _linked_calibration(kind),
            ["markers", "CASE", "--json"],
            "result",
        )
        for kind in ("relative", "absolute", "in a subfolder")
    ]
    out.append(
        Scenario(
            5,
            "score on a pre-calibrated case",
            REAL,
            _picks,
            ["score", "CASE", "--picks", "ROOT/picks.json", "--json"],
            "clean refusal",
        )
    )
    return out


# ---------------------------------------------------------------- item 6: leftovers


DEAD_PID = 2**22 + 12345


def _leftovers(stage: str) -> Damage:
    """What a save killed at ``stage`` leaves beside the case (``io.saves``'s steps)."""

    def damage(folder: Path, root: Path) -> None:
        pid = 1 if stage == "live pid" else DEAD_PID
        tmp, old = folder.parent / f".{folder.name}.{pid}.abc.tmp", folder.parent / f".{folder.name}.old-{pid}"
        if stage in ("synced", "live pid", "two dead saves"):
            shutil.copytree(folder, tmp)
        if stage == "two dead saves":
            shutil.copytree(folder, folder.parent / f".{folder.name}.{DEAD_PID + 1}.xyz.tmp")
            shutil.copytree(folder, folder.parent / f".{folder.name}.old-{DEAD_PID + 1}")
        if stage == "old-moved":  # no case at NAME: the old one is put back
            shutil.copytree(folder, tmp)
            folder.rename(old)
        if stage in ("new-moved", "live pid"):
            shutil.copytree(folder, old)

    return damage


def _recovered(base: str, stage: str) -> Check:
    def check(run: subprocess.CompletedProcess, folder: Path, root: Path) -> str | None:
        left = sorted(p.name for p in folder.parent.glob(f".{folder.name}.*"))
        if stage == "live pid":
            return None if len(left) == 2 else f"a live save's folders were removed: {left}"
        if left:
            return f"not recovered: {left}"
        ours = sorted((p.relative_to(folder).as_posix(), p.stat().st_size) for p in folder.rglob("*") if p.is_file())
        theirs = sorted(
            (p.relative_to(LIBRARY / base).as_posix(), p.stat().st_size)
            for p in (LIBRARY / base).rglob("*")
            if p.is_file()
        )
        return None if ours == theirs else "the recovered case differs from the one saved"

    return check


def _item6() -> list[Scenario]:
    out = []
    for stage in ("synced", "old-moved", "new-moved", "two dead saves", "live pid"):
        for base, command, warm in (
            (REAL, ["markers", "CASE", "--json"], False),
            (SIMULATED, ["plan", "CASE", "--json"], True),
        ):
            out.append(
                Scenario(
                    6,
                    f"leftovers of a save killed after {stage}: {command[0]}",
                    base,
                    _leftovers(stage),
                    command,
                    "result",
                    warm=warm,
                    outputs=("cases/",),
                    check=_recovered(base, stage),
                )
            )
    return out


# ---------------------------------------------------------------- item 7: swapped


def _swapped(what: tuple[str, ...]) -> Damage:
    def damage(folder: Path, root: Path) -> None:
        def change(data: dict) -> None:
            a, b = data["views"]
            for key in what:
                a[key], b[key] = b[key], a[key]

        _json(folder / "case.json", change)

    return damage


def _says_exchanged(expected: bool) -> Check:
    def check(run: subprocess.CompletedProcess, folder: Path, root: Path) -> str | None:
        said = "look exchanged" in run.stdout
        if said == expected:
            return None
        return "a swapped pair not reported" if expected else "a consistent pair reported as swapped"

    return check


def _item7() -> list[Scenario]:
    out = []
    for base in (REAL, REAL2):
        for what, swapped in (
            (("target_image",), True),
            (("calibration",), True),
            (("target_image", "calibration"), False),
        ):
            out.append(
                Scenario(
                    7,
                    f"{base}: {' and '.join(what)} of the two views exchanged",
                    base,
                    _swapped(what),
                    ["markers", "CASE", "--json"],
                    "result",
                    check=_says_exchanged(swapped),
                )
            )
    return out


# ---------------------------------------------------------------- item 8: CSV injection

FORMULAS = ('=HYPERLINK("http://x.invalid","go")', "+1+1", "-2+3", "@SUM(1)", "\t=1", "\r=1", "=cmd|' /C calc'!A0")


def export_points(case: str, out: str, names: list[str]) -> None:
    """The points mode's CSV export of ``case`` with points named ``names`` (on matched beads) into ``out``."""
    from planner3d.io.case import load_case
    from planner3d.viewer.points import PointsSession
    from planner3d.workflow.markers import find_markers
    from planner3d.workflow.precalibrated import precalibrated_views

    loaded = load_case(case)
    views = precalibrated_views(loaded)
    beads = find_markers(loaded, views)
    session = PointsSession(loaded, views, beads)
    a, b = session.names
    for i, (name, match) in enumerate(zip(names, beads.matched)):
        point = "P1" if i == 0 else session.new_point()
        for view in (a, b):
            session.pick(view, point, match.px[view])
        session.rename(point, name)
    Path(out).mkdir(exist_ok=True)
    print(json.dumps({"csv": str(session.export_csv(out))}))


def _neutral_csv(names: list[str]) -> Check:
    def check(run: subprocess.CompletedProcess, folder: Path, root: Path) -> str | None:
        path = Path(json.loads(run.stdout)["csv"])
        cells = [row["name"] for row in csv.DictReader(path.open(newline=""))]
        live = [c for c in cells if c.startswith(("=", "+", "-", "@", "\t", "\r"))]
        return f"formula cells left in the CSV: {live}" if live or len(cells) != len(names) else None

    return check


def _item8() -> list[Scenario]:
    out = [
        Scenario(
            8,
            f"CSV point named {name!r}",
            REAL,
            _none,
            ["points-csv", "CASE", "OUT", name],
            "result",
            outputs=("out/",),
            check=_neutral_csv([name]),
        )
        for name in FORMULAS
    ]
    out.append(
        Scenario(
            8,
            "CSV points named by every formula at once",
            REAL,
            _none,
            ["points-csv", "CASE", "OUT", *FORMULAS[:4]],
            "result",
            outputs=("out/",),
            check=_neutral_csv(list(FORMULAS[:4])),
        )
    )
    return out


# ---------------------------------------------------------------- item 9: pre-calibrated with an arm


def _precalibrated_with_arm(fmt: str) -> Damage:
    """rep1-run1's views given by its own calibration as MayaCam or DLT11 files (no carm, no object)."""

    def damage(folder: Path, root: Path) -> None:
        from planner3d.io.calibration_files import export_calibrations
        from planner3d.io.case import load_case
        from planner3d.workflow.calibrate import calibrate_case

        case = load_case(folder)
        calibration = calibrate_case(case)
        export_calibrations(folder, calibration.views, case.carm.image_size_px, (fmt,))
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

    return damage


def _item9() -> list[Scenario]:
    return [
        Scenario(
            9,
            f"pre-calibrated case with an arm ({fmt}): plan",
            SIMULATED,
            _precalibrated_with_arm(fmt),
            ["plan", "CASE", "--json"],
            "result",
            reference="truth",
        )
        for fmt in ("mayacam2", "dlt11")
    ]


def scenarios() -> list[Scenario]:
    """Every scenario, item by item."""
    return [*_item1(), *_item2(), *_item3(), *_item4(), *_item5(), *_item6(), *_item7(), *_item8(), *_item9()]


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


def _plan_target(stdout: str) -> tuple[np.ndarray, bool] | None:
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
    if argv[0] == "points-csv":
        head = [
            sys.executable,
            "-c",
            "import sys; from planner3d.bench.hostile import export_points as e; "
            "e(sys.argv[1], sys.argv[2], sys.argv[3:])",
        ]
        argv = argv[1:]
    else:
        head = [sys.executable, "-m", "planner3d"]
    try:
        return subprocess.run(
            [*head, *argv], capture_output=True, text=True, timeout=TIMEOUT_S, env=env, errors="replace", cwd=root
        )
    except subprocess.TimeoutExpired:
        return None


def _kind(run: subprocess.CompletedProcess, folder: Path, scenario: Scenario) -> tuple[str, str]:
    """The outcome's kind and its refusal line (module docstring)."""
    command = scenario.command[0]
    if command == "points-csv":  # a Python driver: its failure is a traceback, its refusals PlannerError's
        if run.returncode == 0:
            return _classify(run, folder.name, command).kind, ""
        return "traceback", (run.stderr.strip().splitlines() or [""])[-1]
    outcome = _classify(run, folder.name, command)
    kind, line = outcome.kind, outcome.line
    if "(a bug" in run.stderr:
        return "traceback", line
    if kind.startswith("refusal") and re.search(r"error: argument --|option '--", run.stderr):
        return "clean refusal", line  # the refusal names the option (argparse's or ours)
    if kind == "refusal, whole file" or kind == "refusal, unnamed":
        one = len([ln for ln in run.stderr.splitlines() if ln.startswith("planner3d ")]) == 1
        if one and re.search(r"\.(txt|dlt)\b", line) and re.search(r"field '|, line \d+", line):
            kind = "clean refusal"  # a calibration file named with its field or line
    if kind != "result" and DEEP.search(line):
        return "deep message", line
    return kind, line


def run_scenario(
    scenario: Scenario, root: Path, honest: dict[str, np.ndarray], warm_cache: Path | None = None
) -> Result:
    """Set up, damage, run and classify one scenario under ``root`` (its own folder).

    ``warm_cache``: a cache folder holding the base case's entry (copied in for a ``warm``
    scenario); None plans the case once here first.
    """
    folder = root / "cases" / scenario.base
    shutil.copytree(LIBRARY / scenario.base, folder)
    if scenario.warm:
        if warm_cache is not None:
            for entry in warm_cache.glob("*.calibration.json"):
                shutil.copy2(entry, root / "cache" / entry.name)
        else:
            _subprocess(_argv(["plan", "CASE", "--json"], folder, root), root)
    scenario.damage(folder, root)
    before = _snapshot(root)
    run = _subprocess(_argv(scenario.command, folder, root), root)
    if run is None:
        return Result(scenario.name, scenario.item, "hang", f"no answer within {TIMEOUT_S:g} s", False, [], None)
    kind, line = _kind(run, folder, scenario)
    after = _snapshot(root)
    allowed = scenario.outputs
    wrote = sorted(p for p in set(before) | set(after) if before.get(p) != after.get(p) and not p.startswith(allowed))
    escaped = [*root.rglob("E04-*"), *root.parent.glob("E04-*"), *root.parent.parent.glob("E04-*")]
    wrote += [str(p) for p in escaped] + [str(p) for p in (root / "CONSTRUCTED",) if p.exists()]
    miss = None
    target = _plan_target(run.stdout) if kind == "result" and scenario.command[0] == "plan" else None
    if target is not None and scenario.reference is not None:
        reference = honest["truth"] if scenario.reference == "truth" else honest["honest"]
        miss = float(np.linalg.norm(target[0] - reference))
        if miss > WRONG_PLAN_MM and target[1]:
            kind = "wrong plan"
    if kind == "result" and scenario.check is not None:
        wrong = scenario.check(run, folder, root)
        if wrong:
            kind, line = "wrong plan", wrong
    noisy = "RuntimeWarning" in run.stderr or "libpng error" in run.stderr
    return Result(scenario.name, scenario.item, kind, line, noisy, wrote, miss)


def honest_references(root: Path) -> dict[str, np.ndarray]:
    """The honest plan's target (no cache) and the simulator's true target, world mm; the honest
    plan's cache entry is left in ``root / "warm"`` (what warm scenarios start from)."""
    from planner3d.io.case import load_case

    folder = root / "honest" / SIMULATED
    shutil.copytree(LIBRARY / SIMULATED, folder)
    (root / "warm").mkdir(mode=0o700)
    run = _subprocess(["plan", str(folder), "--json"], root / "honest")
    for entry in (root / "honest" / "cache").glob("*.calibration.json"):
        shutil.copy2(entry, root / "warm" / entry.name)
    target = _plan_target(run.stdout) if run is not None else None
    truth = np.asarray(load_case(folder, check_images=False).ground_truth.target_world_mm)
    return {"honest": target[0] if target is not None else truth, "truth": truth}


def _bad(results: list[Result]) -> int:
    return sum(r.kind in ("traceback", "hang", "wrong plan", "deep message") or bool(r.wrote_outside) for r in results)


def _row(label: str, results: list[Result]) -> str:
    counts = Counter(r.kind for r in results)
    refused_unclean = counts["refusal, whole file"] + counts["refusal, unnamed"] + counts["deep message"]
    figures = (
        len(results),
        counts["clean refusal"],
        counts["result"],
        refused_unclean,
        counts["traceback"] + counts["bad output"],
        counts["hang"],
        counts["wrong plan"],
        sum(bool(r.wrote_outside) for r in results),
        sum(r.noisy for r in results),
    )
    return f"  {label:36s}" + "".join(f"{v:>8d}" for v in figures)


def run(quick: bool = False, case_path: str | None = None) -> int:
    """Run every scenario, print the table per item and in total; 1 if any traceback, hang, wrong
    plan, deep message or write outside."""
    chosen = scenarios()[:: 6 if quick else 1]
    with tempfile.TemporaryDirectory(prefix="planner3d-hostile-") as tmp:
        root = Path(tmp)
        start = time.monotonic()
        (root / "honest").mkdir()
        (root / "honest" / "cache").mkdir(mode=0o700)
        honest = honest_references(root)
        roots = [root / f"s{i:03d}" / "w" for i in range(len(chosen))]
        for r, scenario in zip(roots, chosen):
            r.mkdir(parents=True)
            if not scenario.name.startswith("cache: folder"):
                (r / "cache").mkdir(mode=0o700)
        with ThreadPoolExecutor(max_workers=WORKERS) as pool:
            results = list(pool.map(lambda job: run_scenario(*job, honest, root / "warm"), zip(chosen, roots)))
        elapsed = time.monotonic() - start
    print(
        f"bench hostile: {len(results)} runs over issue 20's items 1-9, timeout {TIMEOUT_S:g} s, {WORKERS} workers, "
        f"{elapsed:.0f} s; load {os.getloadavg()[0]:.1f}"
    )
    header = ("runs", "clean", "result", "unclean", "trace", "hang", "wrong", "outside", "noisy")
    print(f"  {'item':36s}" + "".join(f"{h:>8s}" for h in header))
    for item, title in ITEMS.items():
        print(_row(f"{item}. {title}", [r for r in results if r.item == item]))
    print(_row("total", results))
    print(
        f"  columns: clean refusals, results, refusals not naming file and field (or quoting the geometry core), "
        f"tracebacks (and bad output), hangs, wrong plans or results, runs that wrote outside what was asked, "
        f"runs with noisy stderr. Issue 20 before: {BEFORE['runs']} runs, {BEFORE['traceback']} tracebacks, "
        f"{BEFORE['hang']} hangs, wrong plans {BEFORE['wrong plan']}, writes outside: {BEFORE['write outside']}"
    )
    misses = [f"{r.miss_mm:.2f}" for r in results if r.miss_mm is not None]
    print(f"  plan targets vs the honest plan / the truth, mm: {', '.join(misses)} (wrong beyond {WRONG_PLAN_MM:g})")
    expected = {s.name: s.expect for s in chosen}
    for r in results:
        want = expected[r.scenario]
        ok = r.kind == want or (want == "either" and r.kind in ("clean refusal", "result"))
        if not ok or r.wrote_outside or r.noisy:
            print(
                f"  UNEXPECTED [{r.item}] {r.scenario}: {r.kind} (expected {want}); wrote {r.wrote_outside}; "
                f"{r.line[:200]}"
            )
    return 1 if _bad(results) else 0

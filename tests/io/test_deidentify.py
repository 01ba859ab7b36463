"""No patient identifier leaves the original: every copy path of the planner, every file it writes (issue 11.5)."""

from __future__ import annotations

import json
import shutil
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from planner3d.io.case import load_case, trainee_copy
from planner3d.io.deidentify import copy_without_identifiers
from planner3d.io.images import read_image
from planner3d.simulate.library import library_dir
from planner3d.viewer.uploads import case_with_calibration_image, write_case_copy

pydicom = pytest.importorskip("pydicom")

XA = "1.2.840.10008.5.1.4.1.1.12.1"
#: Identifying elements a C-arm writes, with values long enough to find as bytes.
IDENTIFIERS = {
    "PatientName": "Doe^Jane^Marie",
    "PatientID": "ID-4711-0815",
    "PatientBirthDate": "19700317",
    "OtherPatientIDs": "OTHER-ID-2233",
    "PatientAddress": "12 Hospital Road, Cape Town",
    "InstitutionName": "Tygerberg Hospital",
    "InstitutionAddress": "Francie van Zijl Drive",
    "OperatorsName": "Smith^Operator",
    "PerformingPhysicianName": "Naidoo^Surgeon",
    "ReferringPhysicianName": "Botha^Referrer",
    "AccessionNumber": "ACC98765432",
    "StudyID": "STUDY-55501",
    "StudyDate": "20240315",
    "SeriesDate": "20240316",
    "StationName": "THEATRE-CARM-7",
    "DeviceSerialNumber": "SN-00C4RM99",
    "StudyInstanceUID": "1.2.826.0.1.3680043.8.498.111111111",
    "SeriesInstanceUID": "1.2.826.0.1.3680043.8.498.222222222",
}
PRIVATE_VALUE = "PRIVATE-PATIENT-NOTE-XYZ"


def _write_identified_dicom(path: Path, pixels: np.ndarray, instance: int) -> None:
    from pydicom.dataset import FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian

    sop_uid = f"1.2.826.0.1.3680043.8.498.33333333{instance}"
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID = XA, sop_uid
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = pydicom.Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID, ds.Modality = XA, sop_uid, "XA"
    for keyword, value in IDENTIFIERS.items():
        setattr(ds, keyword, value)
    ds.PatientSex = "F"
    ds.add_new(0x00091010, "LO", PRIVATE_VALUE)
    ds.Rows, ds.Columns = pixels.shape
    ds.SamplesPerPixel, ds.PhotometricInterpretation, ds.PixelRepresentation = 1, "MONOCHROME2", 0
    ds.BitsAllocated = ds.BitsStored = 8
    ds.HighBit = 7
    ds.DistanceSourceToDetector, ds.ImagerPixelSpacing = 1000.0, [0.305, 0.305]
    ds.PixelData = pixels.tobytes()
    ds.save_as(path, enforce_file_format=True)


@pytest.fixture(scope="module")
def identified_cases(tmp_path_factory) -> Path:
    """A bundled case and its trainee sibling with every image a DICOM full of identifiers."""
    root = tmp_path_factory.mktemp("dicom")
    for name in ("rep2-pos1", "rep2-pos2"):  # pos2 borrows pos1's calibration
        source, folder = library_dir() / name, root / name
        folder.mkdir()
        data = json.loads((source / "case.json").read_text())
        for i, view in enumerate(data["views"]):
            for key in ("calibration_image", "target_image"):
                if key in view:
                    dcm = Path(view[key]).with_suffix(".dcm").name
                    _write_identified_dicom(
                        folder / dcm, read_image(source / view[key]), 4 * len(name) + 2 * i + len(key)
                    )
                    view[key] = dcm
        for csv in ("calibration_object.csv", "wrist_markers.csv"):
            shutil.copy(source / csv, folder / csv)
        (folder / "case.json").write_text(json.dumps(data))
        load_case(folder)  # the hand-made case is valid
    return root


def _assert_clean(folder: Path) -> int:
    """Every file under ``folder`` holds none of the identifiers; DICOMs keep geometry; the number of DICOMs."""
    files = [p for p in folder.rglob("*") if p.is_file()]
    assert files
    dicoms = 0
    for path in files:
        content = path.read_bytes()
        for keyword, value in IDENTIFIERS.items():
            assert value.encode() not in content, f"{path.name} holds {keyword} {value!r}"
        assert PRIVATE_VALUE.encode() not in content
        if path.suffix == ".dcm":
            dicoms += 1
            ds = pydicom.dcmread(path)
            assert "PatientSex" not in ds and "PatientName" not in ds and not any(e.tag.is_private for e in ds)
            assert ds.PatientIdentityRemoved == "YES"
            assert float(ds.DistanceSourceToDetector) == 1000.0 and [float(v) for v in ds.ImagerPixelSpacing] == [
                0.305,
                0.305,
            ]
    return dicoms


def test_every_copy_path_drops_identifiers(identified_cases: Path, tmp_path: Path) -> None:
    expert = load_case(identified_cases / "rep2-pos1")
    borrowing = load_case(identified_cases / "rep2-pos2")
    # trainee copies: sharing the calibration (a sibling), carrying it, and of a case that borrows one
    sibling = trainee_copy(expert.folder, identified_cases / "rep2-pos1-trainee")
    assert _assert_clean(sibling.folder) == 2
    own = trainee_copy(expert.folder, tmp_path / "own-trainee", share_calibration=False)
    assert _assert_clean(own.folder) == 4
    borrowed = trainee_copy(borrowing.folder, identified_cases / "rep2-pos2-trainee")
    assert _assert_clean(borrowed.folder) == 2
    # the viewer's save (write_case_copy, PlannerViewer.save_case) and upload (case_with_calibration_image)
    saved = write_case_copy(borrowing, tmp_path / "saved", joint_angles_deg=(1.0, 2.0, 3.0, 4.0, 5.0))
    assert _assert_clean(saved.folder) == 4  # the borrowed calibration images are copied too
    uploaded = case_with_calibration_image(expert, "0deg", np.full((1024, 1280), 90, np.uint8), tmp_path / "uploaded")
    assert _assert_clean(uploaded.folder) == 3
    # pixels are the original's, bit for bit
    for view in expert.views:
        assert np.array_equal(own.load_image(view.name, "target"), expert.load_image(view.name, "target"))
        assert np.array_equal(saved.load_image(view.name, "calibration"), expert.load_image(view.name, "calibration"))
    # fresh UIDs, not the original's
    original = pydicom.dcmread(expert.image_path("0deg", "target"))
    copied = pydicom.dcmread(own.image_path("0deg", "target"))
    assert copied.SOPInstanceUID != original.SOPInstanceUID and copied.SOPClassUID == original.SOPClassUID


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")


def test_raster_metadata_is_dropped_pixels_kept(tmp_path: Path) -> None:
    image = (np.arange(64 * 48) % 251).astype(np.uint8).reshape(48, 64)
    png = cv2.imencode(".png", image)[1].tobytes()
    text = _png_chunk(b"tEXt", b"Patient\x00Doe^Jane^Marie") + _png_chunk(
        b"iTXt", b"Institution\x00\x00\x00\x00\x00Tygerberg Hospital"
    )
    (tmp_path / "a.png").write_bytes(png[:33] + text + png[33:])  # after IHDR
    jpeg = cv2.imencode(".jpg", image)[1].tobytes()
    (tmp_path / "a.jpg").write_bytes(jpeg[:2] + b"\xff\xfe\x00\x10Doe^Jane^Marie" + jpeg[2:])  # a COM segment
    for name in ("a.png", "a.jpg"):
        assert b"Doe^Jane^Marie" in (tmp_path / name).read_bytes()
        copy_without_identifiers(tmp_path / name, tmp_path / f"copy-{name}")
        content = (tmp_path / f"copy-{name}").read_bytes()
        assert b"Doe^Jane^Marie" not in content and b"Tygerberg" not in content
        assert np.array_equal(read_image(tmp_path / f"copy-{name}"), read_image(tmp_path / name))

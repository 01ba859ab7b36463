"""Images: every supported format reads back grey with its bit depth; DICOM import is anonymous."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.io.images import import_image, read_dicom, read_image, write_image

RNG = np.random.default_rng(7)
GREY8 = RNG.integers(0, 256, (40, 56), dtype=np.uint8)
GREY16 = RNG.integers(0, 65536, (40, 56), dtype=np.uint16)


@pytest.mark.parametrize("suffix", [".png", ".bmp", ".tif"])
def test_lossless_8_bit_round_trip(tmp_path: Path, suffix: str) -> None:
    write_image(tmp_path / f"a{suffix}", GREY8)
    image = read_image(tmp_path / f"a{suffix}")
    assert image.dtype == np.uint8 and np.array_equal(image, GREY8)


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_16_bit_keeps_depth(tmp_path: Path, suffix: str) -> None:
    write_image(tmp_path / f"a{suffix}", GREY16)
    image = read_image(tmp_path / f"a{suffix}")
    assert image.dtype == np.uint16 and np.array_equal(image, GREY16)


def test_jpeg_is_close(tmp_path: Path) -> None:
    smooth = cv2.GaussianBlur(GREY8, (9, 9), 3)
    write_image(tmp_path / "a.jpg", smooth)
    image = read_image(tmp_path / "a.jpg")
    assert image.shape == smooth.shape and np.abs(image.astype(int) - smooth).max() <= 6


def test_colour_capture_becomes_grey(tmp_path: Path) -> None:
    bgr = np.dstack([GREY8, GREY8 // 2, 255 - GREY8])
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    expected = np.round(0.114 * bgr[..., 0] + 0.587 * bgr[..., 1] + 0.299 * bgr[..., 2])
    image = read_image(tmp_path / "c.png")
    assert image.shape == GREY8.shape and np.abs(image - expected).max() <= 1


def test_bad_files_have_specific_messages(tmp_path: Path) -> None:
    with pytest.raises(PlannerError, match="not found"):
        read_image(tmp_path / "none.png")
    (tmp_path / "x.png").write_bytes(b"garbage")
    with pytest.raises(PlannerError, match="not a readable PNG"):
        read_image(tmp_path / "x.png")
    (tmp_path / "x.gif").write_bytes(b"GIF89a")
    with pytest.raises(PlannerError, match="unsupported image type"):
        read_image(tmp_path / "x.gif")


def _dicom(path: Path, pixels: np.ndarray, sop: str, photometric: str = "MONOCHROME2") -> None:
    pydicom = pytest.importorskip("pydicom")
    from pydicom.dataset import FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = pydicom.Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = sop, meta.MediaStorageSOPInstanceUID
    ds.Modality = "XA"
    ds.PatientName, ds.PatientID, ds.PatientBirthDate = "Doe^Jane", "ID-123456", "19700101"
    ds.InstitutionName, ds.ReferringPhysicianName = "Tygerberg Hospital", "Dr^Who"
    ds.Rows, ds.Columns = pixels.shape
    ds.SamplesPerPixel, ds.PhotometricInterpretation, ds.PixelRepresentation = 1, photometric, 0
    ds.BitsAllocated = ds.BitsStored = 8 * pixels.dtype.itemsize
    ds.HighBit = ds.BitsStored - 1
    ds.DistanceSourceToDetector = 1000.0
    ds.ImagerPixelSpacing = [0.305, 0.305]
    ds.PixelData = pixels.tobytes()
    ds.save_as(path, enforce_file_format=True)


XA = "1.2.840.10008.5.1.4.1.1.12.1"


@pytest.mark.parametrize("pixels", [GREY8, GREY16], ids=["8bit", "16bit"])
def test_dicom_xa_reads_with_depth(tmp_path: Path, pixels: np.ndarray) -> None:
    _dicom(tmp_path / "a.dcm", pixels, XA)
    image, tags = read_dicom(tmp_path / "a.dcm")
    assert image.dtype == pixels.dtype and np.array_equal(image, pixels)
    assert tags["DistanceSourceToDetector"] == 1000.0 and tags["ImagerPixelSpacing"] == [0.305, 0.305]


def test_dicom_monochrome1_is_inverted(tmp_path: Path) -> None:
    _dicom(tmp_path / "a.dcm", GREY8, "1.2.840.10008.5.1.4.1.1.7", "MONOCHROME1")
    assert np.array_equal(read_image(tmp_path / "a.dcm"), 255 - GREY8)


def test_dicom_of_another_kind_is_refused(tmp_path: Path) -> None:
    _dicom(tmp_path / "ct.dcm", GREY8, "1.2.840.10008.5.1.4.1.1.2")  # CT image storage
    with pytest.raises(PlannerError, match="not an X-ray angiographic, RF or secondary-capture"):
        read_image(tmp_path / "ct.dcm")


def test_dicom_import_keeps_no_patient_data(tmp_path: Path) -> None:
    _dicom(tmp_path / "a.dcm", GREY16, XA)
    tags = import_image(tmp_path / "a.dcm", tmp_path / "case_img.png")
    assert np.array_equal(read_image(tmp_path / "case_img.png"), GREY16)
    written = (tmp_path / "case_img.png").read_bytes() + repr(tags).encode()
    for secret in (b"Doe", b"ID-123456", b"19700101", b"Tygerberg", b"Who"):
        assert secret not in written
    assert set(tags) <= {
        "Modality",
        "SOPClassUID",
        "Rows",
        "Columns",
        "BitsStored",
        "PhotometricInterpretation",
        "ImagerPixelSpacing",
        "DistanceSourceToDetector",
    }


def test_image_bytes_raster_and_dicom(tmp_path: Path) -> None:
    from planner3d.io.images import read_image_bytes

    ok, png = cv2.imencode(".png", GREY16)
    image, tags = read_image_bytes(png.tobytes(), "upload.png")
    assert image.dtype == np.uint16 and np.array_equal(image, GREY16) and tags == {}
    _dicom(tmp_path / "a.dcm", GREY8, XA)
    image, tags = read_image_bytes((tmp_path / "a.dcm").read_bytes(), "IM0001")  # no suffix: the preamble says DICOM
    assert np.array_equal(image, GREY8) and tags["Modality"] == "XA"
    with pytest.raises(PlannerError, match="upload.bin: not a readable image"):
        read_image_bytes(b"nonsense", "upload.bin")

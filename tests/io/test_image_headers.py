"""The size every image format claims is read from its header and checked before decoding (issue 20.3)."""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.io.image_headers import claimed_size
from planner3d.io.images import image_size, read_image

IMAGE = (np.arange(37 * 53) % 251).astype(np.uint8).reshape(37, 53)


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".bmp", ".tif"])
def test_the_header_gives_the_size_opencv_decodes(suffix: str) -> None:
    ok, data = cv2.imencode(suffix, IMAGE)
    assert ok and claimed_size(data.tobytes()) == (53, 37)


def _claim_16000(suffix: str, data: bytes) -> bytes:
    data = bytearray(data)
    if suffix == ".png":
        struct.pack_into(">II", data, 16, 16000, 16000)
    elif suffix == ".bmp":
        struct.pack_into("<ii", data, 18, 16000, 16000)
    elif suffix == ".jpg":
        at = next(i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] in (0xC0, 0xC2))
        struct.pack_into(">HH", data, at + 5, 16000, 16000)
    else:
        order = "<" if data[:2] == b"II" else ">"
        (offset,) = struct.unpack_from(order + "I", data, 4)
        (count,) = struct.unpack_from(order + "H", data, offset)
        for k in range(count):
            tag, kind, _ = struct.unpack_from(order + "HHI", data, offset + 2 + 12 * k)
            if tag in (256, 257):
                struct.pack_into(order + ("H" if kind == 3 else "I"), data, offset + 2 + 12 * k + 8, 16000)
    return bytes(data)


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".bmp", ".tif"])
def test_a_header_claiming_256_mpx_is_refused_before_decoding(tmp_path: Path, suffix: str) -> None:
    ok, data = cv2.imencode(suffix, IMAGE)
    path = tmp_path / f"bomb{suffix}"
    path.write_bytes(_claim_16000(suffix, data.tobytes()))
    with pytest.raises(PlannerError, match=r"bomb.*16000x16000 image is larger than"):
        read_image(path)


def test_a_dicom_claiming_256_mpx_is_refused_before_its_pixels_are_decoded(tmp_path: Path) -> None:
    pydicom = pytest.importorskip("pydicom")
    from pydicom.dataset import FileDataset, FileMetaDataset

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.12.1"
    meta.MediaStorageSOPInstanceUID = pydicom.uid.generate_uid()
    meta.TransferSyntaxUID = pydicom.uid.ExplicitVRLittleEndian
    path = tmp_path / "bomb.dcm"
    ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.Rows = ds.Columns = 16384
    ds.SamplesPerPixel, ds.BitsAllocated, ds.BitsStored, ds.HighBit = 1, 8, 8, 7
    ds.PhotometricInterpretation, ds.PixelRepresentation = "MONOCHROME2", 0
    ds.PixelData = bytes(1024)
    ds.save_as(path, enforce_file_format=True)
    for read in (read_image, image_size):
        with pytest.raises(PlannerError, match=r"bomb.dcm: DICOM header claims 1 frame\(s\) of 16384x16384"):
            read(path)


def test_a_truncated_png_is_refused_without_decoder_noise(tmp_path: Path, capfd) -> None:
    ok, data = cv2.imencode(".png", IMAGE)
    path = tmp_path / "cut.png"
    path.write_bytes(data.tobytes()[: len(data) // 2])
    with pytest.raises(PlannerError, match=r"cut.png: .*truncated \(no IEND chunk"):
        read_image(path)
    assert "libpng" not in capfd.readouterr().err


def test_image_size_reads_only_the_header(tmp_path: Path) -> None:
    path = tmp_path / "a.png"
    cv2.imwrite(str(path), IMAGE)
    assert image_size(path) == (53, 37)

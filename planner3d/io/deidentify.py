"""Copies of case files that never carry patient identifiers (a trainee copy, a viewer save, an upload).

An image file can hold identifiers besides its pixels: a DICOM object's patient, study, operator
and institution elements (and private tags), a PNG's text chunks, a JPEG's EXIF/comment
segments, a TIFF's tags. Every copy the planner makes goes through ``copy_without_identifiers``:

- DICOM is written anew from its decoded pixels (grey, MONOCHROME2, first frame, uncompressed)
  and an allow-list of geometry and technique elements (``DICOM_COPY_KEYWORDS``); the SOP
  class is kept, every UID is generated fresh, and ``PatientIdentityRemoved`` says YES;
- PNG keeps only the chunks that make the pixels (IHDR, PLTE, tRNS, gAMA, sBIT, IDAT, IEND);
- JPEG drops its APP1…APP15 and COM segments (the JFIF APP0 and the coded data stay, bit-exact);
- TIFF is decoded and written again (lossless), BMP (no metadata) and other files are copied.
"""

from __future__ import annotations

import copy
import io
from pathlib import Path

from planner3d.errors import PlannerError
from planner3d.io.images import (
    DICOM_SOP_CLASSES,
    DICOM_SUFFIXES,
    DICOM_TECHNICAL_KEYWORDS,
    _pydicom,
    read_dicom,
    read_image_bytes,
    write_bytes_atomic,
    write_image,
)
from planner3d.safe_files import read_bytes

#: Elements a copied DICOM keeps (besides those describing its new pixels): geometry and technique.
DICOM_COPY_KEYWORDS = tuple(
    k for k in DICOM_TECHNICAL_KEYWORDS if k not in ("Rows", "Columns", "BitsStored", "PhotometricInterpretation")
) + (
    "EstimatedRadiographicMagnificationFactor",
    "IntensifierSize",
    "FieldOfViewShape",
    "FieldOfViewDimensions",
    "FieldOfViewOrigin",
    "FieldOfViewRotation",
    "FieldOfViewHorizontalFlip",
    "PositionerType",
)
#: PNG chunks kept in a copy (the rest may hold text, dates, EXIF).
PNG_KEPT_CHUNKS = (b"IHDR", b"PLTE", b"tRNS", b"gAMA", b"sBIT", b"IDAT", b"IEND")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def copy_without_identifiers(source: str | Path, destination: str | Path) -> None:
    """Copy one file of a case to ``destination`` (atomically), images without identifiers (module docstring).

    Raises:
        PlannerError: the source is not a readable regular file, an image does not decode,
            pydicom is missing for a DICOM file.
    """
    source, destination = Path(source), Path(destination)
    content = read_bytes(source, "image")
    suffix = source.suffix.lower()
    if suffix in DICOM_SUFFIXES or content[128:132] == b"DICM":
        content = dicom_without_identifiers(content, str(source))
    elif content.startswith(_PNG_SIGNATURE):
        content = png_without_metadata(content, str(source))
    elif content.startswith(b"\xff\xd8"):
        content = jpeg_without_metadata(content, str(source))
    elif content[:4] in (b"II*\x00", b"MM\x00*"):
        write_image(destination, read_image_bytes(content, str(source))[0])
        return
    write_bytes_atomic(destination, content)


def png_without_metadata(content: bytes, name: str) -> bytes:
    """A PNG file's bytes with only the chunks of ``PNG_KEPT_CHUNKS`` (pixels unchanged)."""
    out, at = [_PNG_SIGNATURE], len(_PNG_SIGNATURE)
    while at + 12 <= len(content):
        length = int.from_bytes(content[at : at + 4], "big")
        kind = content[at + 4 : at + 8]
        end = at + 12 + length
        if end > len(content):
            raise PlannerError(f"{name}: truncated PNG chunk {kind!r}")
        if kind in PNG_KEPT_CHUNKS:
            out.append(content[at:end])
        at = end
        if kind == b"IEND":
            return b"".join(out)
    raise PlannerError(f"{name}: PNG without an IEND chunk (truncated?)")


def jpeg_without_metadata(content: bytes, name: str) -> bytes:
    """A JPEG file's bytes without its APP1…APP15 and COM segments (coded data unchanged)."""
    out, at = [content[:2]], 2
    while at + 4 <= len(content):
        if content[at] != 0xFF:
            raise PlannerError(f"{name}: not a JPEG segment at byte {at}")
        marker = content[at + 1]
        if marker == 0xDA:  # start of scan: the rest is coded data
            out.append(content[at:])
            return b"".join(out)
        length = int.from_bytes(content[at + 2 : at + 4], "big")
        segment = content[at : at + 2 + length]
        if not (0xE1 <= marker <= 0xEF or marker == 0xFE):
            out.append(segment)
        at += 2 + length
    raise PlannerError(f"{name}: JPEG without image data (truncated?)")


def dicom_without_identifiers(content: bytes, name: str) -> bytes:
    """A new DICOM file from a DICOM file's pixels and geometry tags only (module docstring).

    Args:
        content: the DICOM file (an X-ray image ``read_dicom`` accepts).
        name: for messages.

    Returns:
        the bytes of the new file (Explicit VR Little Endian, one grey frame).
    """
    pydicom = _pydicom()
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import PYDICOM_IMPLEMENTATION_UID, ExplicitVRLittleEndian, generate_uid

    image, _ = read_dicom(io.BytesIO(content), name)
    original = pydicom.dcmread(io.BytesIO(content), stop_before_pixels=True)
    sop = str(original.SOPClassUID)
    if "colour" in DICOM_SOP_CLASSES[sop]:
        sop = "1.2.840.10008.5.1.4.1.1.7"  # now grey: a plain secondary capture
    ds = Dataset()
    for keyword in DICOM_COPY_KEYWORDS:
        if keyword in original and keyword != "SOPClassUID":
            ds.add(copy.deepcopy(original.data_element(keyword)))
    bits = 8 if image.dtype.itemsize == 1 else 16
    stored = min(int(original.get("BitsStored", bits) or bits), bits)
    ds.SOPClassUID = sop
    ds.SOPInstanceUID, ds.StudyInstanceUID, ds.SeriesInstanceUID = generate_uid(), generate_uid(), generate_uid()
    ds.PatientIdentityRemoved = "YES"
    ds.DeidentificationMethod = "planner3d: pixels and geometry tags only"
    ds.Rows, ds.Columns = image.shape
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = bits, stored, stored - 1, 0
    ds.PixelData = image.tobytes()
    ds["PixelData"].VR = "OB" if bits == 8 else "OW"
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID = sop, ds.SOPInstanceUID
    meta.TransferSyntaxUID, meta.ImplementationClassUID = ExplicitVRLittleEndian, PYDICOM_IMPLEMENTATION_UID
    ds.file_meta = meta
    buffer = io.BytesIO()
    try:
        ds.save_as(buffer, enforce_file_format=True)
    except TypeError:  # pydicom 2
        ds.is_little_endian, ds.is_implicit_VR = True, False
        ds.save_as(buffer, write_like_original=False)
    return buffer.getvalue()

"""C-arm images: reading and writing the grey images a recorded case carries.

Images come off the C-arm on a USB stick as 8-bit screen captures (PNG, JPEG, BMP, TIFF) or as
DICOM objects (X-ray angiographic, X-ray radiofluoroscopic, secondary capture); a 16-bit TIFF or
PNG export also occurs (hardware README, "C-arm"). Everything is returned as one grey array,
shape (H, W), ``uint8`` or ``uint16``, with the stored bit depth kept. A colour capture becomes
grey (ITU-R BT.601 weights, as OpenCV's ``COLOR_BGR2GRAY``).

DICOM needs the optional ``pydicom`` dependency (``pip install 'planner3d[dicom]'``). Importing a
DICOM image into a case (``import_image``) writes the pixels as PNG and keeps only an allow-list of
technical tags (``dicom_technical_tags``): no patient, study, operator or institution data.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.io.image_headers import claimed_size, truncation
from planner3d.safe_files import read_bytes

#: Suffixes read through OpenCV (lower case).
RASTER_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: Suffixes read through pydicom.
DICOM_SUFFIXES = (".dcm", ".dicom")
#: SOP classes accepted from DICOM: X-ray angiographic, X-ray RF, secondary capture (incl. multi-frame grey).
DICOM_SOP_CLASSES = {
    "1.2.840.10008.5.1.4.1.1.12.1": "X-ray angiographic image",
    "1.2.840.10008.5.1.4.1.1.12.2": "X-ray radiofluoroscopic image",
    "1.2.840.10008.5.1.4.1.1.7": "secondary capture image",
    "1.2.840.10008.5.1.4.1.1.7.2": "multi-frame grayscale byte secondary capture image",
    "1.2.840.10008.5.1.4.1.1.7.3": "multi-frame grayscale word secondary capture image",
    "1.2.840.10008.5.1.4.1.1.7.4": "multi-frame true colour secondary capture image",
}
#: DICOM keywords copied on import: geometry and acquisition technique only, nothing identifying.
DICOM_TECHNICAL_KEYWORDS = (
    "Modality",
    "SOPClassUID",
    "Rows",
    "Columns",
    "BitsStored",
    "PhotometricInterpretation",
    "ImagerPixelSpacing",
    "PixelSpacing",
    "DistanceSourceToDetector",
    "DistanceSourceToPatient",
    "PositionerPrimaryAngle",
    "PositionerSecondaryAngle",
    "KVP",
    "XRayTubeCurrent",
    "ExposureTime",
)

GreyImage = npt.NDArray[np.uint8] | npt.NDArray[np.uint16]
#: Most pixels decoded from one image (a small PNG can claim a huge size: refused before decoding).
MAX_PIXELS = 1 << 26


def is_dicom_path(path: str | Path) -> bool:
    """True for ``.dcm``/``.dicom`` files or a file that starts with the DICOM preamble tag ``DICM``."""
    path = Path(path)
    if path.suffix.lower() in DICOM_SUFFIXES:
        return True
    if path.suffix.lower() in RASTER_SUFFIXES:
        return False
    try:
        head = read_bytes(path, "image", limit=132)  # a FIFO or device is refused, never waited on
    except PlannerError:
        return False
    return len(head) == 132 and head[128:] == b"DICM"


def read_image(path: str | Path) -> GreyImage:
    """Read one grey image.

    Args:
        path: a PNG, JPEG, BMP, TIFF or DICOM file.

    Returns:
        shape (H, W), ``uint8`` or ``uint16`` (the stored depth); colour captures made grey.

    Raises:
        PlannerError: missing or unreadable file, unsupported format or depth, pydicom absent.
    """
    path = Path(path)
    content = read_bytes(path, "image")  # a regular file within the size cap, read once
    suffix = path.suffix.lower()
    if suffix in DICOM_SUFFIXES or (suffix not in RASTER_SUFFIXES and content[128:132] == b"DICM"):
        return read_dicom(io.BytesIO(content), str(path))[0]
    if suffix not in RASTER_SUFFIXES:
        raise PlannerError(
            f"{path}: unsupported image type {path.suffix!r} "
            f"(expected one of {', '.join(RASTER_SUFFIXES + DICOM_SUFFIXES)})"
        )
    return _decode_raster(content, str(path), f"not a readable {suffix.lstrip('.').upper()} image")


def _decode_raster(content: bytes, name: str, failure: str) -> GreyImage:
    """OpenCV's decoding of an image file's bytes, grey; PlannerError ``name: failure`` if it cannot.

    The size every header claims is checked before decoding (``MAX_PIXELS``), and a visibly
    truncated PNG or JPEG is refused before the decoder complains on stderr."""
    check_claimed_size(content, name)
    cut = truncation(content)
    if cut is not None:
        raise PlannerError(f"{name}: {failure} ({cut})")
    try:
        image = cv2.imdecode(np.frombuffer(content, np.uint8), cv2.IMREAD_UNCHANGED) if content else None
    except cv2.error:
        image = None
    if image is None:
        raise PlannerError(f"{name}: {failure}")
    return to_grey(image, name)


def check_claimed_size(content: bytes, name: str) -> tuple[int, int] | None:
    """The (width, height) a raster file's header claims, refused beyond ``MAX_PIXELS`` or unreadable."""
    try:
        size = claimed_size(content)
    except ValueError as exc:
        raise PlannerError(f"{name}: not a readable image ({exc})") from None
    if size is not None and size[0] * size[1] > MAX_PIXELS:
        raise PlannerError(f"{name}: a {size[0]}x{size[1]} image is larger than the {MAX_PIXELS} pixels accepted")
    return size


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) px of an image file from its header (nothing decoded but a DICOM's header).

    Raises:
        PlannerError: as ``read_image`` for a file that is not an image.
    """
    path = Path(path)
    content = read_bytes(path, "image")
    if path.suffix.lower() in DICOM_SUFFIXES or content[128:132] == b"DICM":
        ds = _dicom_header(io.BytesIO(content), str(path), stop_before_pixels=True)
        return _dicom_size(ds, str(path))[:2]
    size = check_claimed_size(content, str(path))
    if size is None:
        image = read_image(path)
        return image.shape[1], image.shape[0]
    return size


def to_grey(image: np.ndarray, source: str = "image") -> GreyImage:
    """Make an OpenCV-decoded array grey, keeping 8 or 16 bit.

    Args:
        image: shape (H, W), (H, W, 3) BGR or (H, W, 4) BGRA, uint8 or uint16.
        source: a name for messages.

    Returns:
        shape (H, W), same dtype.
    """
    if image.dtype not in (np.uint8, np.uint16):
        raise PlannerError(f"{source}: unsupported pixel type {image.dtype} (expected 8 or 16 bit grey or colour)")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        image = cv2.cvtColor(image, code)
    if image.ndim != 2 or image.size == 0:
        raise PlannerError(f"{source}: expected a 2-D grey or colour image, got shape {image.shape}")
    return np.ascontiguousarray(image)


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write a grey image atomically (temporary file in the same folder, then ``os.replace``).

    Args:
        path: target file; the suffix picks the format (PNG, BMP, TIFF: lossless; JPEG: quality 95).
        image: shape (H, W), uint8 or uint16 (16 bit only for PNG and TIFF).
    """
    path = Path(path)
    image = np.asarray(image)
    suffix = path.suffix.lower()
    if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
        raise PlannerError(f"{path}: can only write (H, W) uint8/uint16 grey images, got {image.shape} {image.dtype}")
    if suffix not in RASTER_SUFFIXES:
        raise PlannerError(f"{path}: cannot write {suffix!r} images (expected {', '.join(RASTER_SUFFIXES)})")
    if image.dtype == np.uint16 and suffix not in (".png", ".tif", ".tiff"):
        raise PlannerError(f"{path}: 16-bit images can only be written as PNG or TIFF")
    params = [cv2.IMWRITE_PNG_COMPRESSION, 6] if suffix == ".png" else []  # 9 is much slower for a few % less
    if suffix in (".jpg", ".jpeg"):
        params = [cv2.IMWRITE_JPEG_QUALITY, 95]
    ok, encoded = cv2.imencode(suffix, image, params)
    if not ok:
        raise PlannerError(f"{path}: OpenCV could not encode the image")
    write_bytes_atomic(path, encoded.tobytes())


def current_umask() -> int:
    """The process's file-creation mask (read by setting it and putting it back)."""
    mask = os.umask(0o077)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: str | Path, data: bytes, mode: int | None = None) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``.

    The file gets ``mode``, by default the user's usual one (0666 less the umask).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~current_umask() if mode is None else mode)  # mkstemp alone makes 0600
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _pydicom():
    try:
        import pydicom
    except ImportError:
        raise PlannerError(
            "reading DICOM needs the optional dependency pydicom: pip install 'planner3d[dicom]'"
        ) from None
    return pydicom


def read_image_bytes(content: bytes, name: str) -> tuple[GreyImage, dict]:
    """An image file's bytes (an upload, a USB-stick file) as a grey image and its technical tags.

    Args:
        content: the whole file.
        name: its name (the suffix picks the format; a DICOM preamble is recognised without one).

    Returns:
        (image (H, W) uint8/uint16, tags): tags as ``dicom_technical_tags`` for DICOM, else ``{}``.
    """
    suffix = Path(name).suffix.lower()
    if suffix in DICOM_SUFFIXES or (suffix not in RASTER_SUFFIXES and content[128:132] == b"DICM"):
        return read_dicom(io.BytesIO(content), name)
    return _decode_raster(content, name, "not a readable image (PNG, JPEG, BMP, TIFF or DICOM expected)"), {}


def read_dicom(source, name: str | None = None) -> tuple[GreyImage, dict]:
    """Read a DICOM X-ray image (XA, RF or secondary capture) and its technical tags.

    Args:
        source: the DICOM file (a path or a binary file object).
        name: what to call it in messages (default: the path).

    Returns:
        (image, tags): image shape (H, W) uint8 or uint16 (first frame of a multi-frame object,
        MONOCHROME1 inverted to MONOCHROME2, colour made grey); tags from ``dicom_technical_tags``.

    Raises:
        PlannerError: pydicom missing, unreadable file, an SOP class that is not an X-ray image or
            secondary capture, compressed pixel data without a decoder, unsupported depth.
    """
    pydicom = _pydicom()
    label = name or (str(source) if isinstance(source, (str, Path)) else "DICOM data")
    if isinstance(source, (str, Path)):
        source = io.BytesIO(read_bytes(source, "image"))
    ds = _dicom_header(source, label)
    _dicom_size(ds, label)  # refused before the (possibly compressed) pixel data is decoded
    try:
        pixels = ds.pixel_array
    except Exception as exc:
        raise PlannerError(f"{label}: cannot decode the DICOM pixel data ({exc})") from None
    try:
        return _dicom_grey(ds, pixels, label, pydicom), dicom_technical_tags(ds)
    except PlannerError:
        raise
    except Exception as exc:  # a malformed header element (frames, bits, photometric...)
        raise PlannerError(f"{label}: unusable DICOM header ({type(exc).__name__}: {exc})") from None


def _dicom_header(source, label: str, stop_before_pixels: bool = False):
    """A DICOM dataset of an X-ray SOP class (its pixel data not decoded yet)."""
    pydicom = _pydicom()
    try:
        ds = pydicom.dcmread(source, stop_before_pixels=stop_before_pixels)
    except Exception as exc:  # pydicom raises several unrelated types for a bad file
        raise PlannerError(f"{label}: not a readable DICOM file ({exc})") from None
    try:
        sop = str(ds.get("SOPClassUID", ""))
    except Exception as exc:
        raise PlannerError(f"{label}: unusable DICOM header ({exc})") from None
    if sop not in DICOM_SOP_CLASSES:
        raise PlannerError(
            f"{label}: DICOM SOP class {sop or 'missing'} is not an X-ray angiographic, RF or secondary-capture image"
        )
    return ds


def _dicom_size(ds, label: str) -> tuple[int, int, int]:
    """(Columns, Rows, NumberOfFrames) of a DICOM header, refused beyond ``MAX_PIXELS`` in all."""
    try:
        width, height = int(ds.get("Columns", 0) or 0), int(ds.get("Rows", 0) or 0)
        frames = int(ds.get("NumberOfFrames", 1) or 1)
        samples = int(ds.get("SamplesPerPixel", 1) or 1)
    except Exception as exc:  # a malformed header element
        raise PlannerError(f"{label}: unusable DICOM header ({type(exc).__name__}: {exc})") from None
    if width <= 0 or height <= 0 or frames <= 0 or samples <= 0:
        raise PlannerError(f"{label}: DICOM header field Rows / Columns / NumberOfFrames is not a positive size")
    if width * height * frames * samples > MAX_PIXELS:
        raise PlannerError(
            f"{label}: DICOM header claims {frames} frame(s) of {width}x{height} px ({samples} sample(s) each), "
            f"more than the {MAX_PIXELS} pixels accepted"
        )
    return width, height, frames


def _dicom_grey(ds, pixels: np.ndarray, label: str, pydicom) -> GreyImage:
    """The first frame of decoded DICOM pixels as grey MONOCHROME2 (``read_dicom``)."""
    photometric = str(ds.get("PhotometricInterpretation", "MONOCHROME2"))
    frames = int(ds.get("NumberOfFrames", 1) or 1)
    is_colour = photometric in ("RGB", "YBR_FULL", "YBR_FULL_422")
    if frames > 1:
        pixels = pixels[0]
    if is_colour:
        if photometric != "RGB":
            pixels = pydicom.pixels.convert_color_space(pixels, photometric, "RGB")
        pixels = cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_RGB2GRAY)
    bits = int(ds.get("BitsStored", 8 * pixels.dtype.itemsize))
    if pixels.dtype.kind == "i":
        pixels = np.clip(pixels, 0, None)
    pixels = pixels.astype(np.uint8 if bits <= 8 else np.uint16)
    if photometric == "MONOCHROME1":  # white is zero: invert within the stored bits
        pixels = np.array((1 << min(bits, 16)) - 1).astype(pixels.dtype) - np.minimum(pixels, (1 << min(bits, 16)) - 1)
    return to_grey(pixels, label)


def dicom_technical_tags(ds) -> dict:
    """The allow-listed, non-identifying tags of a pydicom dataset as JSON-able values.

    Args:
        ds: a ``pydicom.Dataset``.

    Returns:
        {keyword: value} for each keyword of ``DICOM_TECHNICAL_KEYWORDS`` present (numbers, strings
        or lists of numbers).
    """
    tags = {}
    for keyword in DICOM_TECHNICAL_KEYWORDS:
        if keyword not in ds:
            continue
        value = ds.data_element(keyword).value
        if isinstance(value, (list, tuple)) or type(value).__name__ == "MultiValue":
            tags[keyword] = [float(v) for v in value]
        elif isinstance(value, (int, float)):
            tags[keyword] = value
        else:
            tags[keyword] = str(value)
    return tags


def import_image(source: str | Path, destination: str | Path) -> dict:
    """Bring a C-arm image into a case folder as a grey PNG (or TIFF), keeping the bit depth.

    A DICOM source is decoded and only its technical tags are returned; its patient, study and
    institution data are not written anywhere. A raster source is re-encoded grey.

    Args:
        source: the image from the C-arm (any format ``read_image`` reads).
        destination: the file to write inside the case folder (``.png`` or ``.tif``).

    Returns:
        the technical tags (DICOM) or ``{}`` (raster), for the case's records.
    """
    source = Path(source)
    if is_dicom_path(source):
        image, tags = read_dicom(source)
    else:
        image, tags = read_image(source), {}
    write_image(destination, image)
    return tags

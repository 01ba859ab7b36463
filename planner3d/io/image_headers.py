"""The pixel size an image file claims, read from its header before anything is decoded.

A small compressed file (a PNG, a deflate- or LZW-compressed TIFF, a JPEG) can claim a huge
image and decode to gigabytes: ``claimed_size`` reads only the header (PNG IHDR, JPEG SOFn, BMP
info header, every TIFF page's ImageWidth / ImageLength) so that ``io.images`` can refuse it
first. ``truncation`` says when a PNG or JPEG visibly ends early (no IEND chunk / no EOI
marker): refused by the planner with its own message instead of a decoder's stderr lines.
"""

from __future__ import annotations

import struct

#: TIFF pages looked at (a file may chain many; OpenCV decodes the first).
MAX_TIFF_PAGES = 64
_PNG = b"\x89PNG\r\n\x1a\n"


def claimed_size(content: bytes) -> tuple[int, int] | None:
    """(width, height) px the header claims (the largest page of a TIFF), or None if unknown.

    Raises:
        ValueError: a header that cannot be read (truncated, inconsistent), with the reason.
    """
    if content[:8] == _PNG:
        if len(content) < 24 or content[12:16] != b"IHDR":
            raise ValueError("PNG without its IHDR header")
        return int.from_bytes(content[16:20], "big"), int.from_bytes(content[20:24], "big")
    if content[:2] == b"\xff\xd8":
        return _jpeg_size(content)
    if content[:2] == b"BM":
        if len(content) < 26:
            raise ValueError("BMP header truncated")
        if int.from_bytes(content[14:18], "little") == 12:  # OS/2 BITMAPCOREHEADER
            return int.from_bytes(content[18:20], "little"), int.from_bytes(content[20:22], "little")
        width, height = struct.unpack_from("<ii", content, 18)
        return abs(width), abs(height)
    if content[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff_size(content)
    return None


def truncation(content: bytes) -> str | None:
    """Why a PNG or JPEG file is visibly cut short, or None."""
    if content[:8] == _PNG and b"IEND" not in content[-64:]:
        return "the PNG file is truncated (no IEND chunk at its end)"
    if content[:2] == b"\xff\xd8" and b"\xff\xd9" not in content[-4096:]:
        return "the JPEG file is truncated (no end-of-image marker)"
    return None


def _jpeg_size(content: bytes) -> tuple[int, int]:
    i = 2
    while i + 4 <= len(content):
        if content[i] != 0xFF:
            raise ValueError(f"JPEG marker expected at byte {i}")
        marker = content[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # stand-alone markers
            i += 2
            continue
        length = int.from_bytes(content[i + 2 : i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # SOFn
            if i + 9 > len(content):
                break
            height, width = int.from_bytes(content[i + 5 : i + 7], "big"), int.from_bytes(content[i + 7 : i + 9], "big")
            return width, height
        if marker == 0xDA or length < 2:  # start of scan before any frame header
            break
        i += 2 + length
    raise ValueError("JPEG without a frame header (SOF) before its data")


def _tiff_size(content: bytes) -> tuple[int, int]:
    order = "<" if content[:2] == b"II" else ">"
    if len(content) < 8:
        raise ValueError("TIFF header truncated")
    (offset,) = struct.unpack_from(order + "I", content, 4)
    largest, seen = None, set()
    for _ in range(MAX_TIFF_PAGES):
        if offset == 0:
            break
        if offset in seen or offset + 2 > len(content):
            raise ValueError(f"TIFF page directory at byte {offset} is outside the file or loops")
        seen.add(offset)
        (count,) = struct.unpack_from(order + "H", content, offset)
        if offset + 2 + 12 * count + 4 > len(content):
            raise ValueError(f"TIFF page directory at byte {offset} is truncated")
        size = {}
        for k in range(count):
            tag, kind, n = struct.unpack_from(order + "HHI", content, offset + 2 + 12 * k)
            if tag in (256, 257) and n == 1 and kind in (3, 4):  # ImageWidth, ImageLength: SHORT or LONG
                fmt = "H" if kind == 3 else "I"
                (size[tag],) = struct.unpack_from(order + fmt, content, offset + 2 + 12 * k + 8)
        if 256 not in size or 257 not in size:
            raise ValueError("TIFF page without ImageWidth / ImageLength")
        if largest is None or size[256] * size[257] > largest[0] * largest[1]:
            largest = (size[256], size[257])
        (offset,) = struct.unpack_from(order + "I", content, offset + 2 + 12 * count)
    if largest is None:
        raise ValueError("TIFF without a page")
    return largest

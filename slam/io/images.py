"""Image files as the readers decode them: grey conversion, the header check that refuses an
image declaring more than ``MAX_IMAGE_PIXELS`` before it is decoded (PNG, JPEG, BMP, PNM, TIFF),
the detection of a JPEG cut short, and reading a frame's image with a warning instead of an error.
Importing this module sets OpenCV's own bound on a decoded image (``OPENCV_IO_MAX_IMAGE_PIXELS``),
which OpenCV reads when ``cv2`` is loaded: the readers' modules import this one before ``cv2``.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

# OpenCV's own bound on a decoded image, read when cv2 is loaded: a second line of defence for
# the formats whose header check_image_header does not read (WebP, JPEG 2000, ...).  The value is
# MAX_IMAGE_PIXELS below; a bound the user set stays.
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(1 << 26))

import cv2
import numpy as np

from slam.errors import SequenceError

log = logging.getLogger("slam.io")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff")

#: The largest image a reader accepts, in pixels and per side (:func:`check_image_header`); a
#: calibration's image size is held to the same bound.
MAX_IMAGE_PIXELS = 1 << 26
MAX_IMAGE_SIDE = 32768


def to_grey(image: np.ndarray) -> np.ndarray:
    """uint8 grey image of a grey, BGR(A) or 16-bit image."""
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    return np.ascontiguousarray(image, dtype=np.uint8)


CUT_SHORT = "JPEG file cut short (no end-of-image marker)"


def jpeg_cut_short(data: bytes) -> bool:
    """Whether ``data`` is a JPEG file cut short (a copy or a recording that stopped mid-write).

    libjpeg decodes such a file into an image whose missing part is grey, and says so only on
    stderr.  The header segments are walked by their lengths to the start of the scan (so that an
    EXIF thumbnail's own end marker is not taken for the image's); after it, the end-of-image
    marker FF D9 must follow, as it cannot occur inside entropy-coded data (an FF byte there is
    followed by 00 or a restart marker D0-D7).  Bytes after the marker, which some cameras
    append (a motion photo's video), are allowed.  Data that is not a JPEG is not cut short.
    """
    if data[:2] != b"\xff\xd8":
        return False
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return True  # lost in the header: not a well-formed JPEG
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0xD9:
            return False  # an image with no scan ends here
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker == 0xDA:  # start of scan: entropy-coded data (and any further scans) follow
            return data.find(b"\xff\xd9", i + 2 + length) < 0
        i += 2 + length
    return True


def declared_image_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` an image file's header declares, read without decoding it.

    PNG (the IHDR chunk), JPEG (the first start-of-frame segment, walked to by the segment
    lengths), BMP (the info header), binary and ASCII PNM (``P1``-``P6``) and TIFF (the first
    image directory's width and length tags); ``None`` for another format or a header too short
    or garbled to say (the decoder then refuses the file itself).
    """
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if len(data) >= 24 and data[12:16] == b"IHDR":
            return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return None
    if data[:2] == b"\xff\xd8":
        return _jpeg_size(data)
    if data[:2] == b"BM" and len(data) >= 26:
        width = int.from_bytes(data[18:22], "little", signed=True)
        height = int.from_bytes(data[22:26], "little", signed=True)  # negative: rows top-down
        return abs(width), abs(height)
    if len(data) >= 2 and data[:1] == b"P" and data[1:2] in b"123456":
        return _pnm_size(data)
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff_size(data)
    return None


# JPEG start-of-frame markers: C0-CF except C4 (DHT), C8 (reserved), CC (DAC)
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _JPEG_SOF:
            if i + 9 > len(data):
                return None
            return int.from_bytes(data[i + 7 : i + 9], "big"), int.from_bytes(data[i + 5 : i + 7], "big")
        if marker in (0xD9, 0xDA):  # end of image or start of scan before any frame header
            return None
        i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
    return None


def _pnm_size(data: bytes) -> tuple[int, int] | None:
    # header tokens after the magic number, '#' comments to the end of their line
    head = data[2:1024]
    tokens: list[bytes] = []
    for line in head.split(b"\n"):
        tokens += line.split(b"#", 1)[0].split()
        if len(tokens) >= 2:
            break
    if len(tokens) < 2 or not (tokens[0].isdigit() and tokens[1].isdigit()):
        return None
    if len(tokens[0]) > 12 or len(tokens[1]) > 12:
        return (1 << 40, 1 << 40)  # an absurd size, whatever its digits
    return int(tokens[0]), int(tokens[1])


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    order = "little" if data[:2] == b"II" else "big"
    offset = int.from_bytes(data[4:8], order)
    if offset + 2 > len(data):
        return None
    count = int.from_bytes(data[offset : offset + 2], order)
    size: dict[int, int] = {}
    for k in range(count):
        entry = data[offset + 2 + 12 * k : offset + 14 + 12 * k]
        if len(entry) < 12:
            break
        tag, kind = int.from_bytes(entry[:2], order), int.from_bytes(entry[2:4], order)
        if tag in (256, 257):  # ImageWidth, ImageLength: SHORT (3) or LONG (4)
            size[tag] = int.from_bytes(entry[8:10] if kind == 3 else entry[8:12], order)
    if 256 in size and 257 in size:
        return size[256], size[257]
    return None


def check_image_header(data: bytes, path: str | Path) -> None:
    """Refuse an image whose header declares more than ``MAX_IMAGE_PIXELS`` pixels or a side
    longer than ``MAX_IMAGE_SIDE``, before anything is decoded: a small file can declare an image
    whose decoding would take gigabytes.

    Raises
    ------
    SequenceError
        Naming the file and the declared size.
    """
    size = declared_image_size(data)
    if size is None:
        return
    width, height = size
    if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE or width * height > MAX_IMAGE_PIXELS:
        raise SequenceError(
            f"{path}: image declares {width}x{height} pixels; at most {MAX_IMAGE_PIXELS} pixels "
            f"({MAX_IMAGE_PIXELS >> 20} Mpx) and {MAX_IMAGE_SIDE} a side are read"
        )


def decode_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> tuple[np.ndarray | None, bool]:
    """The image of a file, read once: ``(image, cut_short)``.

    ``cut_short`` is true for a JPEG without its end (:func:`jpeg_cut_short`), which is then not
    decoded (``cv2.imread`` would give it a grey lower part, ``cv2.imdecode`` refuses it); the
    image is None also for a file that cannot be read or that OpenCV cannot decode.

    Raises
    ------
    SequenceError
        The header declares an image larger than the bound of :func:`check_image_header`.
    """
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None, False
    if jpeg_cut_short(data):
        return None, True
    check_image_header(data, path)
    return (cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None), False


def read_image(path: Path) -> np.ndarray | None:
    """The grey image of a file, or ``None`` (with a warning naming it) when missing or corrupt."""
    if not path.is_file():
        log.warning("%s: image file missing; frame skipped", path)
        return None
    # libpng's and libjpeg's own complaints about a broken file would only repeat ours
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        image, cut_short = decode_image(path)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if cut_short:
        log.warning("%s: %s; frame skipped", path, CUT_SHORT)
        return None
    if image is None or image.size == 0:
        log.warning("%s: image file unreadable (corrupt or not an image); frame skipped", path)
        return None
    return to_grey(image)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file; :class:`SequenceError` if it cannot be read or declares
    an image beyond the bound of :func:`check_image_header`."""
    image, _ = decode_image(path)
    if image is None:
        raise SequenceError(f"{path}: cannot read the image (needed for the image size)")
    return image.shape[1], image.shape[0]

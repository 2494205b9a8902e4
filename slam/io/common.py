"""What every reader shares: errors, TUM trajectories, timestamp association, calibration files,
undistortion, and a lazily read sequence of image files that skips unreadable frames.

Reliability policy (``docs/formats.md``): a problem with the whole sequence (no frames, no
calibration, a malformed line in a timestamp or trajectory file, timestamps out of order) raises
:class:`SequenceError` naming the file and the line, and the command stops with status 2 before
anything is written; a problem with one frame (missing or corrupt image, no ground-truth or
odometry pose within the association window) skips that frame with a warning on the
``slam.io`` logger naming the file, and the run goes on.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

# OpenCV's own bound on a decoded image, read at its first decode: a second line of defence for
# the formats whose header check_image_header does not read (WebP, JPEG 2000, ...).  The value is
# MAX_IMAGE_PIXELS below; a bound the user set stays.
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(1 << 26))

import cv2
import numpy as np

from geometry.camera import PinholeCamera
from slam.errors import SequenceError
from slam.io.sequence import Frame, Sequence

log = logging.getLogger("slam.io")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff")

# TUM's associate.py default: pairs further apart than this are not the same instant.
MAX_ASSOCIATION_DT = 0.02


# ---------------------------------------------------------------------------------------------
# trajectories and timestamps


@dataclass
class Trajectory:
    """Timestamped ``world_T_x`` poses, sorted by time (a TUM file, ground truth or odometry).

    ``poses`` is indexed, iterated and measured as a list of 4x4 arrays; the file readers give
    one ``(n, 4, 4)`` array (no Python object per pose: 136 bytes a pose with its timestamp).
    """

    timestamps: np.ndarray  # (n,) seconds
    poses: np.ndarray | list[np.ndarray]  # (n, 4, 4), or n 4x4 arrays
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.poses)


def pose_from_tum(values: np.ndarray) -> np.ndarray:
    """4x4 pose of ``tx ty tz qx qy qz qw`` (TUM order, Hamilton quaternion, scalar last)."""
    return poses_from_tum(np.asarray(values, float)[None, :7])[0]


def poses_from_tum(rows: np.ndarray) -> np.ndarray:
    """``(n, 4, 4)`` poses of ``(n, 7)`` rows ``tx ty tz qx qy qz qw``.

    The quaternions are normalized; scaling each by its largest component first keeps the norm
    finite for components near the float limit.  A zero quaternion raises :class:`ValueError`
    (readers check first, to name the line: :func:`check_quaternions`).  Converted a block of
    rows at a time, so that scipy's temporaries stay small beside the result.
    """
    from scipy.spatial.transform import Rotation

    rows = np.asarray(rows, float).reshape(-1, 7)
    T = np.zeros((len(rows), 4, 4))
    T[:, 3, 3] = 1.0
    T[:, :3, 3] = rows[:, :3]
    for start in range(0, len(rows), _POSE_BLOCK):
        q = rows[start : start + _POSE_BLOCK, 3:7]
        largest = np.abs(q).max(axis=1, keepdims=True)
        if not (largest > 0).all():
            raise ValueError("zero quaternion: no rotation")
        T[start : start + _POSE_BLOCK, :3, :3] = Rotation.from_quat(q / largest).as_matrix()
    return T


#: Rows converted at a time by :func:`poses_from_tum`.
_POSE_BLOCK = 1 << 16


def _shown(line: bytes) -> str:
    """A line of a file as an error message quotes it: decoded, cut at 60 characters."""
    return repr(line[:60].decode("utf-8", "replace"))


def read_numeric_table(path: Path, columns: int | tuple[int, ...], sep: str | None = None) -> np.ndarray:
    """Rows of finite numbers of a text file (:func:`read_numeric_rows` without the line numbers)."""
    return read_numeric_rows(path, columns, sep)[0]


#: Bytes of a file parsed at a time by :func:`read_numeric_rows` (whole lines, about this much).
_BLOCK_BYTES = 1 << 20


def read_numeric_rows(
    path: Path, columns: int | tuple[int, ...], sep: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of finite numbers of a text file, skipping blank and ``#`` lines, and the 1-based line
    number of each row (for checks made on the table afterwards to name the line).

    The file is read a block of lines at a time (about a megabyte), so memory stays near the size
    of the table returned (8 bytes a number) instead of growing with Python objects per line.  A
    block is parsed by ``numpy.loadtxt``; a block it refuses is parsed again line by line, which
    names the line.  A bad line (not numbers as C reads them, a wrong count, nan or inf, bytes
    that are not ASCII) raises :class:`SequenceError` with the file and its line number (evo and
    numpy report neither).

    Parameters
    ----------
    path : the file.
    columns : the numbers a row may have (every row as many as the first).
    sep : the field separator; default blanks and commas.
    """
    allowed = (columns,) if isinstance(columns, int) else tuple(columns)
    tables: list[np.ndarray] = []
    numbers: list[np.ndarray] = []
    width = 0
    try:
        with open(path, "rb") as f:
            first = 1
            while raw := f.readlines(_BLOCK_BYTES):
                # binary lines end at "\n" only; a lone "\r" ends a line too, as in text mode
                lines = [piece for r in raw for piece in (r.splitlines() if b"\r" in r else (r,))]
                table, lines_of_rows = _numeric_block(lines, first, path, allowed, sep, width)
                first += len(lines)
                if len(table):
                    width = table.shape[1]
                    tables.append(table)
                    numbers.append(lines_of_rows)
    except OSError as exc:
        raise SequenceError(f"{path}: cannot read: {exc.strerror}") from exc
    if not tables:
        return np.zeros((0, allowed[0])), np.zeros(0, np.int64)
    table = tables[0] if len(tables) == 1 else np.concatenate(tables)
    lines = np.concatenate(numbers)
    finite = np.isfinite(table).all(axis=1)
    if not finite.all():
        raise SequenceError(f"{path}:{lines[np.argmax(~finite)]}: not a finite number (nan or inf)")
    return table, lines


def _numeric_block(
    lines: list[bytes], first: int, path: Path, allowed: tuple[int, ...], sep: str | None, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a block of a file's lines (``first``: the first one's number), ``width``
    numbers each if the rows before set it (0: not yet)."""
    kept, numbers = [], []
    for i, line in enumerate(lines):
        line = line.strip()
        if line and not line.startswith(b"#"):
            kept.append(line)
            numbers.append(first + i)
    if not kept:
        return np.zeros((0, 0)), np.zeros(0, np.int64)
    block = b"\n".join(kept)
    if sep is None:
        block = block.replace(b",", b" ")
    # numpy's parser reads a subset of what float() takes; "_" and "#" it would treat otherwise
    if b"_" not in block and b"#" not in block and block.isascii():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # loadtxt's own complaints: the slow path names the line
                table = np.loadtxt(block.decode().split("\n"), dtype=float, delimiter=sep, ndmin=2)
        except ValueError:
            table = None
        if table is not None and table.shape[1] in allowed and width in (0, table.shape[1]):
            return table, np.array(numbers, dtype=np.int64)
    return _numeric_lines(kept, numbers, path, allowed, sep, width)


def _numeric_lines(
    kept: list[bytes], numbers: list[int], path: Path, allowed: tuple[int, ...], sep: str | None, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_numeric_block` line by line: the first bad line raises, naming it."""
    separator = sep.encode() if sep else None
    rows = []
    for n, line in zip(numbers, kept, strict=True):
        parts = line.split(separator) if separator else line.replace(b",", b" ").split()
        expected = f"{path}:{n}: expected {' or '.join(map(str, allowed))} numbers"
        if len(parts) > max(allowed):  # refused before a runaway line is converted
            raise SequenceError(f"{expected}, got {len(parts)} fields")
        try:
            if b"_" in line:  # Python's "1_000": no number to C, numpy or evo
                raise ValueError
            row = [float(v) for v in parts]  # float() of bytes: ASCII numbers only
        except ValueError:
            raise SequenceError(f"{path}:{n}: expected numbers, got {_shown(line)}") from None
        if len(row) not in allowed:
            raise SequenceError(f"{expected}, got {len(row)}")
        width = width or len(row)
        if len(row) != width:
            raise SequenceError(f"{path}:{n}: {len(row)} numbers, the rows before have {width}")
        rows.append(row)
    return np.array(rows, dtype=float), np.array(numbers, dtype=np.int64)


def check_increasing(stamps: np.ndarray, path: Path, what: str = "timestamp") -> None:
    """Timestamps must increase strictly; the first offending entry is named (1-based data row)."""
    bad = np.flatnonzero(~(np.diff(stamps) > 0))  # a nan compares false: out of order too
    if len(bad):
        i = int(bad[0]) + 1
        raise SequenceError(
            f"{path}: {what}s out of order at data row {i + 1}: {stamps[i]:.9f} after {stamps[i - 1]:.9f}"
        )


def check_quaternions(quaternions: np.ndarray, path: Path, lines: np.ndarray) -> None:
    """Refuse a zero quaternion (no rotation is made of it), naming its line."""
    zero = ~(np.abs(quaternions).max(axis=1) > 0)
    if zero.any():
        raise SequenceError(f"{path}:{lines[int(np.argmax(zero))]}: zero quaternion")


def read_tum_trajectory(path: Path) -> Trajectory:
    """A TUM trajectory file (``t tx ty tz qx qy qz qw`` per line, ``#`` comments).

    Every number must be finite, no quaternion zero (the others are normalized) and the rows in
    time order (:class:`SequenceError` naming the line or row otherwise).  The poses are one
    ``(n, 4, 4)`` array; read a block of lines at a time, a file of 10^6 poses takes a small
    multiple of the 136 MB returned (``benchmarks/speed/bench_large_files.py``)."""
    path = Path(path)
    table, lines = read_numeric_rows(path, 8)
    if not len(table):
        raise SequenceError(f"{path}: empty trajectory file")
    check_increasing(table[:, 0], path)
    check_quaternions(table[:, 4:8], path, lines)
    return Trajectory(table[:, 0].copy(), poses_from_tum(table[:, 1:]), path)


def associate(a: np.ndarray, b: np.ndarray, max_difference: float = MAX_ASSOCIATION_DT) -> dict[int, int]:
    """Match two timestamp lists as the TUM RGB-D tools' ``associate.py`` does.

    Every pair closer than ``max_difference`` is a candidate; the closest pairs are taken first and
    each stamp is used at most once.  Returns ``{index in a: index in b}``.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    if not len(a) or not len(b):
        return {}
    # candidates through a sorted search instead of all pairs: the window is small
    order = np.argsort(b, kind="stable")
    bs = b[order]
    pairs = []
    for i, t in enumerate(a):
        lo, hi = np.searchsorted(bs, [t - max_difference, t + max_difference], side="left")
        for k in range(lo, min(hi + 1, len(bs))):
            d = abs(bs[k] - t)
            if d < max_difference:
                pairs.append((d, i, int(order[k])))
    pairs.sort()
    out: dict[int, int] = {}
    used: set[int] = set()
    for _, i, j in pairs:
        if i not in out and j not in used:
            out[i] = j
            used.add(j)
    return out


def poses_at(stamps: np.ndarray, trajectory: Trajectory | None, max_difference: float = MAX_ASSOCIATION_DT):
    """The trajectory's pose associated with each stamp (``None`` where there is none)."""
    if trajectory is None:
        return [None] * len(stamps)
    match = associate(stamps, trajectory.timestamps, max_difference)
    return [trajectory.poses[match[i]] if i in match else None for i in range(len(stamps))]


# ---------------------------------------------------------------------------------------------
# calibration and undistortion


@dataclass(frozen=True)
class Calibration:
    """A pinhole camera with OpenCV distortion coefficients (``k1 k2 p1 p2 [k3 ...]``).

    ``width``/``height`` may be 0 when the file does not give them: the first image does.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 0
    height: int = 0
    distortion: tuple[float, ...] = ()
    source: str = ""

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def with_size(self, width: int, height: int) -> Calibration:
        return Calibration(self.fx, self.fy, self.cx, self.cy, width, height, self.distortion, self.source)


#: The largest image a reader accepts, in pixels and per side (:func:`check_image_header`); a
#: calibration's image size is held to the same bound.
MAX_IMAGE_PIXELS = 1 << 26
MAX_IMAGE_SIDE = 32768

#: Distortion coefficient counts OpenCV's camera model takes.
DISTORTION_COUNTS = (0, 4, 5, 8, 12, 14)


def read_text_file(path: Path, what: str) -> str:
    """The UTF-8 text of a file; :class:`SequenceError` naming it when it cannot be read or
    decoded (a text parser never sees undecodable bytes or NULs)."""
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise SequenceError(f"{path}: cannot read: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        line = text_line_of(path.read_bytes(), exc.start)
        raise SequenceError(f"{path}:{line}: not a {what} (bytes that are not UTF-8 text)") from None
    if "\x00" in text:
        raise SequenceError(
            f"{path}:{text.count(chr(10), 0, text.index(chr(0))) + 1}: not a {what} (NUL byte)"
        )
    return text


def brief(value: object) -> str:
    """A parsed value as an error message quotes it: short, and bounded however the value nests
    (a YAML alias repeated level by level would print in exponential length)."""
    import reprlib

    shown = reprlib.Repr()  # keyword arguments only from Python 3.12
    shown.maxlevel, shown.maxlist, shown.maxdict = 2, 4, 4
    shown.maxstring = shown.maxother = shown.maxlong = 30
    try:
        return shown.repr(value)
    except ValueError:  # an int of more digits than repr() converts
        return f"a {type(value).__name__}"


def text_line_of(data: bytes, offset: int) -> int:
    """1-based line of a byte offset."""
    return data.count(b"\n", 0, offset) + 1


def read_yaml(path: Path) -> dict:
    import yaml

    text = read_text_file(path, "YAML calibration file")
    # OpenCV's FileStorage writes "%YAML:1.0", which is not YAML; EuRoC's files start with it.
    lines = [ln for ln in text.splitlines() if not ln.startswith("%YAML")]
    text = "\n".join(ln for ln in lines if not ln.startswith("---"))
    # OpenCV matrices carry a tag PyYAML does not know; the mapping under it is plain YAML.
    text = text.replace("!!opencv-matrix", "")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise SequenceError(f"{path}{where}: not a readable YAML calibration file") from None
    except RecursionError:  # thousands of nested brackets
        raise SequenceError(f"{path}: not a readable YAML calibration file (nested too deeply)") from None
    except ValueError as exc:  # an integer of more digits than int() converts
        raise SequenceError(f"{path}: not a readable YAML calibration file ({exc})") from None
    if not isinstance(data, dict):
        raise SequenceError(f"{path}: not a calibration file (expected a YAML mapping)")
    return data


def yaml_matrix(node, path: Path, key: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """A list of finite numbers, or an OpenCV matrix mapping (``rows``, ``cols``, ``data``), as an
    array of ``shape`` if given (any of its sizes may be -1); :class:`SequenceError` naming the
    file and the key otherwise."""

    def fail(problem: str) -> SequenceError:
        return SequenceError(f"{path}: {key}: {problem}")

    rows = cols = None
    if isinstance(node, dict):
        if "data" not in node:
            raise fail("expected a list of numbers or a matrix with 'data'")
        rows, cols = node.get("rows"), node.get("cols")
        for name, size in (("rows", rows), ("cols", cols)):
            if size is not None and (type(size) is not int or not 0 < size <= 64):
                raise fail(f"{name} must be a whole number from 1 to 64, got {brief(size)}")
        node = node["data"]
    if isinstance(node, bool) or not isinstance(node, list | int | float):
        raise fail(f"expected a list of numbers, got {brief(node)}")
    flat = node if isinstance(node, list) else [node]
    if len(flat) and all(isinstance(v, list) for v in flat):  # nested rows: [[a, b], [c, d]]
        flat = [v for row in flat for v in row]
    if len(flat) > 256 or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in flat):
        raise fail("expected a list of at most 256 numbers")
    try:
        values = np.array(flat, dtype=float)
    except OverflowError:  # an integer beyond the float range
        raise fail("a number out of range") from None
    if not np.isfinite(values).all():
        raise fail("not a finite number (nan or inf)")
    if rows is not None and cols is not None and rows * cols != values.size:
        raise fail(f"{rows}x{cols} matrix with {values.size} numbers")
    if shape is not None:
        want = int(np.prod([d for d in shape if d != -1]))
        if (-1 in shape and values.size % max(want, 1)) or (-1 not in shape and values.size != want):
            raise fail(f"expected {'x'.join(map(str, shape)).replace('-1', 'n')} numbers, got {values.size}")
        values = values.reshape(shape)
    return values


def checked_calibration(
    path: Path, fx: float, fy: float, cx: float, cy: float, width=0, height=0, distortion=()
) -> Calibration:
    """A :class:`Calibration` of a file's values, refused (naming the file) when it is no camera:
    focal lengths must be positive, everything finite, the image size whole numbers within
    ``MAX_IMAGE_SIDE`` (0: from the images) and the distortion of a length OpenCV takes."""
    values = np.array([fx, fy, cx, cy], dtype=float)
    if not np.isfinite(values).all() or not (values[:2] > 0).all():
        raise SequenceError(
            f"{path}: focal lengths must be positive and fx fy cx cy finite, got {values.tolist()}"
        )
    size = []
    for name, v in (("width", width), ("height", height)):
        if not _whole_number(v):
            raise SequenceError(f"{path}: image {name} must be a whole number, got {brief(v)}")
        if not 0 <= v <= MAX_IMAGE_SIDE:
            raise SequenceError(f"{path}: image {name} {int(v)} outside 0..{MAX_IMAGE_SIDE}")
        size.append(int(v))
    dist = np.asarray(distortion, dtype=float).ravel()
    if not np.isfinite(dist).all():
        raise SequenceError(f"{path}: distortion coefficients must be finite")
    if dist.size not in DISTORTION_COUNTS:
        raise SequenceError(
            f"{path}: {dist.size} distortion coefficients; OpenCV takes "
            f"{', '.join(map(str, DISTORTION_COUNTS[1:]))} (k1 k2 p1 p2 [k3 ...])"
        )
    return Calibration(*map(float, values), size[0], size[1], tuple(map(float, dist)), str(path))


def _whole_number(value) -> bool:
    """An int, or a float without a fractional part (YAML may write ``752.0``); not a bool."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    return isinstance(value, int) or (np.isfinite(value) and value == int(value))


def read_calibration(path: str | Path) -> Calibration:
    """A calibration file in one of three forms (``docs/formats.md``).

    - EuRoC / Kalibr ``sensor.yaml``: ``intrinsics: [fu, fv, cu, cv]``, ``resolution: [w, h]``,
      ``distortion_model: radial-tangential``, ``distortion_coefficients: [k1, k2, p1, p2]``;
    - OpenCV / ROS calibration YAML: ``camera_matrix`` (3x3), ``distortion_coefficients``
      (or ``D``), ``image_width``, ``image_height``;
    - a text file with one line ``fx fy cx cy [k1 k2 p1 p2 [k3]]`` (size from the images).

    Raises
    ------
    SequenceError
        Naming the file: not readable or not text, not one of the forms, a value of the wrong
        type or not finite, focal lengths not positive, an image size that is not a whole
        number within ``MAX_IMAGE_SIDE``, a distortion of a length OpenCV does not take.
    """
    path = Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: no such calibration file")
    if path.suffix.lower() in (".yaml", ".yml"):
        d = read_yaml(path)
        if "intrinsics" in d:
            model = d.get("camera_model", "pinhole")
            if model != "pinhole":
                raise SequenceError(f"{path}: camera_model {brief(model)}; only 'pinhole' is supported")
            dist_model = d.get("distortion_model", "radial-tangential")
            if dist_model not in ("radial-tangential", "radtan", "plumb_bob", "none"):
                raise SequenceError(
                    f"{path}: distortion_model {brief(dist_model)}; supported: radial-tangential (radtan)"
                )
            intrinsics = yaml_matrix(d["intrinsics"], path, "intrinsics", (4,))
            resolution = d.get("resolution", [0, 0])
            if not isinstance(resolution, list) or len(resolution) != 2:
                raise SequenceError(f"{path}: resolution: expected [width, height], got {brief(resolution)}")
            dist = yaml_matrix(d.get("distortion_coefficients", []), path, "distortion_coefficients")
            return checked_calibration(path, *intrinsics, *resolution, dist)
        if "camera_matrix" in d:
            K = yaml_matrix(d["camera_matrix"], path, "camera_matrix", (3, 3))
            dist_node = d.get("distortion_coefficients", d.get("D", []))
            dist = yaml_matrix(dist_node, path, "distortion_coefficients")
            w, h = d.get("image_width", 0), d.get("image_height", 0)
            return checked_calibration(path, K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h, dist)
        raise SequenceError(f"{path}: no 'intrinsics' (EuRoC/Kalibr) or 'camera_matrix' (OpenCV) key")
    table = read_numeric_table(path, (4, 8, 9))
    if len(table) != 1:
        raise SequenceError(f"{path}: expected one line 'fx fy cx cy [k1 k2 p1 p2 [k3]]', got {len(table)}")
    v = table[0]
    return checked_calibration(path, *v[:4], 0, 0, v[4:])


@dataclass
class Undistorter:
    """Remaps distorted images to a pinhole camera with OpenCV.

    The new camera matrix keeps only valid pixels (``getOptimalNewCameraMatrix`` with alpha 0),
    so that no black border produces false salient regions.
    """

    calibration: Calibration
    camera: PinholeCamera = field(init=False)
    _maps: tuple[np.ndarray, np.ndarray] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        c = self.calibration
        if c.width <= 0 or c.height <= 0:
            raise ValueError("calibration without an image size")
        size = (c.width, c.height)
        dist = np.asarray(c.distortion, float)
        if dist.size and np.any(dist != 0):
            K, _ = cv2.getOptimalNewCameraMatrix(c.K, dist, size, 0.0, size)
            self._maps = cv2.initUndistortRectifyMap(c.K, dist, None, K, size, cv2.CV_32FC1)
        else:
            K = c.K
        self.camera = PinholeCamera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), *size)

    def __call__(self, image: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        if self._maps is None:
            return image
        return cv2.remap(image, self._maps[0], self._maps[1], interpolation)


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


# ---------------------------------------------------------------------------------------------
# a sequence of image files


@dataclass
class FrameRecord:
    """One frame as listed by a reader, before its image is read."""

    index: int
    timestamp: float
    image: Path | Callable[[], np.ndarray | None]
    gt_pose: np.ndarray | None = None
    odometry_pose: np.ndarray | None = None
    depth: Path | None = None
    depth_scale: float = 1.0  # depth image value per metre (TUM: 5000)


def first_size(records: list[FrameRecord], where: Path) -> tuple[int, int]:
    """The size of the first readable image file (for calibrations that do not state it)."""
    for r in records:
        if isinstance(r.image, Path) and r.image.is_file():
            try:
                return image_size(r.image)
            except SequenceError:
                continue
    raise SequenceError(f"{where}: no readable image to take the image size from")


def image_sequence(
    name: str,
    source: str,
    records: list[FrameRecord],
    calibration: Calibration,
    where: Path,
    metadata: dict | None = None,
) -> Sequence:
    """A :class:`Sequence` reading ``records`` lazily, undistorting with ``calibration``.

    Frames whose image is missing, unreadable or of another size are skipped with a warning.
    """
    if not records:
        raise SequenceError(f"{where}: empty sequence (no frames listed)")
    if calibration.width <= 0 or calibration.height <= 0:
        calibration = calibration.with_size(*first_size(records, where))
    undistort = Undistorter(calibration)
    size = (calibration.height, calibration.width)

    def frames() -> Iterator[Frame]:
        yielded = 0
        for r in records:
            image = read_image(r.image) if isinstance(r.image, Path) else r.image()
            if image is None:
                continue
            if image.shape[:2] != size:
                log.warning(
                    "%s: image is %dx%d, the calibration says %dx%d; frame skipped",
                    r.image, image.shape[1], image.shape[0], size[1], size[0],
                )  # fmt: skip
                continue
            depth = None
            if r.depth is not None:
                raw, _ = decode_image(r.depth)
                if raw is None:
                    log.warning("%s: depth image missing or unreadable; frame has no depth", r.depth)
                else:
                    # registered to the distorted colour image (TUM): remapped with it, nearest
                    # neighbour so that no depth is invented across an object's edge
                    depth = undistort(raw.astype(np.float32) / r.depth_scale, cv2.INTER_NEAREST)
            yield Frame(
                index=r.index,
                timestamp=r.timestamp,
                image=undistort(image),
                camera=undistort.camera,
                depth=depth,
                odometry_pose=r.odometry_pose,
                gt_pose=r.gt_pose,
            )
            yielded += 1
        if not yielded:
            # every frame was skipped: nothing to map, and the warnings above say why
            raise SequenceError(f"{where}: empty sequence (none of its {len(records)} images could be read)")

    meta = {
        "has_ground_truth": any(r.gt_pose is not None for r in records),
        "has_odometry": any(r.odometry_pose is not None for r in records),
        "has_depth": any(r.depth is not None for r in records),
        "distortion": list(calibration.distortion),
        "calibration": calibration.source,
        **(metadata or {}),
    }
    return Sequence(name, source, undistort.camera, len(records), frames, None, meta)


def parse_options(spec: str, known: dict[str, str]) -> tuple[str, dict[str, str]]:
    """Split ``PATH?key=value&...`` into the path and options (``known``: key -> help)."""
    path, _, query = spec.partition("?")
    options: dict[str, str] = {}
    for part in filter(None, query.split("&")):
        key, eq, value = part.partition("=")
        if not eq or not key:
            raise SequenceError(f"{spec}: expected key=value after '?', got {part!r}")
        if key not in known:
            raise SequenceError(f"{spec}: unknown option {key!r}; known: {', '.join(known) or 'none'}")
        options[key] = value
    return path, options


CALIBRATION_NAMES = ("calibration.yaml", "calibration.yml", "calibration.txt", "camera.yaml", "sensor.yaml")


def find_calibration(folder: Path, given: str | None) -> Calibration | None:
    """The calibration named by an option, else the first conventional file in ``folder``."""
    if given is not None:
        return read_calibration(given)
    for name in CALIBRATION_NAMES:
        if (folder / name).is_file():
            return read_calibration(folder / name)
    return None


def spec_source(fmt: str, path: Path, spec: str) -> str:
    """The source string recorded in the map: ``FORMAT:ABSOLUTE_PATH[?options]``."""
    return f"{fmt}:{path.resolve()}" + (f"?{spec.partition('?')[2]}" if "?" in spec else "")

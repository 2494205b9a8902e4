"""Camera calibration files and undistortion: the :class:`Calibration` of a EuRoC/Kalibr or
OpenCV YAML file or a one-line text file, every value checked (the file and key named when one is
wrong), the readers' guarded text and YAML loading, the conventional calibration file names of a
folder, and the :class:`Undistorter` that remaps images to a pinhole camera.  Every format's reader
takes its camera from here, so that one set of checks guards them all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

# before cv2 is loaded: slam.io.images sets OpenCV's bound on a decoded image
from slam.io.images import MAX_IMAGE_SIDE

# isort: split
import cv2
import numpy as np

from geometry.camera import PinholeCamera
from slam.errors import SequenceError
from slam.io.tables import read_numeric_table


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


CALIBRATION_NAMES = ("calibration.yaml", "calibration.yml", "calibration.txt", "camera.yaml", "sensor.yaml")


def find_calibration(folder: Path, given: str | None) -> Calibration | None:
    """The calibration named by an option, else the first conventional file in ``folder``."""
    if given is not None:
        return read_calibration(given)
    for name in CALIBRATION_NAMES:
        if (folder / name).is_file():
            return read_calibration(folder / name)
    return None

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
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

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
    """Timestamped ``world_T_x`` poses, sorted by time (a TUM file, ground truth or odometry)."""

    timestamps: np.ndarray  # (n,) seconds
    poses: list[np.ndarray]  # 4x4 each
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.poses)


def pose_from_tum(values: np.ndarray) -> np.ndarray:
    """4x4 pose of ``tx ty tz qx qy qz qw`` (TUM order, Hamilton quaternion, scalar last)."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(values[3:7]).as_matrix()
    T[:3, 3] = values[:3]
    return T


def read_numeric_table(path: Path, columns: int | tuple[int, ...], sep: str | None = None) -> np.ndarray:
    """Rows of numbers of a text file, skipping blank and ``#`` lines; a bad line raises
    :class:`SequenceError` with the file and its line number (evo and numpy report neither)."""
    allowed = (columns,) if isinstance(columns, int) else columns
    try:
        text = path.read_text()
    except OSError as exc:
        raise SequenceError(f"{path}: cannot read: {exc.strerror}") from exc
    rows = []
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(sep) if sep else line.replace(",", " ").split()
        try:
            values = [float(v) for v in parts]
        except ValueError:
            raise SequenceError(f"{path}:{n}: expected numbers, got {line[:60]!r}") from None
        if len(values) not in allowed:
            raise SequenceError(
                f"{path}:{n}: expected {' or '.join(map(str, allowed))} numbers, got {len(values)}"
            )
        rows.append(values)
    return np.array(rows, dtype=float).reshape(len(rows), -1) if rows else np.zeros((0, allowed[0]))


def check_increasing(stamps: np.ndarray, path: Path, what: str = "timestamp") -> None:
    """Timestamps must increase strictly; the first offending entry is named (1-based data row)."""
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        raise SequenceError(
            f"{path}: {what}s out of order at data row {i + 1}: {stamps[i]:.9f} after {stamps[i - 1]:.9f}"
        )


def read_tum_trajectory(path: Path) -> Trajectory:
    """A TUM trajectory file (``t tx ty tz qx qy qz qw`` per line, ``#`` comments).

    Rows must be in time order (:class:`SequenceError` naming the row otherwise)."""
    path = Path(path)
    table = read_numeric_table(path, 8)
    if not len(table):
        raise SequenceError(f"{path}: empty trajectory file")
    check_increasing(table[:, 0], path)
    return Trajectory(table[:, 0].copy(), [pose_from_tum(r[1:]) for r in table], path)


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


def read_yaml(path: Path) -> dict:
    import yaml

    text = path.read_text()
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
    if not isinstance(data, dict):
        raise SequenceError(f"{path}: not a calibration file (expected a YAML mapping)")
    return data


def yaml_matrix(node, path: Path, key: str) -> np.ndarray:
    if isinstance(node, dict) and "data" in node:
        return np.asarray(node["data"], float).reshape(int(node.get("rows", 1)), int(node.get("cols", -1)))
    try:
        return np.asarray(node, float)
    except (TypeError, ValueError):
        raise SequenceError(f"{path}: {key}: expected a list of numbers") from None


def read_calibration(path: str | Path) -> Calibration:
    """A calibration file in one of three forms (``docs/formats.md``).

    - EuRoC / Kalibr ``sensor.yaml``: ``intrinsics: [fu, fv, cu, cv]``, ``resolution: [w, h]``,
      ``distortion_model: radial-tangential``, ``distortion_coefficients: [k1, k2, p1, p2]``;
    - OpenCV / ROS calibration YAML: ``camera_matrix`` (3x3), ``distortion_coefficients``
      (or ``D``), ``image_width``, ``image_height``;
    - a text file with one line ``fx fy cx cy [k1 k2 p1 p2 [k3]]`` (size from the images).
    """
    path = Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: no such calibration file")
    if path.suffix.lower() in (".yaml", ".yml"):
        d = read_yaml(path)
        if "intrinsics" in d:
            model = d.get("camera_model", "pinhole")
            if model != "pinhole":
                raise SequenceError(f"{path}: camera_model {model!r}; only 'pinhole' is supported")
            dist_model = d.get("distortion_model", "radial-tangential")
            if dist_model not in ("radial-tangential", "radtan", "plumb_bob", "none"):
                raise SequenceError(
                    f"{path}: distortion_model {dist_model!r}; supported: radial-tangential (radtan)"
                )
            fu, fv, cu, cv = yaml_matrix(d["intrinsics"], path, "intrinsics").ravel()[:4]
            w, h = [*d.get("resolution", []), 0, 0][:2]
            dist = yaml_matrix(d.get("distortion_coefficients", []), path, "distortion_coefficients").ravel()
            return Calibration(fu, fv, cu, cv, int(w), int(h), tuple(float(v) for v in dist), str(path))
        if "camera_matrix" in d:
            K = yaml_matrix(d["camera_matrix"], path, "camera_matrix").reshape(3, 3)
            dist_node = d.get("distortion_coefficients", d.get("D", []))
            dist = yaml_matrix(dist_node, path, "distortion_coefficients").ravel()
            w, h = int(d.get("image_width", 0)), int(d.get("image_height", 0))
            return Calibration(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h, tuple(map(float, dist)), str(path))
        raise SequenceError(f"{path}: no 'intrinsics' (EuRoC/Kalibr) or 'camera_matrix' (OpenCV) key")
    table = read_numeric_table(path, (4, 8, 9))
    if len(table) != 1:
        raise SequenceError(f"{path}: expected one line 'fx fy cx cy [k1 k2 p1 p2 [k3]]', got {len(table)}")
    v = table[0]
    return Calibration(v[0], v[1], v[2], v[3], 0, 0, tuple(float(x) for x in v[4:]), str(path))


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


def decode_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> tuple[np.ndarray | None, bool]:
    """The image of a file, read once: ``(image, cut_short)``.

    ``cut_short`` is true for a JPEG without its end (:func:`jpeg_cut_short`), which is then not
    decoded (``cv2.imread`` would give it a grey lower part, ``cv2.imdecode`` refuses it); the
    image is None also for a file that cannot be read or that OpenCV cannot decode.
    """
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None, False
    if jpeg_cut_short(data):
        return None, True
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
    """(width, height) of an image file; :class:`SequenceError` if it cannot be read."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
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
                raw = cv2.imread(str(r.depth), cv2.IMREAD_UNCHANGED)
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

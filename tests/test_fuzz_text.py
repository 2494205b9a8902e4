"""Hostile and damaged text files (issue 26): every text reader either reads a file or raises its
documented error, whose message names the file; never a raw IndexError, KeyError, TypeError,
UnicodeDecodeError, numpy or YAML error, a hang or a huge allocation.

Each reader starts from a small valid file (checked to read), which ``hypothesis`` damages:
lines deleted, duplicated or swapped, a token replaced by random text, a huge number, nan, inf,
-0 or nothing, a field added or dropped, the file cut at a random byte, random bytes inserted
(invalid UTF-8, NUL); and fully random bytes.  A read that succeeds must return sane values:
finite numbers, the shapes promised, rotations that are rotations.

``SLAM_FUZZ_EXAMPLES`` sets the examples per reader (default 200, the CI profile; the deeper
profile is ``benchmarks/fuzz.py``).  Hypothesis keeps no example database (nothing is written to
``.hypothesis/``): a failure prints its minimal example, which the test reproduces from the seed.
"""

from __future__ import annotations

import math
import os
import resource
import signal
import tempfile
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from slam.errors import PoseGraphError, SequenceError, UsageError

# hypothesis' own caches (constants, unicode data) outside the checkout; no example database at all
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", str(Path(tempfile.gettempdir()) / "slam-hypothesis"))
EXAMPLES = int(os.environ.get("SLAM_FUZZ_EXAMPLES", "200"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
#: A single read taking longer than this is a hang (the valid files read in milliseconds).
HANG_SECONDS = 20
#: A single read may not raise the process's peak memory by more than this (the files are tiny).
MAX_GROWTH_MB = 200


# ------------------------------------------------------------------------------ valid files
def _tum_lines(n: int = 6) -> str:
    rows = []
    for k in range(n):
        q = np.array([0.1 * k, -0.2, 0.3, 1.0])
        q /= np.linalg.norm(q)
        rows.append(
            f"{1305031102.175304 + 0.1 * k:.6f} {0.5 * k:.4f} {-0.1 * k:.4f} 1.2 "
            + " ".join(f"{v:.6f}" for v in q)
        )
    return "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n" + "\n".join(rows) + "\n"


def _euroc_csv(n: int = 6) -> str:
    head = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"
    head += ",v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1]\n"
    rows = []
    for k in range(n):
        rows.append(
            f"{1403636579758555392 + 5_000_000 * k},{4.688 + 0.01 * k},-1.786,0.783,"
            "0.534,-0.153,-0.827,-0.082,0.1,0.0,-0.2"
        )
    return head + "\n".join(rows) + "\n"


def _kitti_poses(n: int = 5) -> str:
    rows = []
    for k in range(n):
        c, s = math.cos(0.1 * k), math.sin(0.1 * k)
        T = [[c, 0.0, s, 0.3 * k], [0.0, 1.0, 0.0, -0.01 * k], [-s, 0.0, c, 1.1 * k]]
        rows.append(" ".join(f"{v:.6e}" for row in T for v in row))
    return "\n".join(rows) + "\n"


KITTI_CALIB = "".join(
    f"P{i}: 7.188560e+02 0.000000e+00 6.071928e+02 {-386.1448 * i:.6e} 0.000000e+00 7.188560e+02 "
    "1.852157e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
    for i in range(4)
)
SENSOR_YAML = """%YAML:1.0
---
# General sensor definitions.
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]

# Camera specific definitions.
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"""
OPENCV_YAML = """%YAML:1.0
image_width: 752
image_height: 480
camera_matrix: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [458.654, 0.0, 367.215, 0.0, 457.296, 248.375, 0.0, 0.0, 1.0]
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"""
CALIBRATION_TXT = (
    "# fx fy cx cy k1 k2 p1 p2 k3\n458.654 457.296 367.215 248.375 -0.2834 0.0739 0.0002 0.00002 0.0\n"
)
TUM_RGB_LIST = "# color images\n# timestamp filename\n" + "".join(
    f"{1305031102.175304 + 0.033 * k:.6f} rgb/{1305031102.175304 + 0.033 * k:.6f}.png\n" for k in range(5)
)
EUROC_LISTING = "#timestamp [ns],filename\n" + "".join(
    f"{1403636579763555584 + 50_000_000 * k},{1403636579763555584 + 50_000_000 * k}.png\n" for k in range(5)
)
TIMES_TXT = "".join(f"{0.103634 * k:.6e}\n" for k in range(6))
FLOORPLAN = """{
  "walls": [
    {"start": [0.0, 0.0], "end": [8.0, 0.0], "height": 2.6, "name": "south"},
    {"start": [8.0, 0.0], "end": [8.0, 2.0], "height": 2.6, "name": "east"},
    {"start": [8.0, 2.0], "end": [0.0, 2.0], "height": 2.6, "name": "north"}
  ],
  "doors": [
    {"wall_index": 0, "along": 2.5, "width": 0.9, "height": 2.1},
    {"wall_index": 2, "along": 4.0, "width": 0.9, "height": 2.1}
  ]
}
"""
CONFIG_TOML = """# a run configuration
[keyframes]
min_distance_m = 0.3
min_rotation_deg = 12.0

[frontend]
detector = "mst-laf"
min_views = 3
trifocal = "poses"

[loops]
enabled = true
min_similarity = 0.85
min_inliers = 12

[graph]
robust_kernel = "huber"
max_iterations = 100

[walls]
enabled = false
source = "floorplan"
"""


def _g2o_2d() -> str:
    info = "500 0 0 500 0 5000"
    lines = [f"VERTEX_SE2 {k} {1.0 * k:.3f} {0.1 * k:.3f} {0.05 * k:.3f}" for k in range(5)]
    lines += [f"EDGE_SE2 {k} {k + 1} 1.0 0.1 0.05 {info}" for k in range(4)]
    lines += [f"EDGE_SE2 0 4 4.0 0.4 0.2 {info}"]
    return "\n".join(lines) + "\n"


def _g2o_3d() -> str:
    info = " ".join(
        "10000" if i == j else "0" for i in range(6) for j in range(i, 6)
    )  # upper triangle, row by row
    lines = [f"VERTEX_SE3:QUAT {k} {1.0 * k:.3f} 0.0 0.0 0.0 0.0 0.0 1.0" for k in range(4)]
    lines += [f"EDGE_SE3:QUAT {k} {k + 1} 1.0 0.0 0.0 0.0 0.0 0.0 1.0 {info}" for k in range(3)]
    lines += [f"EDGE_SE3:QUAT 0 3 3.0 0.0 0.0 0.0 0.0 0.0 1.0 {info}"]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ mutations
NASTY_TOKENS = [
    b"",
    b"nan",
    b"NaN",
    b"inf",
    b"-inf",
    b"Infinity",
    b"-0",
    b"0",
    b"-1",
    b"1e308",
    b"-1e308",
    b"1e400",
    b"1" + b"0" * 400,
    b"9" * 5000,
    b"0x10",
    b"1_000",
    b"true",
    b"null",
    b"[]",
    b"{}",
    b'""',
    b"[[[[",
    b"\xff\xfe",
    b"\x00",
    b"\xc3\x28",
    b"\xe2\x82",
    b"\xd9\xa3",
    b"\xc2\xb2",
    b"#",
    b",",
    b":",
    b"- x",
    b"*a",
    b"&a [1, 2]",
    b"!!python/object:os.system",
    b"2.5",
    b"1e-320",
    b"4294967297",
    b"-2147483649",
]
_TOKEN = st.one_of(
    st.sampled_from(NASTY_TOKENS),
    st.binary(max_size=12),
    st.text(max_size=12).map(lambda t: t.encode("utf-8", "surrogatepass")),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda v: repr(v).encode()),
    st.integers(min_value=-(2**70), max_value=2**70).map(lambda v: str(v).encode()),
)


@st.composite
def damaged(draw, valid: bytes) -> bytes:
    """``valid`` with one to four damages (see the module docstring)."""
    data = valid
    for _ in range(draw(st.integers(1, 4))):
        lines = data.split(b"\n")
        op = draw(
            st.sampled_from(
                ["delete", "duplicate", "swap", "token", "field+", "field-", "cut", "insert", "line"]
            )
        )
        i = draw(st.integers(0, max(len(lines) - 1, 0)))
        if op == "delete" and lines:
            del lines[i]
        elif op == "duplicate" and lines:
            lines.insert(i, lines[i])
        elif op == "swap" and len(lines) > 1:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op in ("token", "field+", "field-") and lines:
            tokens = lines[i].replace(b",", b" , ").split(b" ")
            k = draw(st.integers(0, max(len(tokens) - 1, 0)))
            if op == "token":
                tokens[k] = draw(_TOKEN)
            elif op == "field+":
                tokens.insert(k, draw(_TOKEN))
            elif tokens:
                del tokens[k]
            lines[i] = b" ".join(tokens).replace(b" , ", b",")
        elif op == "line":
            lines.insert(i, draw(st.binary(max_size=80)))
        data = b"\n".join(lines)
        if op == "cut":
            data = data[: draw(st.integers(0, len(data)))]
        elif op == "insert":
            at = draw(st.integers(0, len(data)))
            data = (
                data[:at]
                + draw(st.one_of(st.sampled_from(NASTY_TOKENS), st.binary(min_size=1, max_size=8)))
                + data[at:]
            )
    return data


def hostile(valid: str) -> st.SearchStrategy[bytes]:
    """Damaged copies of ``valid`` mostly, fully random bytes and text sometimes."""
    return st.one_of(
        damaged(valid.encode()),
        damaged(valid.encode()),
        damaged(valid.encode()),
        st.binary(max_size=400),
        st.text(max_size=400).map(lambda t: t.encode("utf-8", "surrogatepass")),
    )


# ------------------------------------------------------------------------------ the readers
@dataclass(frozen=True)
class Target:
    """One text reader: the file name it is given, a valid file, what it raises, how to read, and
    the invariants of what it returns."""

    name: str
    filename: str
    valid: str
    error: type[Exception]
    read: Callable[[Path], object]
    check: Callable[[object], None]


def _is_rotation(R: np.ndarray, atol: float = 1e-6) -> bool:
    return np.allclose(R.T @ R, np.eye(3), atol=atol) and np.linalg.det(R) > 0


def check_trajectory(traj) -> None:
    stamps = np.asarray(traj.timestamps)
    assert len(traj) == len(stamps) == len(traj.poses) > 0
    assert np.isfinite(stamps).all() and (np.diff(stamps) > 0).all()
    for T in traj.poses:
        assert T.shape == (4, 4) and np.isfinite(T).all()
        assert _is_rotation(T[:3, :3]) and np.array_equal(T[3], [0, 0, 0, 1])


def check_kitti_poses(poses) -> None:
    from slam.io.kitti import ROTATION_TOLERANCE

    for T in poses:
        assert T.shape == (4, 4) and np.isfinite(T).all() and np.array_equal(T[3], [0, 0, 0, 1])
        assert _is_rotation(T[:3, :3], atol=3 * ROTATION_TOLERANCE)


def check_calibration(c) -> None:
    from slam.io.common import DISTORTION_COUNTS, MAX_IMAGE_SIDE

    assert all(math.isfinite(v) for v in (c.fx, c.fy, c.cx, c.cy)) and c.fx > 0 and c.fy > 0
    assert isinstance(c.width, int) and isinstance(c.height, int)
    assert 0 <= c.width <= MAX_IMAGE_SIDE and 0 <= c.height <= MAX_IMAGE_SIDE
    assert len(c.distortion) in DISTORTION_COUNTS and all(math.isfinite(v) for v in c.distortion)


def read_sensor_yaml(path: Path):
    from slam.io.common import read_calibration
    from slam.io.euroc import read_body_T_sensor

    return read_calibration(path), read_body_T_sensor(path)


def check_sensor_yaml(result) -> None:
    calibration, T = result
    check_calibration(calibration)
    assert T.shape == (4, 4) and np.isfinite(T).all() and _is_rotation(T[:3, :3])


def read_file_list(path: Path):
    from slam.io.tum import read_file_list

    return read_file_list(path)


def check_file_list(result) -> None:
    stamps, names = result
    assert len(stamps) == len(names) and np.isfinite(stamps).all() and (np.diff(stamps) > 0).all()
    assert all(isinstance(n, str) and n for n in names)


def read_euroc_listing(path: Path):
    from slam.io.euroc import _read_listing

    return _read_listing(path, path.parent / "data")


def check_euroc_listing(records) -> None:
    stamps = np.array([r.timestamp for r in records])
    assert len(records) > 0 and np.isfinite(stamps).all() and (np.diff(stamps) > 0).all()


def read_times(path: Path) -> np.ndarray:
    """``times.txt`` as ``open_kitti`` and ``open_folder`` read it."""
    from slam.io.common import check_increasing, read_numeric_table

    stamps = read_numeric_table(path, 1)[:, 0]
    check_increasing(stamps, path)
    return stamps


def check_times(stamps) -> None:
    assert stamps.ndim == 1 and np.isfinite(stamps).all() and (np.diff(stamps) > 0).all()


def read_floorplan(path: Path):
    from geometry.walls import WallModel

    return WallModel.load(path)


def check_floorplan(model) -> None:
    for w in model.walls:
        assert np.isfinite([*w.start, *w.end, w.height]).all() and w.height > 0 and w.length > 0
        assert np.isfinite(w.normal).all() and isinstance(w.name, str)
    for d in model.doors:
        assert 0 <= d["wall_index"] < len(model.walls) and type(d["wall_index"]) is int
        assert all(math.isfinite(d[k]) for k in ("along", "width", "height"))
    assert model.segments().shape == (len(model.walls), 4)


def read_config(path: Path):
    from slam.cli._common import load_config

    return load_config(str(path))


def check_config(config) -> None:
    import dataclasses

    from slam.config import RunConfig

    defaults = RunConfig()
    for section in dataclasses.fields(RunConfig):
        got, default = getattr(config, section.name), getattr(defaults, section.name)
        for f in dataclasses.fields(got):
            value, expected = getattr(got, f.name), getattr(default, f.name)
            assert type(value) is type(expected), (section.name, f.name, value)
            if isinstance(value, float):
                assert math.isfinite(value)


def read_g2o(path: Path):
    from slam.backend.g2o import RepairedInformationWarning, load_g2o

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RepairedInformationWarning)
        return load_g2o(path)


def check_g2o(pg) -> None:
    m = len(pg.edges)
    assert m > 0 and pg.graph.size() == m and pg.edges.shape == (m, 2)
    n = 4 if pg.is3d else 3
    assert pg.measurements.shape == (m, n, n) and np.isfinite(pg.measurements).all()
    assert pg.information.shape == (m, pg.dim, pg.dim) and np.isfinite(pg.information).all()
    assert (np.linalg.eigvalsh(pg.information)[:, 0] > 0).all()
    assert len(np.unique(pg.keys)) == len(pg.keys) and pg.initial.size() == len(pg.keys)
    R = pg.measurements[:, : n - 1, : n - 1]
    assert np.allclose(R.transpose(0, 2, 1) @ R, np.eye(n - 1), atol=1e-6) and (np.linalg.det(R) > 0).all()


def _read_with(reader_path: str) -> Callable[[Path], object]:
    module, _, name = reader_path.rpartition(".")

    def read(path: Path):
        import importlib

        return getattr(importlib.import_module(module), name)(path)

    return read


TARGETS = [
    Target("tum-trajectory", "groundtruth.txt", _tum_lines(), SequenceError,
           _read_with("slam.io.common.read_tum_trajectory"), check_trajectory),
    Target("eval-gt-tum", "gt.txt", _tum_lines(), SequenceError,
           _read_with("slam.io.euroc.read_euroc_groundtruth"), check_trajectory),
    Target("euroc-gt-csv", "data.csv", _euroc_csv(), SequenceError,
           _read_with("slam.io.euroc.read_euroc_groundtruth"), check_trajectory),
    Target("kitti-poses", "07.txt", _kitti_poses(), SequenceError,
           _read_with("slam.io.kitti.read_kitti_poses"), check_kitti_poses),
    Target("kitti-calib", "calib.txt", KITTI_CALIB, SequenceError,
           _read_with("slam.io.kitti.read_kitti_calibration"), check_calibration),
    Target("times-txt", "times.txt", TIMES_TXT, SequenceError, read_times, check_times),
    Target("euroc-sensor-yaml", "sensor.yaml", SENSOR_YAML, SequenceError, read_sensor_yaml,
           check_sensor_yaml),
    Target("calibration-opencv-yaml", "calibration.yaml", OPENCV_YAML, SequenceError,
           _read_with("slam.io.common.read_calibration"), check_calibration),
    Target("calibration-kalibr-yml", "camera.yml", SENSOR_YAML, SequenceError,
           _read_with("slam.io.common.read_calibration"), check_calibration),
    Target("calibration-txt", "calibration.txt", CALIBRATION_TXT, SequenceError,
           _read_with("slam.io.common.read_calibration"), check_calibration),
    Target("tum-rgb-list", "rgb.txt", TUM_RGB_LIST, SequenceError, read_file_list, check_file_list),
    Target("euroc-listing", "data.csv", EUROC_LISTING, SequenceError, read_euroc_listing,
           check_euroc_listing),
    Target("floorplan-json", "floorplan.json", FLOORPLAN, ValueError, read_floorplan, check_floorplan),
    Target("config-toml", "run.toml", CONFIG_TOML, UsageError, read_config, check_config),
]  # fmt: skip
G2O_TARGETS = [
    Target("g2o-2d", "graph2d.g2o", _g2o_2d(), PoseGraphError, read_g2o, check_g2o),
    Target("g2o-3d", "graph3d.g2o", _g2o_3d(), PoseGraphError, read_g2o, check_g2o),
]
ALL = {t.name: t for t in TARGETS + G2O_TARGETS}


@contextmanager
def _bounded(seconds: int):
    """A read that hangs fails the example instead of the whole run."""

    def hang(signum, frame):
        raise TimeoutError(f"read still running after {seconds} s: a hang")

    previous = signal.signal(signal.SIGALRM, hang)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kilobytes on Linux


def read_or_refuse(target: Target, data: bytes, folder: Path, fuzzing: bool = False) -> object | None:
    """Write ``data`` as the target's file and read it: the result, or ``None`` when the reader
    refused it with its documented error naming the file; anything else fails."""
    path = folder / target.filename
    path.write_bytes(data)
    before = _peak_mb()
    try:
        with _bounded(HANG_SECONDS):
            result = target.read(path)
    except target.error as exc:
        assert str(path) in str(exc), f"{target.name}: the message does not name the file: {exc}"
        result = None
    if fuzzing:  # pytest --hypothesis-show-statistics: how many examples read, how many refused
        event("refused" if result is None else "read")
    growth = _peak_mb() - before
    assert growth < MAX_GROWTH_MB, (
        f"{target.name}: reading {len(data)} bytes raised the peak by {growth:.0f} MB"
    )
    if result is not None:
        target.check(result)
    return result


@pytest.mark.parametrize("name", list(ALL))
def test_the_valid_file_reads(name, tmp_path):
    target = ALL[name]
    result = read_or_refuse(target, target.valid.encode(), tmp_path)
    assert result is not None, f"{name}: the valid example was refused"


def _fuzz(target: Target, draw: st.DataObject) -> None:
    data = draw.draw(hostile(target.valid), label="file")
    with tempfile.TemporaryDirectory() as tmp:
        read_or_refuse(target, data, Path(tmp), fuzzing=True)


@pytest.mark.parametrize("name", [t.name for t in TARGETS])
@FUZZ
@given(draw=st.data())
def test_damaged_text_files_read_or_are_refused_by_name(name, draw):
    _fuzz(ALL[name], draw)


@pytest.mark.parametrize("name", [t.name for t in G2O_TARGETS])
@FUZZ
@given(draw=st.data())
def test_damaged_g2o_files_read_or_are_refused_by_name(name, draw):
    """``slam.backend.g2o.load_g2o``: passes when the g2o reader keeps its promise."""
    _fuzz(ALL[name], draw)


# ------------------------------------------------------------------------------ pinned cases
# Inputs the fuzzing found before the readers were fixed: each must be refused by name.
REFUSED = [
    ("tum-trajectory", b"1 0 0 0 0 0 0 0\n"),  # zero quaternion (scipy's ValueError)
    ("tum-trajectory", b"nan 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n"),  # nan timestamp passed the order check
    ("tum-trajectory", b"1 0 0 0 0 0 0 1\n2 inf 0 0 0 0 0 1\n"),
    ("tum-trajectory", b"1 0 0 0 0 0 0 1\n\xff\xfe\n"),  # UnicodeDecodeError
    ("euroc-gt-csv", b"1,0,0,0,1,0,0,0\n2,0,0,0,1,0,0,0,0\n"),  # ragged rows: numpy's ValueError
    ("kitti-poses", b"2 0 0 0 0 1 0 0 0 0 1 0\n"),  # not a rotation
    ("kitti-calib", b"P0: 1 2 3\n"),
    ("kitti-calib", b"P0: \xff\n"),
    ("calibration-txt", b"0 0 1 1\n"),  # focal lengths not positive
    ("calibration-txt", b"500 500 320 240 0.1 0.1 0 0\n500 500 320 240\n"),
    ("calibration-opencv-yaml", b"camera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n"),  # reshape
    ("calibration-opencv-yaml", b"camera_matrix: {rows: x, cols: 3, data: [1]}\n"),  # int('x')
    ("calibration-opencv-yaml", b"camera_matrix: [1,0,1,0,1,1,0,0,1]\nimage_width: 1000000000\n"),
    ("calibration-opencv-yaml", b"camera_matrix: [1,0,1,0,1,1,0,0,1]\ndistortion_coefficients: [1, 2, 3]\n"),
    ("calibration-kalibr-yml", b"intrinsics: [1, 2]\n"),  # unpacking
    ("calibration-kalibr-yml", b"intrinsics: [1, 1, 1, 1]\nresolution: 7\n"),  # unpacking an int
    ("calibration-kalibr-yml", b"intrinsics: [1, 1, 1, 1]\nresolution: [.nan, 1]\n"),  # int(nan)
    ("calibration-kalibr-yml", b"intrinsics: [1, 1, 1, 1]\ncamera_model: [a]\n"),
    ("calibration-kalibr-yml", b"intrinsics: " + b"[" * 5000 + b"\n"),  # deeply nested
    ("euroc-sensor-yaml", SENSOR_YAML.replace("0.0, 0.0, 0.0, 1.0]", "0.0, 0.0, 1.0]").encode()),
    ("euroc-listing", b"\xc2\xb2,a.png\n"),  # a superscript digit: isdigit() but not int()
    ("euroc-listing", b"9" * 5000 + b",a.png\n"),  # int() of 5000 digits
    ("tum-rgb-list", b"nan rgb/a.png\n"),
    ("floorplan-json", b"[]"),  # not an object: TypeError
    ("floorplan-json", b'{"walls": [{"start": [0, 0], "end": [0, 0], "height": 1}]}'),  # no direction
    ("floorplan-json", b'{"walls": [{"start": [0, 0], "end": [1, 0], "height": NaN}]}'),
    ("floorplan-json", b'{"walls": [], "doors": 5}'),
    ("floorplan-json", b'{"walls": [{"start": [0, 0], "end": [1, 1e999], "height": 1}]}'),
    ("floorplan-json", b"\xff"),  # UnicodeDecodeError without the file's name
    ("floorplan-json", b"[" * 100000),  # RecursionError
    ("config-toml", b"keyframes = 3\n"),  # a section that is not a table: AttributeError
    ("config-toml", b"[keyframes]\nmin_distance_m = nan\n"),
    ("config-toml", b"[frontend]\nmin_views = inf\n"),  # int(inf): OverflowError
    ("config-toml", b"[frontend]\nmin_views = 2.5\n"),
    ("config-toml", b"[frontend]\ndetector = 5\n"),
    ("config-toml", b"[graph]\nprior_sigma = 1" + b"0" * 400 + b"\n"),  # float(): OverflowError
    ("config-toml", b"[keyframes]\n\xff = 1\n"),
    ("tum-trajectory", b"1 0 0 0 0 0 0 1\n2 1_0 0 0 0 0 0 1\n"),  # Python's float() takes "1_0"; C does not
    # an integer of more digits than int() converts: a bare ValueError from the JSON/TOML/YAML parser
    ("floorplan-json", b'{"walls": [{"start": [0, 0], "end": [1, 0], "height": ' + b"9" * 5000 + b"}]}"),
    ("config-toml", b"[frontend]\nmin_views = " + b"9" * 5000 + b"\n"),
    ("calibration-opencv-yaml", b"image_width: " + b"9" * 5000 + b"\n"),
    # a YAML alias nested level by level: printed in an error message it is 10^9 items long
    (
        "calibration-kalibr-yml",
        b"a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
        + b"".join(
            b"%c: &%c [" % (c, c) + b", ".join([b"*%c" % (c - 1)] * 10) + b"]\n" for c in range(98, 107)
        )
        + b"intrinsics: *j\n",
    ),
]
_G2O_3D, _G2O_2D = _g2o_3d(), _g2o_2d()
# g2o files the fuzzing found that slam.backend.g2o.load_g2o accepts but gtsam.readG2o reads
# otherwise: numbers Python's float() and int() take and C++ streams do not (underscores,
# non-ASCII digits, Unicode spaces as separators), and ids beyond a C long.  Each must be refused.
_MAX_ID = "9223372036854775808"  # 2^63, one beyond a C long
G2O_REFUSED = {
    "3d-underscore": _G2O_3D.replace("QUAT 0 0.000", "QUAT 0 1_0.000", 1),  # one value, inf/nan rotation
    "3d-arabic-indic-digit": _G2O_3D.replace("QUAT 0 0.000", "QUAT 0 \u06630.000", 1),
    "3d-em-space-separator": _G2O_3D.replace("QUAT 1 1.000 0.0", "QUAT 1 1.000\u20030.0", 1),
    "3d-arabic-indic-id": _G2O_3D.replace("QUAT 1 ", "QUAT \u0661 ", 1),  # gtsam: key already exists
    "3d-id-beyond-c-long": _G2O_3D.replace("QUAT 3 ", f"QUAT {_MAX_ID} ", 1)
    .replace("QUAT 2 3 ", f"QUAT 2 {_MAX_ID} ")
    .replace("QUAT 0 3 ", f"QUAT 0 {_MAX_ID} "),  # OverflowError
    # a line starting with U+001C (a space to str.split, not to C++): gtsam skips the vertex
    "3d-leading-file-separator": "\x1c " + _G2O_3D,
    "2d-underscore": _G2O_2D.replace("SE2 1 1.000", "SE2 1 1_0.000", 1),  # gtsam: malformed line
    "2d-fullwidth-digit": _G2O_2D.replace("SE2 1 1.000", "SE2 1 \uff11.000", 1),
}


@pytest.mark.parametrize(("name", "data"), REFUSED, ids=[f"{n}-{i}" for i, (n, _) in enumerate(REFUSED)])
def test_known_hostile_inputs_are_refused_by_name(name, data, tmp_path):
    assert read_or_refuse(ALL[name], data, tmp_path) is None


@pytest.mark.parametrize("case", list(G2O_REFUSED))
def test_known_hostile_g2o_files_are_refused_by_name(case, tmp_path):
    """Fails until ``slam.backend.g2o.load_g2o`` checks numbers as gtsam's C++ reader parses them."""
    target = ALL["g2o-3d" if case.startswith("3d") else "g2o-2d"]
    assert read_or_refuse(target, G2O_REFUSED[case].encode(), tmp_path) is None


def test_a_long_line_is_refused_before_it_is_converted(tmp_path):
    from slam.io.common import read_tum_trajectory

    path = tmp_path / "long.txt"
    path.write_bytes(b"1 " * 2_000_000 + b"\n")
    with pytest.raises(SequenceError, match=r"long.txt:1: expected 8 numbers, got 2000000 fields"):
        read_tum_trajectory(path)


def test_carriage_returns_end_lines_and_line_numbers_stay_right(tmp_path):
    from slam.io.common import read_tum_trajectory

    path = tmp_path / "cr.txt"
    path.write_bytes(b"# old Mac line ends\r1 0 0 0 0 0 0 1\r\n2 0 0 0 0 0 0 1\r3 0 0 0 zero\n")
    with pytest.raises(SequenceError, match=r"cr.txt:4: expected numbers"):
        read_tum_trajectory(path)
    path.write_bytes(b"1 0 0 0 0 0 0 1\r2 0 0 0 0 0 0 2\r")
    traj = read_tum_trajectory(path)
    assert len(traj) == 2 and np.allclose(traj.poses[1][:3, :3], np.eye(3))


# ------------------------------------------------------------------------------ image headers
def _png_header(width: int, height: int) -> bytes:
    """The first bytes of a PNG declaring ``width`` x ``height`` (8-bit grey), without pixels."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", 13)
        + b"IHDR"
        + ihdr
        + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    )


def _encoded(ext: str, width: int = 40, height: int = 30) -> bytes:
    import cv2

    ok, buf = cv2.imencode(ext, np.full((height, width), 128, np.uint8))
    assert ok
    return buf.tobytes()


def test_declared_sizes_are_read_from_the_headers():
    from slam.io.common import declared_image_size

    assert declared_image_size(_png_header(100000, 100000)) == (100000, 100000)
    for ext in (".png", ".jpg", ".bmp", ".pgm", ".tif"):
        assert declared_image_size(_encoded(ext)) == (40, 30), ext
    assert declared_image_size(b"P5\n# a comment\n 640 480\n255\n") == (640, 480)
    assert declared_image_size(b"not an image") is None


def test_an_image_of_absurd_declared_size_is_refused_before_decoding(tmp_path):
    from slam.io.common import MAX_IMAGE_PIXELS, decode_image, image_size, read_image

    path = tmp_path / "huge.png"
    path.write_bytes(_png_header(100000, 100000) + b"\x00" * 64)  # a hundred bytes, 10^10 pixels
    for read in (read_image, image_size, decode_image):
        with pytest.raises(SequenceError, match=r"huge.png: image declares 100000x100000 pixels") as err:
            read(path)
        assert str(MAX_IMAGE_PIXELS) in str(err.value)
    jpeg = bytearray(_encoded(".jpg"))
    sof = jpeg.index(b"\xff\xc0")
    jpeg[sof + 5 : sof + 9] = (60000).to_bytes(2, "big") + (60000).to_bytes(2, "big")
    path.with_suffix(".jpg").write_bytes(bytes(jpeg))
    with pytest.raises(SequenceError, match=r"huge.jpg: image declares 60000x60000 pixels"):
        read_image(path.with_suffix(".jpg"))
    side = tmp_path / "long.png"  # few pixels, but a side beyond the bound
    side.write_bytes(_png_header(40000, 1) + b"\x00" * 64)
    with pytest.raises(SequenceError, match="40000x1"):
        read_image(side)
    small = tmp_path / "small.png"
    small.write_bytes(_encoded(".png"))
    assert read_image(small).shape == (30, 40)


def test_an_absurd_image_stops_a_folder_sequence_by_name(tmp_path):
    from slam.io.folder import open_folder

    (tmp_path / "000.png").write_bytes(_encoded(".png"))
    (tmp_path / "001.png").write_bytes(_png_header(100000, 100000))
    (tmp_path / "calibration.txt").write_text("50 50 20 15\n")
    sequence = open_folder(str(tmp_path))
    with pytest.raises(SequenceError, match=r"001.png: image declares 100000x100000"):
        list(sequence)


@FUZZ
@given(data=st.one_of(st.binary(max_size=64), damaged(_png_header(640, 480)), damaged(_encoded(".jpg"))))
def test_header_reading_never_raises(data):
    from slam.io.common import declared_image_size

    size = declared_image_size(data)
    assert size is None or (len(size) == 2 and all(isinstance(v, int) and v >= 0 for v in size))

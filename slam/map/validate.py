"""The map file's rows checked as they become values: one layer between SQLite and the map's types.

SQLite stores whatever it is given (a column declared ``INTEGER`` holds text as readily as a
number) and a blob is only bytes, so nothing that comes out of a map file is trusted.  Every column
of every row is checked for its type, and every array for its dtype, shape and values: poses are
4x4, finite and rigid, covariances 6x6 symmetric positive semidefinite, descriptors of the map's
descriptor length, patches square and all of one size.  Every reference (a factor's keys, a
landmark's anchor keyframe, a hypothesis's keyframes, a loop factor's hypothesis, a wall factor's
wall) must name a row that exists.  A violation is a :class:`Problem` naming the table, the row id
and the column; :func:`slam.map.store.load_map` raises the first as a :class:`MapFileError`, and
:func:`slam.map.store.check_map` (``slam check``) collects them all.

Arrays are read from ``.npy`` bytes without pickling: the header is parsed first, so a blob that
declares an object dtype, a size it does not hold or more than :data:`MAX_BLOB_BYTES` is refused
before any data is decoded.
"""

from __future__ import annotations

import functools
import io
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.errors import MapFileError

__all__ = [
    "MAX_BLOB_BYTES", "POSE_TOLERANCE", "Problem", "RowChecker", "decode_npy",
]  # fmt: skip

# The largest array a map holds is a landmark's stack of descriptor rows or view transforms: a few
# kilobytes.  A blob far larger is damage or abuse, refused before it is decoded.
MAX_BLOB_BYTES = 16 * 2**20
# gtsam writes rotations orthonormal to ~1e-15; text trajectories with 6-7 digit quaternions stay
# within ~1e-6.  Beyond this the "pose" would shear or scale what it transforms.
POSE_TOLERANCE = 1e-5
_NUMERIC_KINDS = "biuf"


@dataclass(frozen=True)
class Problem:
    """One violation: where it is (table, row id, column) and what is wrong."""

    table: str
    row: int | None
    column: str | None
    message: str

    def describe(self, path: str | Path) -> str:
        where = [f"table {self.table}"]
        if self.row is not None:
            where.append(f"row {self.row}")
        if self.column is not None:
            where.append(f"column {self.column}")
        return f"{path}: {', '.join(where)}: {self.message}"

    def to_dict(self) -> dict:
        return {"table": self.table, "row": self.row, "column": self.column, "message": self.message}


class Bad(ValueError):
    """A value that fails its check; :class:`RowChecker` adds where it was found."""


def decode_npy(blob: object, max_bytes: int = MAX_BLOB_BYTES) -> np.ndarray:
    """The array in ``.npy`` bytes, numeric and holding exactly what its header declares.

    Raises :class:`Bad` for anything else: not bytes, too large, not ``.npy``, an object or
    structured dtype (which would need unpickling), a header that declares more or fewer bytes
    than follow it.
    """
    if not isinstance(blob, bytes | bytearray | memoryview):
        raise Bad(f"expected .npy bytes, found {type(blob).__name__}")
    blob = bytes(blob)
    if len(blob) > max_bytes:
        raise Bad(f"blob of {len(blob)} bytes, more than the {max_bytes} a map's array may have")
    try:
        offset = _data_offset(blob)
        shape, fortran, dtype = _parse_header(blob[:offset])
    except Exception as exc:  # numpy raises ValueError, EOFError, SyntaxError ... for bad headers
        raise Bad(f"not an .npy array ({type(exc).__name__}: {exc})") from None
    if dtype.hasobject or dtype.fields is not None or dtype.kind not in _NUMERIC_KINDS:
        raise Bad(f"array of dtype {dtype}, expected numbers")
    count = math.prod(shape)
    if count * dtype.itemsize != len(blob) - offset:
        raise Bad(f"header declares {shape} {dtype} ({count * dtype.itemsize} bytes), the blob holds "
                  f"{len(blob) - offset}")  # fmt: skip
    data = np.frombuffer(blob, dtype=dtype, count=count, offset=offset)
    return data.reshape(shape, order="F" if fortran else "C").copy()


def _data_offset(blob: bytes) -> int:
    """Where the array's bytes start: after the magic string, the version and the header."""
    if len(blob) < 10 or blob[:6] != b"\x93NUMPY":
        raise ValueError("no .npy magic string")
    if blob[6] == 1:
        return 10 + int.from_bytes(blob[8:10], "little")
    if blob[6] == 2:
        return 12 + int.from_bytes(blob[8:12], "little")
    raise ValueError(f"unsupported .npy version {blob[6]}")


@functools.lru_cache(maxsize=256)
def _parse_header(header: bytes) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran order, dtype) of an .npy header; cached, since a map's headers repeat (every
    pose has the same one) and numpy parses each with ``ast.literal_eval``."""
    f = io.BytesIO(header)
    major, _ = np.lib.format.read_magic(f)
    read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
    return read(f)


# ---- column checks: each takes the stored value and returns the checked one or raises Bad ----


def integer(value: object, low: int | None = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise Bad(f"expected an integer, found {_shown(value)}")
    if low is not None and value < low:
        raise Bad(f"{value} is below {low}")
    return value


def real(value: object, finite: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise Bad(f"expected a number, found {_shown(value)}")
    if finite and not math.isfinite(value):
        raise Bad(f"{value} is not finite")
    return float(value)


def text(value: object) -> str:
    if not isinstance(value, str):
        raise Bad(f"expected text, found {_shown(value)}")
    return value


def flag(value: object) -> bool:
    if integer(value) not in (0, 1):
        raise Bad(f"expected 0 or 1, found {value}")
    return bool(value)


def nullable(check: Callable) -> Callable:
    """``check`` for a column that may also be NULL (None passes through)."""

    def checked(value: object):
        return None if value is None else check(value)

    return checked


def array(*shape: int | None, dtype: type = np.float64, finite: bool = True) -> Callable:
    """A check of an ``.npy`` blob of the given shape (``None``: any length on that axis)."""

    def checked(value: object) -> np.ndarray:
        a = decode_npy(value)
        if a.ndim != len(shape) or any(
            s is not None and s != n for s, n in zip(shape, a.shape, strict=False)
        ):
            want = "x".join("n" if s is None else str(s) for s in shape) if shape else "a scalar"
            raise Bad(f"array of shape {a.shape}, expected {want}")
        a = a.astype(dtype, copy=False)
        if finite and not np.isfinite(a).all():
            raise Bad("array holds NaN or infinite values")
        return a

    return checked


def pose(value: object, tolerance: float = POSE_TOLERANCE) -> np.ndarray:
    """A 4x4 rigid transform: finite, orthonormal rotation with determinant +1, last row 0 0 0 1."""
    T = array(4, 4)(value)
    R = T[:3, :3]
    if np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > tolerance:
        raise Bad(f"not a rigid transform: last row {T[3].tolist()}, expected [0, 0, 0, 1]")
    if np.abs(R.T @ R - np.eye(3)).max() > tolerance or np.linalg.det(R) < 0:
        raise Bad("not a rigid transform: the rotation block is not orthonormal with determinant +1")
    return T


def read_pose(value: object) -> np.ndarray:
    """A pose that came from a sequence's own file (ground truth, odometry): rigid within the
    sequence readers' tolerance (``slam.io.kitti.ROTATION_TOLERANCE``, 1e-3), since maps written
    before the readers re-orthonormalized keep the file's printed digits."""
    return pose(value, tolerance=1e-3)


def covariance(value: object) -> np.ndarray:
    """A 6x6 covariance: finite, symmetric and positive semidefinite (relative tolerances)."""
    C = array(6, 6)(value)
    scale = max(np.abs(C).max(), np.finfo(float).tiny)
    if np.abs(C - C.T).max() > 1e-9 * scale:
        raise Bad("covariance is not symmetric")
    if np.linalg.eigvalsh(C).min() < -1e-9 * scale:
        raise Bad("covariance is not positive semidefinite")
    return C


def int_list(value: object) -> list[int]:
    """A JSON list of integers (a hypothesis's landmark ids)."""
    try:
        ids = json.loads(text(value))
    except json.JSONDecodeError as exc:
        raise Bad(f"not valid JSON ({exc})") from None
    if not isinstance(ids, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
        raise Bad("expected a JSON list of integers")
    return ids


def _shown(value: object) -> str:
    if isinstance(value, bytes):
        return f"a blob of {len(value)} bytes"
    return f"{type(value).__name__} {value!r}"[:80]


# ---- rows ----


class RowChecker:
    """Checks the rows of a map file as they are read.

    ``collect=False`` (loading): the first problem raises :class:`MapFileError`.  ``collect=True``
    (``slam check``): problems are kept in :attr:`problems` and the row that has one is skipped,
    so that one pass finds them all.
    """

    def __init__(self, path: str | Path, collect: bool = False) -> None:
        self.path = path
        self.collect = collect
        self.problems: list[Problem] = []
        # every row id read, damaged rows too: a reference to a damaged row is not a second problem
        self.ids: dict[str, set[int]] = {}

    def problem(self, table: str, row: int | None, column: str | None, message: str) -> None:
        found = Problem(table, row, column, message)
        if not self.collect:
            raise MapFileError(found.describe(self.path))
        self.problems.append(found)

    def rows(self, table: str, cursor, columns: dict[str, Callable]):
        """Yield each row of ``cursor`` (its first column the row id) as a dict of checked values.

        ``columns`` maps each selected column after the id to its check, in the SELECT's order.
        """
        names = list(columns)
        seen = self.ids.setdefault(table, set())
        for raw in cursor:
            try:
                row_id = integer(raw[0], low=None)
            except Bad as exc:
                self.problem(table, None, "id", str(exc))
                continue
            seen.add(row_id)
            values, ok = {"id": row_id}, True
            for name, value in zip(names, raw[1:], strict=True):
                try:
                    values[name] = columns[name](value)
                except Bad as exc:
                    self.problem(table, row_id, name, str(exc))
                    ok = False
            if ok:
                yield values

    def reference(self, table: str, row: int, column: str, value: int | None, known, target: str) -> bool:
        """Whether ``value`` (None passes) names a row of ``target`` (``known``: its ids)."""
        if value is None or value in known:
            return True
        self.problem(table, row, column, f"refers to {target} {value}, which the map does not have")
        return False

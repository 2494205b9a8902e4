"""Numeric text tables and timestamped trajectories: the readers' parser of lines of numbers
(every line checked, the bad one named), TUM trajectories (``t tx ty tz qx qy qz qw``) as 4x4
poses, and the association of two timestamp lists as TUM's ``associate.py`` makes it.  Kept apart
from images and calibration because trajectory and timestamp files need neither OpenCV nor YAML,
and the large-file readers (10^6 poses) are tuned here alone.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.errors import SequenceError

# TUM's associate.py default: pairs further apart than this are not the same instant.
MAX_ASSOCIATION_DT = 0.02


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

"""g2o pose-graph files (2D ``SE2`` and 3D ``SE3:QUAT``): validated reading, writing, the graph type.

:func:`load_g2o` checks the whole file and names the line of every problem before
``gtsam.readG2o`` reads it; :class:`PoseGraph` holds the gtsam graph and the same edges as plain
arrays for the vectorized parts (consistency tests, outlier injection).  The factor graph that is
optimized (:func:`build_graph`: a gauge prior, then the file's edges) and its residuals are here
too; optimization is in :mod:`slam.backend.posegraph`.  Only numpy and gtsam are imported (scipy's
graph routines only for a file without vertex lines), so that ``slam optimize`` starts about as
fast as a bare gtsam script.
"""

from __future__ import annotations

import re
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import gtsam
import numpy as np

from geometry.se3 import chart_coordinates, invert_rigid
from slam.backend.robust import noise_model
from slam.errors import PoseGraphError

#: sigma of the gauge prior on the first vertex (:func:`build_graph`)
PRIOR_SIGMA = 1e-3
#: A repaired information matrix's eigenvalues are at least this times its largest one.
REPAIR_FLOOR = 1e-6


class RepairedInformationWarning(UserWarning):
    """Information matrices of a g2o file that were not positive definite were repaired."""


#: tag -> (3D, kind, number of fields after the tag)
_TAGS = {
    "VERTEX_SE2": (False, "vertex", 4),
    "EDGE_SE2": (False, "edge", 11),
    "VERTEX_SE3:QUAT": (True, "vertex", 8),
    "EDGE_SE3:QUAT": (True, "edge", 30),
}
_CHUNK_LINES = 50_000


@dataclass
class PoseGraph:
    """A g2o pose graph: the gtsam objects and the same edges as plain arrays.

    Attributes
    ----------
    path : the file it was read from.
    is3d : ``Pose3`` (``*_SE3:QUAT`` tags) or ``Pose2`` (``*_SE2``) variables.
    graph : the between factors; factor ``k`` is edge ``k`` (file order).  No prior.
    initial : the file's vertex estimates (composed edges if the file has no vertex lines).
    keys : sorted vertex ids.
    edges : ``(m, 2)`` vertex ids ``(a, b)``; the measurement is ``a_T_b``.
    odometry : ``(m,)`` bool, ``|b - a| == 1``; the other edges are loop closures.
    measurements : ``(m, n, n)`` homogeneous ``a_T_b`` (``n`` = 3 in 2D, 4 in 3D).
    information : ``(m, d, d)`` in gtsam's tangent order (2D ``x, y, theta``; 3D rotation, then
        translation), as in the factors' noise models (repaired ones as repaired).
    repaired : indices of the edges whose information matrix was not positive definite and was
        replaced by the nearest one with eigenvalues of at least ``REPAIR_FLOOR`` times its largest.
    first_repaired_line : the file's line of the first of them (``None`` if none).
    """

    path: Path
    is3d: bool
    graph: gtsam.NonlinearFactorGraph
    initial: gtsam.Values
    keys: np.ndarray
    edges: np.ndarray
    odometry: np.ndarray
    measurements: np.ndarray
    information: np.ndarray
    repaired: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    first_repaired_line: int | None = None

    @property
    def dim(self) -> int:
        return 6 if self.is3d else 3

    @property
    def loop_closures(self) -> np.ndarray:
        """Indices (into ``graph`` and ``edges``) of the loop closures."""
        return np.flatnonzero(~self.odometry)

    @property
    def odometry_chain(self) -> np.ndarray:
        """``(n,)`` the odometry chain of every vertex (``keys`` order), numbered from 0: a step
        with no odometry edge (a file of sessions joined only by closures) starts the next one."""
        linked = np.zeros(len(self.keys) - 1, bool)
        linked[np.searchsorted(self.keys, self.edges[self.odometry].min(axis=1))] = True
        return np.concatenate([[0], np.cumsum(~linked)])


# ------------------------------------------------------------------------------------ g2o files
def load_g2o(path: str | Path, strict: bool = False) -> PoseGraph:
    """Read a g2o file (``VERTEX_SE2``/``EDGE_SE2`` or ``VERTEX_SE3:QUAT``/``EDGE_SE3:QUAT``).

    The whole file is checked before ``gtsam.readG2o`` reads it.  Blank lines, ``#`` comments and
    ``FIX`` lines are ignored (a prior on the first vertex fixes the gauge instead); gtsam then reads
    a copy without them, because it silently drops every edge after such a line.  A file without
    vertex lines is accepted: its vertices are the edges' ends, and ``initial`` composes the edges
    along a spanning tree that prefers odometry.

    An information matrix that is symmetric and finite but not positive definite (some published
    benchmarks have them; gtsam reads them as they are) is repaired: its eigenvalues are clipped to
    ``REPAIR_FLOOR`` times its largest, the nearest such matrix in the Frobenius norm, and one
    :class:`RepairedInformationWarning` names the count and the first line.  ``strict`` refuses them.

    Raises
    ------
    PoseGraphError
        An unknown tag, a wrong number of fields, a non-numeric or non-finite value, a negative or
        duplicate vertex id, a self-loop, an edge to an undefined vertex, a zero quaternion, an
        information matrix that is not positive definite (with ``strict``; without, one with no
        positive eigenvalue), 2D and 3D mixed, no edges, a graph in
        more than one piece.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise PoseGraphError(f"{path}: cannot read ({e})") from e

    def fail(line: int, problem: str) -> PoseGraphError:
        return PoseGraphError(f"{path}:{line}: {problem}")

    _check_characters(text, fail)
    text_lines = text.splitlines()
    scanned = _scan_plain(text, text_lines)
    if scanned is not None:
        for ids, vals, where in scanned[2:]:
            _check_values(ids, vals, where, fail)
    else:  # comments, blank or FIX lines, or a problem: line by line, naming the line
        scanned = _scan(text_lines, path, fail)
    is3d, clean, (vid, vval, vline), (eid, evals, eline) = scanned
    vid = vid[:, 0]
    for val, lines in ((vval, vline), (evals, eline)) if is3d else ():
        zero = np.linalg.norm(val[:, 3:7], axis=1) < 1e-9
        if zero.any():
            raise fail(lines[np.argmax(zero)], "zero quaternion")
    keys, first, count = np.unique(vid, return_index=True, return_counts=True)
    if (count > 1).any():
        dup = int(keys[np.argmax(count > 1)])
        raise fail(vline[np.flatnonzero(vid == dup)[1]], f"vertex {dup} is defined twice")
    if (eid[:, 0] == eid[:, 1]).any():
        k = int(np.argmax(eid[:, 0] == eid[:, 1]))
        raise fail(eline[k], f"edge from vertex {eid[k, 0]} to itself")
    if len(vid):
        undefined = ~np.isin(eid, vid)
        if undefined.any():
            k = int(np.argmax(undefined.any(axis=1)))
            raise fail(eline[k], f"edge to undefined vertex {eid[k][undefined[k]][0]}")
    else:
        keys = np.unique(eid)
    information = _information(evals[:, 7:] if is3d else evals[:, 3:], 6 if is3d else 3)
    bad = np.linalg.eigvalsh(information)[:, 0] <= 0
    if bad.any() and strict:
        raise fail(eline[np.argmax(bad)], "information matrix is not positive definite")
    repaired = np.flatnonzero(bad)
    if len(repaired):
        information[repaired], hopeless = _nearest_positive_definite(information[repaired])
        if hopeless.any():
            raise fail(eline[repaired[np.argmax(hopeless)]], "information matrix has no positive eigenvalue")
    ia, ib = np.searchsorted(keys, eid[:, 0]), np.searchsorted(keys, eid[:, 1])
    piece = _components(len(keys), ia, ib)
    pieces = int((piece == np.arange(len(keys))).sum())
    if pieces > 1:
        v = int(np.argmax(piece != piece[0]))
        line = vline[first[v]] if len(vid) else eline[np.argmax((ia == v) | (ib == v))]
        raise fail(line, f"vertex {keys[v]} is not connected to vertex {keys[0]} ({pieces} pieces)")

    if len(repaired):  # gtsam refuses some such matrices: it reads them as the identity, replaced below
        clean = _gtsam_copy(is3d, vid, vval, eid, evals, repaired)
    if clean is not None:  # gtsam.readG2o drops every edge after a comment or FIX: it reads a clean copy
        with tempfile.TemporaryDirectory() as tmp:
            source = Path(tmp) / "clean.g2o"
            source.write_text(clean)
            graph, values = gtsam.readG2o(str(source), is3d)
    else:
        graph, values = gtsam.readG2o(str(path), is3d)
    if graph.size() != len(eid):
        raise PoseGraphError(f"{path}: gtsam read {graph.size()} edges, the file has {len(eid)}")
    odometry = np.abs(eid[:, 1] - eid[:, 0]) == 1
    Z = se3_matrices(evals[:, :3], evals[:, 3:7]) if is3d else se2_matrices(evals[:, :3])
    between = gtsam.BetweenFactorPose3 if is3d else gtsam.BetweenFactorPose2
    for k in repaired.tolist():  # gtsam read the matrix as it was
        noise = gtsam.noiseModel.Gaussian.Information(information[k])
        graph.replace(k, between(int(eid[k, 0]), int(eid[k, 1]), graph.at(k).measured(), noise))
    first = int(eline[repaired[0]]) if len(repaired) else None
    pg = PoseGraph(path, is3d, graph, values, keys, eid, odometry, Z, information, repaired, first)
    if len(repaired):
        warnings.warn(
            f"{path}:{first}: {len(repaired)} information matri{'x' if len(repaired) == 1 else 'ces'} "
            f"not positive definite, repaired (eigenvalues clipped to {REPAIR_FLOOR:g} of the largest; "
            "--strict refuses them)",
            RepairedInformationWarning,
            stacklevel=2,
        )
    if not len(vid):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

        shape = (len(keys), len(keys))
        tree = minimum_spanning_tree(coo_matrix((np.where(odometry, 1.0, 2.0), (ia, ib)), shape))
        order, parent = breadth_first_order(tree, 0, directed=False)
        edge_of = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(ia, ib, strict=True))}
        T = np.empty((len(keys), *Z.shape[1:]))
        T[0] = np.eye(Z.shape[-1])
        for v in order[1:].tolist():
            p = int(parent[v])
            T[v] = T[p] @ (Z[edge_of[p, v]] if (p, v) in edge_of else invert_rigid(Z[edge_of[v, p]]))
        pg.initial = gtsam.Values()
        if is3d:
            for k, M in zip(keys.tolist(), T, strict=True):
                pg.initial.insert(k, gtsam.Pose3(M))
        else:
            theta = np.arctan2(T[:, 1, 0], T[:, 0, 0])
            for k, x, y, t in zip(keys.tolist(), T[:, 0, 2], T[:, 1, 2], theta, strict=True):
                pg.initial.insert(k, gtsam.Pose2(x, y, t))
    return pg


_Rows = tuple[np.ndarray, np.ndarray, np.ndarray]  # integer ids, floats, line numbers (from 1)


def _gtsam_copy(
    is3d: bool, vid: np.ndarray, vval: np.ndarray, eid: np.ndarray, evals: np.ndarray, identity: np.ndarray
) -> str:
    """The file's vertices and edges as g2o lines for ``gtsam.readG2o``, the information of the
    edges ``identity`` replaced by the identity (each number written to read back exactly)."""
    d = 6 if is3d else 3
    vtag, etag = ("VERTEX_SE3:QUAT", "EDGE_SE3:QUAT") if is3d else ("VERTEX_SE2", "EDGE_SE2")
    rows, cols = np.triu_indices(d)
    values = evals.copy()
    values[identity, values.shape[1] - len(rows) :] = (rows == cols).astype(float)
    lines = [f"{vtag} {int(i)} " + " ".join(map(repr, v.tolist())) for i, v in zip(vid, vval, strict=True)]
    for (a, b), v in zip(eid, values, strict=True):
        lines.append(f"{etag} {int(a)} {int(b)} " + " ".join(map(repr, v.tolist())))
    return "\n".join(lines) + "\n"


def _scan_plain(text: str, lines: list[str]) -> tuple[bool, None, _Rows, _Rows] | None:
    """The vertex and edge rows of a file of tag lines only, one dimension, every line well formed:
    the common case, read a column at a time.  ``None`` for any other file (:func:`_scan` reads it
    and names the line of the problem)."""
    if not lines:
        return None
    is3d = lines[0].startswith(("VERTEX_SE3:QUAT ", "EDGE_SE3:QUAT "))
    vtag, etag = ("VERTEX_SE3:QUAT", "EDGE_SE3:QUAT") if is3d else ("VERTEX_SE2", "EDGE_SE2")
    # Most files list the vertices, then the edges: that split first (_rows verifies it), then by tag.
    if lines[0].startswith(etag + " "):
        split = 0
    else:
        split = text.count("\n", 0, max(0, text.find("\n" + etag + " "))) + 1
    numbers = [np.arange(1, split + 1), np.arange(split + 1, len(lines) + 1)]
    vertices, edges = _rows(lines[:split], vtag, 1), _rows(lines[split:], etag, 2)
    if vertices is None or edges is None:
        numbers = [
            [i for i, line in enumerate(lines, 1) if line.startswith(tag + " ")] for tag in (vtag, etag)
        ]
        if len(numbers[0]) + len(numbers[1]) != len(lines):
            return None
        vertices = _rows([lines[i - 1] for i in numbers[0]], vtag, 1)
        edges = _rows([lines[i - 1] for i in numbers[1]], etag, 2)
    if vertices is None or edges is None or not len(numbers[1]):
        return None
    return is3d, None, (*vertices, np.asarray(numbers[0], int)), (*edges, np.asarray(numbers[1], int))


def _rows(lines: list[str], tag: str, n_ids: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Integer ids and floats of ``lines`` if every one is ``tag`` and its right number of numbers.

    Converted :data:`_CHUNK_LINES` lines at a time: the tokens of a whole file (a Python string
    each) would take over ten times the file's size."""
    width = _TAGS[tag][2] + 1
    ids, vals = [], []
    for start in range(0, len(lines), _CHUNK_LINES):
        chunk = lines[start : start + _CHUNK_LINES]
        block = "\n".join(chunk)
        tokens = block.split()
        # Every line starts with the tag, every ``width``-th token is one and no other token is (it
        # would fail as a number): then every line has ``width`` tokens.
        if (
            ("\n" + block).count("\n" + tag + " ") != len(chunk)
            or len(tokens) != len(chunk) * width
            or tokens[::width].count(tag) != len(chunk)
            or block.count("_") != len(chunk)  # one in each tag: any other is in a number (1_000)
        ):
            return None
        try:
            i = np.array([list(map(int, tokens[c::width])) for c in range(1, 1 + n_ids)], np.int64)
            v = np.array([list(map(float, tokens[c::width])) for c in range(1 + n_ids, width)], np.float64)
        except (ValueError, OverflowError):
            return None
        ids.append(i.reshape(n_ids, len(chunk)).T)
        vals.append(v.reshape(width - 1 - n_ids, len(chunk)).T)
    if not ids:
        return np.zeros((0, n_ids), np.int64), np.zeros((0, width - 1 - n_ids))
    return np.concatenate(ids), np.concatenate(vals)


def _scan(lines: list[str], path: Path, fail) -> tuple[bool, str | None, _Rows, _Rows]:
    """The vertex and edge rows, line by line; the first problem raises naming its line.  The text
    without comments, blank and ``FIX`` lines if there were any, else ``None``."""
    rows: dict[str, list[list[str]]] = {"vertex": [], "edge": []}
    where: dict[str, list[int]] = {"vertex": [], "edge": []}
    is3d, ignored = None, False
    for lineno, raw in enumerate(lines, 1):
        tok = raw.split()
        if not tok or tok[0].startswith("#") or tok[0] == "FIX":
            ignored = ignored or bool(tok)
            continue
        if tok[0] not in _TAGS:
            raise fail(lineno, f"unknown tag {tok[0]!r} (known: {', '.join(_TAGS)}, FIX)")
        tag3d, kind, n = _TAGS[tok[0]]
        if len(tok) != n + 1:
            raise fail(lineno, f"{tok[0]} needs {n} fields after the tag, found {len(tok) - 1}")
        if is3d is None:
            is3d = tag3d
        elif tag3d != is3d:
            raise fail(lineno, f"{tok[0]} mixes 2D and 3D elements in one file")
        rows[kind].append(tok)
        where[kind].append(lineno)
    if not rows["edge"]:
        raise PoseGraphError(f"{path}: no edges (EDGE_SE2 or EDGE_SE3:QUAT lines)")
    clean = "".join(" ".join(r) + "\n" for r in rows["vertex"] + rows["edge"]) if ignored else None
    vid, vval = _numbers(rows["vertex"], where["vertex"], 1, 7 if is3d else 3, fail)
    eid, evals = _numbers(rows["edge"], where["edge"], 2, 28 if is3d else 9, fail)
    vline, eline = np.array(where["vertex"], int), np.array(where["edge"], int)
    return bool(is3d), clean, (vid, vval, vline), (eid, evals, eline)


def _numbers(rows: list[list[str]], lines: list[int], n_ids: int, width: int, fail) -> tuple:
    """Integer ids and ``width`` floats per row of tokens; a bad token raises naming its line.

    Tokens are held to what gtsam's C++ reader parses (``_ID``, ``_FLOAT``): Python's ``int`` and
    ``float`` also take ``1_000``, which gtsam reads as 1 and then misreads the rest of the line."""
    for r, line in zip(rows, lines, strict=True):
        bad = [x for x in r[1 : 1 + n_ids] if not _ID.fullmatch(x)]
        bad += [x for x in r[1 + n_ids :] if not _FLOAT.fullmatch(x)]
        if bad:
            raise fail(line, f"not a number: {bad[0][:40]!r}")
    try:
        ids = np.array([r[1 : 1 + n_ids] for r in rows], dtype=np.int64).reshape(len(rows), n_ids)
    except OverflowError:
        line = next(
            n for r, n in zip(rows, lines, strict=True) if any(abs(int(x)) >= 2**63 for x in r[1 : 1 + n_ids])
        )
        raise fail(line, "vertex id beyond 2^63 - 1") from None
    vals = np.array([r[1 + n_ids :] for r in rows], dtype=np.float64).reshape(len(rows), width)
    _check_values(ids, vals, lines, fail)
    return ids, vals


# What gtsam's reader (C++ streams) takes as an id and as a number; inf and nan pass here to be
# refused as non-finite values.
_ID = re.compile(r"[+-]?[0-9]+")
_FLOAT = re.compile(
    r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|[+-]?(inf|infinity|nan)", re.IGNORECASE
)
# Text a g2o file may hold: ASCII, no control characters but tab and line ends.  Python's
# str.split() also splits at \x1c-\x1f and at Unicode spaces, and int() and float() read
# non-ASCII digits, none of which gtsam's reader does.
_FORBIDDEN = re.compile(r"[^\t\n\r\x20-\x7e]")


# A comment may hold any text but what str.splitlines() would break it at.
_LINE_BREAKS = frozenset("\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029")


def _check_characters(text: str, fail) -> None:
    position = 0
    while found := _FORBIDDEN.search(text, position):
        start = text.rfind("\n", 0, found.start()) + 1
        end = text.find("\n", found.start())
        end = len(text) if end < 0 else end
        line = text[start:end]
        if line.lstrip().startswith("#") and not _LINE_BREAKS.intersection(line):
            position = end  # a comment: gtsam never sees it
            continue
        number = text.count("\n", 0, found.start()) + 1
        raise fail(number, f"character {found.group()!r} (a g2o file is ASCII text: tags, numbers, blanks)")


def _check_values(ids: np.ndarray, vals: np.ndarray, lines, fail) -> None:
    for bad, problem in ((~np.isfinite(vals).all(1), "non-finite value"), ((ids < 0).any(1), "negative id")):
        if bad.any():
            raise fail(lines[int(np.argmax(bad))], problem)


def _components(n: int, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """Connected components of the undirected graph on ``n`` vertices with edges ``(ia, ib)``: each
    vertex's label is the smallest vertex of its component.

    Hook and compress: every edge whose ends have different roots hooks the larger root under the
    smaller one, then every vertex jumps to its root; repeated until no edge joins two roots.
    """
    parent = np.arange(n)
    while True:
        ra, rb = parent[ia], parent[ib]
        join = ra != rb
        if not join.any():
            return parent
        np.minimum.at(parent, np.maximum(ra, rb)[join], np.minimum(ra, rb)[join])
        while True:
            up = parent[parent]
            if (up == parent).all():
                break
            parent = up


def _information(upper: np.ndarray, d: int) -> np.ndarray:
    """Symmetric matrices from g2o's row-wise upper triangles; 3D reordered from (t, q) to (R, t)."""
    iu = np.triu_indices(d)
    info = np.zeros((len(upper), d, d))
    info[:, iu[0], iu[1]] = upper
    info[:, iu[1], iu[0]] = upper
    order = [3, 4, 5, 0, 1, 2] if d == 6 else [0, 1, 2]  # as gtsam.readG2o: no rescaling
    return info[:, order][:, :, order]


def _nearest_positive_definite(info: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``info`` (k, d, d) with eigenvalues clipped to ``REPAIR_FLOOR`` times the largest (the
    nearest such matrix in the Frobenius norm, Higham 1988); and which had no positive eigenvalue."""
    w, V = np.linalg.eigh(info)
    top = w[:, -1:]
    clipped = np.maximum(w, REPAIR_FLOOR * np.maximum(top, 0.0))
    out = np.einsum("kij,kj,klj->kil", V, clipped, V)
    return 0.5 * (out + np.swapaxes(out, 1, 2)), top[:, 0] <= 0


def save_g2o(path: str | Path, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
    """Write ``values`` and the between factors of ``graph`` (priors are skipped) with gtsam.writeG2o."""
    gtsam.writeG2o(graph, values, str(path))


# ---------------------------------------------------------------------------- poses as matrices
def se2_matrices(xyt: np.ndarray) -> np.ndarray:
    c, s = np.cos(xyt[:, 2]), np.sin(xyt[:, 2])
    T = np.zeros((len(xyt), 3, 3))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, :2, 2], T[:, 2, 2] = xyt[:, :2], 1.0
    return T


def se3_matrices(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Homogeneous matrices from translations and quaternions ``(qx, qy, qz, qw)``, normalized."""
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    T = np.zeros((len(t), 4, 4))
    T[:, 0] = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), t[:, 0]], 1)
    T[:, 1] = np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), t[:, 1]], 1)
    T[:, 2] = np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), t[:, 2]], 1)
    T[:, 3, 3] = 1.0
    return T


def gtsam_pose(is3d: bool, M: np.ndarray) -> gtsam.Pose2 | gtsam.Pose3:
    """The gtsam pose of a homogeneous matrix (3x3 in 2D, 4x4 in 3D)."""
    return gtsam.Pose3(M) if is3d else gtsam.Pose2(M[0, 2], M[1, 2], np.arctan2(M[1, 0], M[0, 0]))


# ------------------------------------------------------------------- the graph for optimization
def poses(values: gtsam.Values, is3d: bool) -> np.ndarray:
    """Homogeneous matrices of all poses in ``values``, in sorted key order."""
    if not is3d:
        return se2_matrices(gtsam.utilities.extractPose2(values))
    rows = gtsam.utilities.extractPose3(values)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = rows[:, :9].reshape(-1, 3, 3), rows[:, 9:]
    return T


# --------------------------------------------------------------------------------- factor graph
def build_graph(
    pg: PoseGraph, edges: np.ndarray | None = None, kernel: str = "none", kernel_parameter: float = 1.0
) -> gtsam.NonlinearFactorGraph:
    """The gauge prior (factor 0: first vertex at its ``pg.initial`` pose), then edges ``edges``.

    ``edges`` defaults to all, in file order.  ``kernel`` ``huber`` or ``cauchy`` wraps the loop
    closures' Gaussian noise models in that M-estimator (threshold ``kernel_parameter`` on the
    whitened residual norm).
    """
    graph, k0 = gtsam.NonlinearFactorGraph(), int(pg.keys[0])
    noise = gtsam.noiseModel.Isotropic.Sigma(pg.dim, PRIOR_SIGMA)
    if pg.is3d:
        graph.add(gtsam.PriorFactorPose3(k0, pg.initial.atPose3(k0), noise))
    else:
        graph.add(gtsam.PriorFactorPose2(k0, pg.initial.atPose2(k0), noise))
    if edges is None and kernel == "none":
        graph.push_back(pg.graph)
        return graph
    between = gtsam.BetweenFactorPose3 if pg.is3d else gtsam.BetweenFactorPose2
    for k in range(len(pg.edges)) if edges is None else np.asarray(edges).tolist():
        if kernel == "none" or pg.odometry[k]:
            graph.add(pg.graph.at(k))
        else:
            gaussian = gtsam.noiseModel.Gaussian.Information(pg.information[k])
            robust = noise_model(kernel, kernel_parameter, gaussian)
            a, b = pg.edges[k].tolist()
            graph.add(between(a, b, gtsam_pose(pg.is3d, pg.measurements[k]), robust))
    return graph


def residual_chi2(pg: PoseGraph, values: gtsam.Values) -> np.ndarray:
    """Squared Mahalanobis residual of every edge at ``values`` (twice its gtsam error), from the
    poses in numpy: ``xi = Local(Z, T_a^-1 T_b)``, ``xi^T Lambda xi`` (the robust methods ask
    for it every round, and a factor at a time it cost 70 ms on a 20,000-edge graph)."""
    T = poses(values, pg.is3d)
    a, b = np.searchsorted(pg.keys, pg.edges[:, 0]), np.searchsorted(pg.keys, pg.edges[:, 1])
    xi = chart_coordinates(invert_rigid(pg.measurements) @ invert_rigid(T[a]) @ T[b])
    return np.einsum("ki,kij,kj->k", xi, pg.information, xi)


def levenberg_marquardt(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, iterations: int
) -> tuple[gtsam.Values, int]:
    """gtsam's Levenberg-Marquardt on ``graph`` from ``values``, at most ``iterations``; the optimum
    and the iterations taken."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    return optimizer.optimize(), optimizer.iterations()

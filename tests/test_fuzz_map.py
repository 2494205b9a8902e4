"""Damaged and hostile map files: a clean read or a :class:`MapFileError` naming the file, never more.

The issue's four cases (a garbage blob, an object array, a 3x3 "pose", a dangling factor key) run
through the real command line; then ``hypothesis`` mutates a map's rows (bytes flipped, blobs
truncated, arrays of other dtypes and shapes, NaN and inf, values of other SQL types, dangling
keys, rows, columns and tables dropped) and checks every command that reads a map: the outcome is
a read that the commands can use, or status 2 with the file named.  ``SLAM_FUZZ_EXAMPLES`` sets the
examples per target (default 200; ``benchmarks/fuzz.py`` runs a deeper profile).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_mapstore import sample_map

from slam.map.store import MapFileError, check_map, load_map, location_database, save_map
from slam.map.validate import MAX_BLOB_BYTES, decode_npy
from slam.types import WallLineFactor, WallPlaneFactor

EXAMPLES = int(os.environ.get("SLAM_FUZZ_EXAMPLES", "200"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def slam(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "slam.cli", *map(str, args)], capture_output=True, text=True)


def npy(a: np.ndarray, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=allow_pickle)
    return buf.getvalue()


def edited(src: Path, dst: Path, sql: str, *params) -> Path:
    shutil.copy(src, dst)
    with contextlib.closing(sqlite3.connect(dst)) as conn, conn:
        conn.execute(sql, params)
    return dst


def full_map() -> object:
    """:func:`test_mapstore.sample_map` with a row in every table: wall-line and wall-plane
    factors, two sessions, a loop factor tied to its hypothesis."""
    data = sample_map(np.random.default_rng(7))
    data.factors[2].hypothesis = 0
    data.wall_line_factors = [
        WallLineFactor(1, 0, np.array([[0.0, 0, 0], [1, 0, 0]]), np.array([[10.0, 20], [30, 40]]), 1.5, 3.0),
        WallLineFactor(2, 1, np.array([[0.0, 0, 1], [1, 0, 1]]), np.array([[11.0, 21], [31, 41]]), 1.5, None),
    ]
    data.wall_planes = [np.array([1.0, 0, 0, -2]), np.array([0.0, 1, 0, 3])]
    data.wall_plane_factors = [
        WallPlaneFactor(0, 0, np.array([0.0, 0, 1, -2]), np.array([0.05, 0.05, 0.02])),
        WallPlaneFactor(3, 1, np.array([0.0, 0, 1, -3]), np.array([0.05, 0.05, 0.02]), 1.2),
    ]
    data.sessions = [
        {"source": "synthetic:hallway?seed=3", "first_keyframe": 0, "keyframes": 2},
        {"source": "synthetic:hallway?seed=4", "first_keyframe": 2, "keyframes": 2},
    ]
    return data


@pytest.fixture(scope="module")
def sound_map(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fuzz") / "sound.db"
    save_map(path, full_map())
    assert check_map(path) == []
    return path


# -- the four cases, through the command line --------------------------------------------

CASES = {
    "garbage descriptors": (
        "UPDATE landmarks SET descriptors = ? WHERE id = 5", (b"garbage",),
        "table landmarks, row 5, column descriptors: not an .npy array",
    ),
    "object array pose": (
        "UPDATE keyframes SET optimized_pose = ? WHERE id = 5", (npy(np.array([{}, None], object), True),),
        "table keyframes, row 5, column optimized_pose: array of dtype object",
    ),
    "3x3 pose": (
        "UPDATE keyframes SET optimized_pose = ? WHERE id = 5", (npy(np.eye(3)),),
        "table keyframes, row 5, column optimized_pose: array of shape (3, 3), expected 4x4",
    ),
    "dangling factor key": (
        "UPDATE factors SET key_a = 9999 WHERE id = 5", (),
        "table factors, row 5, column key_a: refers to keyframe 9999, which the map does not have",
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_damaged_map_exits_2_naming_table_row_and_column(case, small_hallway_map, tmp_path):
    sql, params, message = CASES[case]
    bad = edited(small_hallway_map, tmp_path / "bad.db", sql, *params)
    images = tmp_path / "images"
    images.mkdir()
    gt = tmp_path / "gt.tum"
    gt.write_text("".join(f"{t} {t} 0 0 0 0 0 1\n" for t in range(5)))
    commands = [
        ["inspect", bad], ["inspect", bad, "--json"], ["export", bad, "--tum", tmp_path / "x.tum"],
        ["export", bad, "--g2o", tmp_path / "x.g2o"], ["relocalize", bad, images], ["eval", bad, "--gt", gt],
        ["check", bad],
    ]  # fmt: skip
    for args in commands:
        res = slam(*args)
        assert res.returncode == 2, (args, res.stderr)
        assert f"{bad}: {message}" in res.stdout + res.stderr, (args, res.stderr)
        assert "Traceback" not in res.stderr
    assert not (tmp_path / "x.tum").exists() and not (tmp_path / "x.g2o").exists()


def test_check_lists_every_problem_and_exits_0_on_a_sound_map(sound_map, tmp_path):
    res = slam("check", sound_map, "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["ok"] is True
    bad = edited(sound_map, tmp_path / "two.db", "UPDATE keyframes SET odometry_pose = ? WHERE id = 1",
                 npy(np.diag([1.0, 2, 1, 1])))  # fmt: skip
    with contextlib.closing(sqlite3.connect(bad)) as conn, conn:
        conn.execute("UPDATE landmarks SET keyframe = 42 WHERE id = 2")
    res = slam("check", bad, "--json")
    assert res.returncode == 2
    problems = json.loads(res.stdout)["problems"]
    assert [(p["table"], p["row"], p["column"]) for p in problems] == [
        ("keyframes", 1, "odometry_pose"), ("landmarks", 2, "keyframe"),
    ]  # fmt: skip
    assert "not a rigid transform" in problems[0]["message"]


def test_a_huge_blob_is_refused_before_it_is_decoded(sound_map, tmp_path):
    header = npy(np.zeros((4, 4)))[:128]  # a valid header whose data would follow
    blob = header + bytes(MAX_BLOB_BYTES + 1)
    bad = edited(sound_map, tmp_path / "huge.db", "UPDATE keyframes SET gt_pose = ? WHERE id = 0", blob)
    with pytest.raises(MapFileError, match=r"table keyframes, row 0, column gt_pose: blob of \d+ bytes"):
        load_map(bad)


def test_npy_headers_that_lie_are_refused():
    good = npy(np.arange(6.0).reshape(2, 3))
    np.testing.assert_array_equal(decode_npy(good), np.arange(6.0).reshape(2, 3))
    lying = good.replace(b"(2, 3)", b"(9, 9)")
    with pytest.raises(ValueError, match="header declares"):
        decode_npy(lying)
    with pytest.raises(ValueError, match="dtype"):
        decode_npy(npy(np.array(["text"])))


# -- property-based: mutated rows ----------------------------------------------------------------

TABLES = ["keyframes", "landmarks", "factors", "loop_hypotheses", "walls", "wall_line_factors",
          "wall_planes", "wall_plane_factors", "meta"]  # fmt: skip
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
SQL_VALUES = st.one_of(
    st.none(), st.integers(-(2**63), 2**63 - 1), FLOATS, st.text(max_size=20), st.binary(max_size=64)
)
JSON_VALUES = st.one_of(
    st.none(),
    st.integers(),
    FLOATS,
    st.text(max_size=20),
    st.lists(FLOATS, max_size=50),
    st.dictionaries(st.text(max_size=5), st.one_of(FLOATS, st.text(max_size=5)), max_size=3),
)


def _filled(shape: tuple, kind: str, fill: float) -> np.ndarray:
    with np.errstate(all="ignore"):  # NaN and inf cast to integers: whatever numpy makes of them
        return np.full(shape, fill).astype(kind)


ARRAYS = st.builds(
    _filled,
    st.lists(st.integers(0, 5), min_size=0, max_size=3).map(tuple),
    st.sampled_from(["float64", "float32", "int64", "uint8", "bool", "complex128", "float16"]),
    FLOATS,
)


@st.composite
def mutations(draw, conn: sqlite3.Connection) -> list[tuple[str, tuple]]:
    """One to three edits of the map in ``conn``: SQL statements with their parameters."""
    edits = []
    for _ in range(draw(st.integers(1, 3))):
        table = draw(st.sampled_from(TABLES))
        columns = [r[1] for r in conn.execute(f"PRAGMA table_info({table})")]
        key = "key" if table == "meta" else "id"
        ids = [r[0] for r in conn.execute(f"SELECT {key} FROM {table}")]
        kind = draw(st.sampled_from(["flip", "truncate", "array", "pickle", "value", "dangling", "delete",
                                     "drop_column", "drop_table", "meta_json"]))  # fmt: skip
        if kind == "drop_table":
            edits.append((f"DROP TABLE {table}", ()))
            continue
        column = draw(st.sampled_from([c for c in columns if c != key] or columns))
        if kind == "drop_column":
            edits.append((f"ALTER TABLE {table} DROP COLUMN {column}", ()))
            continue
        if not ids:
            continue
        row = draw(st.sampled_from(ids))
        value = conn.execute(f"SELECT {column} FROM {table} WHERE {key} = ?", (row,)).fetchone()[0]
        if kind == "delete":
            edits.append((f"DELETE FROM {table} WHERE {key} = ?", (row,)))
            continue
        if kind == "flip" and isinstance(value, bytes | str) and value:
            b = bytearray(value.encode() if isinstance(value, str) else value)
            for i in draw(st.lists(st.integers(0, len(b) - 1), min_size=1, max_size=4)):
                b[i] ^= draw(st.integers(1, 255))
            new = bytes(b) if isinstance(value, bytes) else bytes(b).decode("utf-8", "replace")
        elif kind == "truncate" and isinstance(value, bytes | str):
            new = value[: draw(st.integers(0, max(len(value) - 1, 0)))]
        elif kind == "array":
            new = npy(draw(ARRAYS))
        elif kind == "pickle":
            new = npy(np.array([None, 1], dtype=object), allow_pickle=True)
        elif kind == "dangling":
            new = draw(st.sampled_from([10**6, -1, 4, 2**62]))
        elif kind == "meta_json" and table == "meta":
            new = json.dumps(draw(JSON_VALUES))
        else:
            new = draw(SQL_VALUES)
        edits.append((f"UPDATE {table} SET {column} = ? WHERE {key} = ?", (new, row)))
    return edits


def apply(path: Path, edits: list[tuple[str, tuple]]) -> None:
    with contextlib.closing(sqlite3.connect(path)) as conn:
        for sql, params in edits:
            try:
                with conn:
                    conn.execute(sql, params)
            except sqlite3.Error:
                pass  # an edit SQLite itself refuses (dropping a key column): the file is unchanged


def run_cli(*args) -> tuple[int, str]:
    """``slam.cli.main`` in this process (a process per example would cost a second of imports)."""
    from slam.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return code, out.getvalue() + err.getvalue()


def assert_read_or_refused(path: Path, workdir: Path, image: np.ndarray | None = None) -> None:
    try:
        data = load_map(path)
    except MapFileError as exc:
        assert str(path) in str(exc)
        problems = None
        event("refused: " + str(exc).removeprefix(f"{path}: ").split(":")[0].split(",")[0])
    else:
        problems = []
        event("read")
    try:
        found = check_map(path)
    except MapFileError as exc:
        assert problems is None, f"check refused a map that loads: {exc}"
        found = None
    if problems is not None:
        assert found == [], f"the map loads, but check finds {found}"
    else:
        assert found is None or found, "load refused a map in which check finds no problem"
    commands = [["inspect", path], ["inspect", path, "--json"], ["check", path],
                ["export", path, "--tum", workdir / "x.tum", "--kitti", workdir / "x.kitti", "--g2o",
                 workdir / "x.g2o", "--ply", workdir / "x.ply"]]  # fmt: skip
    for args in commands:
        code, said = run_cli(*args)
        assert code in (0, 2), (args, said)
        if code == 2:
            assert str(path) in said, (args, said)
    if problems is not None:  # what the relocalizer and the loop closer build from a map
        db = location_database(data, path)
        for lm in data.landmarks[:2]:
            db.query(lm.descriptors[:1], min_similarity=0.5, top_k=2)
        if image is not None:
            from slam.relocalization.relocalizer import Relocalizer

            Relocalizer(data).relocalize(image)


def mutated_copy(src: Path, workdir: Path, data) -> Path:
    """A copy of the map ``src`` in ``workdir`` with the edits ``data`` draws applied."""
    path = workdir / "map.db"
    shutil.copy(src, path)
    with contextlib.closing(sqlite3.connect(path)) as conn:
        edits = data.draw(mutations(conn))
    apply(path, edits)
    return path


@FUZZ
@given(data=st.data())
def test_mutated_sample_maps_read_or_are_refused(data, sound_map, tmp_path_factory):
    workdir = tmp_path_factory.mktemp("mutated", numbered=True)
    assert_read_or_refused(mutated_copy(sound_map, workdir, data), workdir)


@pytest.fixture(scope="module")
def hallway_image() -> np.ndarray:
    """A frame of the small hallway's first lap, for the relocalizer."""
    from slam.sim.hallway import HallwayConfig, make_hallway

    return next(f.image for f in make_hallway(HallwayConfig(seed=0, laps=2, size="small")) if f.index == 40)


@settings(FUZZ, max_examples=max(EXAMPLES // 4, 10))
@given(data=st.data())
def test_mutated_hallway_maps_read_or_are_refused(data, small_hallway_map, hallway_image, tmp_path_factory):
    workdir = tmp_path_factory.mktemp("mutated-hallway", numbered=True)
    assert_read_or_refused(mutated_copy(small_hallway_map, workdir, data), workdir, hallway_image)


# -- what the review found: sound files that must still load, damage that must still be named ----


def test_a_table_of_the_users_own_does_not_stop_the_map_loading(sound_map, tmp_path):
    path = edited(sound_map, tmp_path / "notes.db", 'CREATE TABLE "user notes" ("a column" TEXT)')
    assert check_map(path) == []
    assert len(load_map(path).keyframes) == 4


def test_ground_truth_poses_with_printed_digits_load(sound_map, tmp_path):
    # a map written before the KITTI reader re-orthonormalized: the file's 4-5 digits, 5e-5 of shear
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 5e-5, 0], [0, 1, 0], [0, 0, 1]])
    path = edited(sound_map, tmp_path / "gt.db", "UPDATE keyframes SET gt_pose = ? WHERE id = 1", npy(T))
    np.testing.assert_array_equal(load_map(path).keyframes[1].gt_pose, T)
    # ... but a computed pose is held to gtsam's rigidity
    bad = edited(
        sound_map, tmp_path / "opt.db", "UPDATE keyframes SET optimized_pose = ? WHERE id = 1", npy(T)
    )
    with pytest.raises(MapFileError, match="row 1, column optimized_pose: not a rigid transform"):
        load_map(bad)


def test_a_descriptor_that_is_not_a_name_is_named(sound_map, tmp_path):
    config = json.dumps({"frontend": {"descriptor": ["patch"]}})
    path = edited(sound_map, tmp_path / "d.db", "UPDATE meta SET value = ? WHERE key = 'config'", config)
    with pytest.raises(MapFileError, match=r"table meta, column config: frontend descriptor \['patch'\]"):
        load_map(path)
    code, said = run_cli("check", path)
    assert code == 2 and "column config: frontend descriptor" in said

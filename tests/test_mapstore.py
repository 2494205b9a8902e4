"""The map file: exact round trip, staged writes, and clear errors for files that are not maps."""

import sqlite3

import numpy as np
import pytest

from geometry.camera import PinholeCamera
from geometry.walls import WallModel
from landmarks import Landmark, Patch, Region
from slam.backend.graph import Factor
from slam.frontend import Keyframe
from slam.loops import LoopHypothesis
from slam.map.store import SCHEMA_VERSION, MapData, MapFileError, MapWriter, load_map, save_map


def sample_map(rng: np.random.Generator) -> MapData:
    cam = PinholeCamera.from_fov(320, 240, 70)
    poses = [np.eye(4) for _ in range(4)]
    for T in poses:
        T[:3, 3] = rng.normal(size=3)
    kfs = [
        Keyframe(k, 10 * k, 0.1 * k, poses[k], poses[k] @ np.diag([1, 1, 1, 1.0]), 0.5 * k, 7)
        for k in range(4)
    ]
    kfs[3].gt_pose = None
    lms = [
        Landmark(
            id=i,
            keyframe=i,
            region=Region(rng.normal(size=2), np.eye(2) * 30, 5.5, 12.0, "mst-laf"),
            patch=Patch(rng.uniform(0, 255, (60, 60)).astype(np.float32), np.eye(3) + 0.1),
            descriptors=rng.normal(size=(2, 225)),
            view_transforms=rng.normal(size=(2, 3, 3)),
            observations={i: rng.normal(size=2), i + 1: rng.normal(size=2)},
            points_patch=rng.uniform(0, 60, (9, 2)),
            points_3d=rng.normal(size=(9, 3)),
            place="corridor A" if i else "",
            distinctive=bool(i % 2),
        )
        for i in range(3)
    ]
    factors = [
        Factor("prior", (0,), poses[0], np.eye(6) * 1e-6),
        Factor("odometry", (0, 1), poses[1], np.diag(rng.uniform(0.1, 1, 6))),
        Factor("loop", (0, 3), poses[2], np.eye(6) * 0.01, robust="huber", active=False, chi2=33.5),
    ]
    hyps = [
        LoopHypothesis(3, 0, 5, 2, 30, 25, 0.4, 3.2, True, "verified", poses[2], np.eye(6) * 0.01, [0, 2]),
        LoopHypothesis(2, 0, 1, 0, 0, 0, float("nan"), 0.9, False, "0 verified landmark(s), need 2"),
    ]
    door = {"wall_index": 0, "along": 1.5, "width": 0.9, "height": 2.0}
    walls = WallModel.from_dict(
        {"walls": [{"start": [0, 0], "end": [5, 0], "height": 2.6, "name": "s"}], "doors": [door]}
    )
    return MapData(
        source="synthetic:hallway?seed=3",
        camera=cam,
        config={"loops": {"min_similarity": 0.8}},
        keyframes=kfs,
        optimized_poses=[T @ np.eye(4) for T in poses],
        landmarks=lms,
        walls=walls,
        factors=factors,
        hypotheses=hyps,
        loops_in_graph=[False, False],
        summary={"frames": 40},
        metadata={"lap": [0, 0, 1, 1]},
    )


def assert_same(a, b):
    """Deep equality of dataclasses, dicts, lists and arrays (NaN equal to NaN)."""
    if hasattr(a, "__dataclass_fields__"):
        assert type(a) is type(b)
        for name in a.__dataclass_fields__:
            assert_same(getattr(a, name), getattr(b, name))
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(a, b)
        assert np.asarray(a).dtype == np.asarray(b).dtype
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b)
    else:
        assert a == b


def test_map_file_round_trips_exactly(tmp_path):
    data = sample_map(np.random.default_rng(0))
    save_map(tmp_path / "map.db", data)
    loaded = load_map(tmp_path / "map.db")
    data.summary = loaded.summary  # written last, same content
    assert_same(loaded, data)
    # ... and a second round trip changes nothing.
    save_map(tmp_path / "again.db", loaded)
    assert_same(load_map(tmp_path / "again.db"), loaded)


def test_arrays_are_npy_bytes_never_pickles(tmp_path):
    save_map(tmp_path / "map.db", sample_map(np.random.default_rng(1)))
    with sqlite3.connect(tmp_path / "map.db") as conn:
        blob = conn.execute("SELECT descriptors FROM landmarks LIMIT 1").fetchone()[0]
    assert blob.startswith(b"\x93NUMPY")


def test_interrupted_run_keeps_committed_stages(tmp_path):
    data = sample_map(np.random.default_rng(2))
    path = tmp_path / "partial.db"
    with MapWriter(path) as w:
        w.write_run_info(data.source, data.camera, data.config, data.walls)
        w.write_frontend(data.source, data.keyframes, data.landmarks, data.hypotheses)
        # the run stops here: no back end, no summary
    partial = load_map(path)
    assert len(partial.keyframes) == 4 and len(partial.landmarks) == 3
    assert partial.optimized_poses is None and partial.factors == []


def test_not_a_map_file(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"definitely not sqlite" * 10)
    with pytest.raises(MapFileError, match=r"junk\.db: not a readable map file"):
        load_map(junk)
    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(MapFileError, match=r"other\.db: not a map file"):
        load_map(other)
    with pytest.raises(MapFileError, match="no such map file"):
        load_map(tmp_path / "missing.db")


def test_map_paths_with_uri_characters_read_the_named_file(tmp_path):
    # '#', '?' and '%' mean something in a SQLite URI; the file is read by its name all the same
    data = sample_map(np.random.default_rng(4))
    for name in ("map#1.db", "run?1.db", "x%41.db"):
        save_map(tmp_path / name, data)
        assert len(load_map(tmp_path / name).keyframes) == len(data.keyframes)
    (tmp_path / "y%41.db").write_text("not a map")
    save_map(tmp_path / "yA.db", data)  # what an unescaped 'y%41.db' would have read
    with pytest.raises(MapFileError, match=r"y%41\.db: not a readable map file"):
        load_map(tmp_path / "y%41.db")
    names = ["map#1.db", "run?1.db", "x%41.db", "y%41.db", "yA.db"]
    assert sorted(p.name for p in tmp_path.iterdir()) == names  # and no stray "map" or "run" file


def test_damaged_metadata_is_a_clear_error(tmp_path):
    path = tmp_path / "map.db"
    for key, value, message in (
        ("camera", "{oops", r"meta 'camera' is not valid JSON"),
        ("camera", "{}", r"meta 'camera' is not a camera"),
        ("summary", "[1, 2]", r"meta 'summary' is a list, expected a dict"),
    ):
        save_map(path, sample_map(np.random.default_rng(5)))
        with sqlite3.connect(path) as conn:
            conn.execute("UPDATE meta SET value = ? WHERE key = ?", (value, key))
        with pytest.raises(MapFileError, match=message):
            load_map(path)


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "future.db"
    save_map(path, sample_map(np.random.default_rng(3)))
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 1),))
    with pytest.raises(MapFileError, match=f"schema version {SCHEMA_VERSION + 1}"):
        load_map(path)


def test_a_write_killed_mid_transaction_rolls_back_to_the_last_commit(small_hallway_map, tmp_path):
    """SIGKILL inside a transaction leaves a hot journal; the map opens at its last committed
    state (a read-only connection alone fails: "attempt to write a readonly database")."""
    import shutil
    import signal
    import subprocess
    import sys

    path = tmp_path / "map.db"
    shutil.copy(small_hallway_map, path)
    before = load_map(path)
    script = (
        "import sqlite3, time\n"
        f"conn = sqlite3.connect({str(path)!r}, isolation_level=None)\n"
        "conn.execute('PRAGMA cache_size=1')\n"  # spill the uncommitted pages into the file
        "conn.execute('BEGIN')\n"
        "conn.execute('DELETE FROM landmarks')\n"
        "conn.execute('UPDATE keyframes SET odometry_pose = zeroblob(200)')\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready"
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert (tmp_path / "map.db-journal").exists()
    after = load_map(path)
    assert len(after.landmarks) == len(before.landmarks) > 0
    assert all(
        np.array_equal(a.odometry_pose, b.odometry_pose)
        for a, b in zip(after.keyframes, before.keyframes, strict=True)
    )
    assert not (tmp_path / "map.db-journal").exists()

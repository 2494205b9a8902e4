"""The location database's indexes: HNSW against exact search, reload from a map file, edge cases."""

import sqlite3
import threading
import time

import cv2
import numpy as np
import pytest
from conftest import shared_dataset

from geometry.camera import PinholeCamera
from landmarks import (
    Landmark,
    LocationDatabase,
    Patch,
    Region,
    describe_patches,
    describe_regions,
    detect_regions,
    extract_patches,
)
from landmarks.gabor import fit_alphas
from landmarks.index import HnswRows, IndexParams, dct_basis, search_threads
from slam.map.store import (
    MapData,
    MapFileError,
    MapWriter,
    load_location_database,
    load_map,
    location_database,
    save_map,
)
from slam.types import Keyframe

REGION = Region(center=np.zeros(2), shape=np.eye(2), scale=1.0, saliency=1.0, detector="test")
PATCH = Patch(pixels=np.zeros((60, 60), np.float32), image_T_patch=np.eye(3))
HNSW = IndexParams(kind="hnsw")
CAMERA = PinholeCamera.from_fov(320, 240, 70)


def landmark(i: int, rows: np.ndarray) -> Landmark:
    rows = np.atleast_2d(rows)
    return Landmark(
        id=i, keyframe=i, region=REGION, patch=PATCH, descriptors=rows,
        view_transforms=np.repeat(np.eye(3)[None], len(rows), axis=0),
    )  # fmt: skip


def unit(x: np.ndarray) -> np.ndarray:
    x = x - x.mean(axis=-1, keepdims=True)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def smooth_patches(rng: np.random.Generator, n: int, sigma: float = 2.0) -> np.ndarray:
    """Patch-like distractors: blurred white noise, zero mean, unit norm (as
    benchmarks/speed/bench_database.py)."""
    noise = rng.standard_normal((n, 15, 15)).astype(np.float32)
    return unit(np.array([cv2.GaussianBlur(p, (0, 0), sigma).ravel() for p in noise], np.float64))


def database(rows: list[np.ndarray], params: IndexParams, descriptor: str = "patch", alphas=None):
    db = LocationDatabase(descriptor, alphas, params)
    for i, r in enumerate(rows):
        db.add(landmark(i, r))
    return db


def pairs(matches) -> set[tuple[int, int]]:
    return {(m.query_index, m.landmark_index) for m in matches}


def recall(exact_db, ann_db, batches, bound) -> tuple[float, int]:
    """Fraction of exact search's (query row, landmark) matches that the graph search returns."""
    found = total = 0
    for q in batches:
        e = exact_db.query(q, min_similarity=bound, top_k=3)
        a = ann_db.query(q, min_similarity=bound, top_k=3)
        # the re-ranking's similarities are exact: every returned pair has its exact value
        sim = exact_db.similarities(q)
        for m in a:
            assert m.similarity == pytest.approx(sim[m.query_index, m.landmark_index], abs=1e-12)
        found += len(pairs(e) & pairs(a))
        total += len(e)
    return found / total, total


@pytest.fixture(scope="module")
def corridor():
    """Real descriptors of corridor-dev: reference frames (stored), query frames (asked, 30 rows a batch)."""
    root = shared_dataset("corridor-dev")
    out = {}
    for descriptor, detector in (("patch", "mst-laf"), ("gabor", "kadir-brady"), ("sift", "kadir-brady")):
        sides = []
        for side in ("ref", "query"):
            rows = []
            for f in sorted((root / side).glob("*.jpg")):
                image = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
                regions = detect_regions(image, detector)
                if regions and descriptor == "sift":  # as landmarks.recognition.keyframe describes them
                    rows.append(describe_patches([p.pixels for p in extract_patches(image, regions)], "sift"))
                elif regions:
                    rows.append(describe_regions(image, regions, descriptor))
            sides.append(np.concatenate(rows))
        stored, asked = sides
        out[descriptor] = (stored, [asked[i : i + 30] for i in range(0, len(asked), 30)])
    return out


def test_hnsw_finds_the_exact_matches_of_real_patch_descriptors(corridor):
    # the corridor's reference regions hidden among 3000 patch-like distractors (3 views each)
    rng = np.random.default_rng(0)
    stored, batches = corridor["patch"]
    fill = smooth_patches(rng, 3000)
    rows = [unit(f + 0.3 * smooth_patches(rng, 3, 1.0)) for f in fill] + list(stored)
    rec, total = recall(database(rows, IndexParams(kind="exact")), database(rows, HNSW), batches, 0.8)
    assert total >= 100  # the query frames do revisit the reference frames' places
    assert rec >= 0.98  # measured 1.000 (also over fill seeds 0-5; docs/results/database.md)


def test_hnsw_on_alpha_scaled_l2_finds_the_exact_gabor_matches(corridor):
    rng = np.random.default_rng(1)
    stored, batches = corridor["gabor"]
    alphas = fit_alphas(stored)
    fill = stored[rng.integers(0, len(stored), 6000)] * rng.lognormal(0, 0.3, (6000, 48))
    rows = list(fill) + list(stored)
    exact = database(rows, IndexParams(kind="exact"), "gabor", alphas)
    rec, total = recall(exact, database(rows, HNSW, "gabor", alphas), batches, 1 - 20 / 55)
    assert total >= 100
    assert rec >= 0.97  # measured 1.000 (0.988-1.000 over fill seeds 0-5): L2 proposals, L1 ranking


def test_hnsw_respects_allowed_and_agrees_with_exact_search():
    rng = np.random.default_rng(2)
    base = smooth_patches(rng, 400)
    rows = [unit(b + 0.3 * smooth_patches(rng, 3, 1.0)) for b in base]
    exact, ann = database(rows, IndexParams(kind="exact")), database(rows, HNSW)
    q = unit(base[:30] + 0.3 * smooth_patches(rng, 30, 1.0))
    allowed = np.ones(400, bool)
    allowed[::2] = False  # the best landmark of every even query row is excluded
    a = ann.query(q, min_similarity=0.5, top_k=3, allowed=allowed)
    assert a and all(allowed[m.landmark_index] for m in a)
    e = exact.query(q, min_similarity=0.5, top_k=3, allowed=allowed)
    assert [(m.query_index, m.landmark_index, m.view) for m in a] == [
        (m.query_index, m.landmark_index, m.view) for m in e
    ]
    np.testing.assert_allclose([m.similarity for m in a], [m.similarity for m in e], rtol=0, atol=1e-12)
    assert ann.query(q, min_similarity=0.5, allowed=np.zeros(400, bool)) == []


def test_auto_switches_to_the_graph_at_its_row_count():
    rng = np.random.default_rng(3)
    db = LocationDatabase(index=IndexParams(kind="auto", auto_min_rows=60))
    for i, b in enumerate(smooth_patches(rng, 30)):
        db.add(landmark(i, unit(b + 0.2 * smooth_patches(rng, 3, 1.0))))
        assert db.uses_graph == (db.num_rows >= 60)
    assert db.query(db.landmarks[5].descriptors[0], min_similarity=0.9)[0].landmark_index == 5
    assert db.graph_bytes() is not None


def test_empty_database_and_empty_queries():
    for kind in ("exact", "hnsw"):
        db = LocationDatabase(index=kind)
        q = np.ones((5, 225)) / 15
        assert db.query(q, min_similarity=0.0) == []
        assert db.similarities(q).shape == (5, 0)
        db.add(landmark(0, q[0]))
        assert db.query(np.zeros((0, 225)), min_similarity=0.0) == []
        assert [m.landmark_index for m in db.query(q[:1], min_similarity=0.0)] == [0]
    with pytest.raises(ValueError, match="no descriptor rows"):
        LocationDatabase().add(landmark(0, np.zeros((0, 225))))


def test_changing_gabor_alphas_rebuilds_the_graph():
    rng = np.random.default_rng(4)
    rows = list(rng.lognormal(0, 1, (300, 48)))
    db = database(rows, HNSW, "gabor", np.ones(48))
    db.query(rows[0], min_similarity=0.0)
    assert db.graph_bytes() is not None
    db.alphas = np.linspace(0.5, 2, 48)
    assert db.graph_bytes() is None
    exact = database(rows, IndexParams(kind="exact"), "gabor", db.alphas)
    assert pairs(db.query(rows[7], min_similarity=0.5)) == pairs(exact.query(rows[7], min_similarity=0.5))


def grow_like_the_frontend(rng, params: IndexParams) -> tuple[LocationDatabase, list[np.ndarray]]:
    """Landmarks added one by one with queries in between, as slam.frontend grows the database."""
    base = smooth_patches(rng, 250)
    db = LocationDatabase("patch", None, params)
    batches = []
    for i, b in enumerate(base):
        db.add(landmark(i, unit(b + 0.3 * smooth_patches(rng, 1 + i % 4, 1.0))))
        if i % 10 == 9:  # a keyframe's query against what has been learned so far
            q = unit(base[rng.integers(0, i + 1, 15)] + 0.4 * smooth_patches(rng, 15, 1.0))
            batches.append(np.concatenate([q, smooth_patches(rng, 15)]))
            db.query(batches[-1], min_similarity=0.8, allowed=np.arange(len(db)) < len(db) - 5)
    return db, batches


def write_map(path, db: LocationDatabase, location_index: dict | None) -> None:
    """The map file as slam.pipeline writes it: run info, then the front end's stage."""
    with MapWriter(path) as w:
        w.write_run_info("test", CAMERA, {"frontend": {"descriptor": "patch"}}, None)
        w.write_frontend("test", anchor_keyframes(db.landmarks), db.landmarks, [], None, None, location_index)


def anchor_keyframes(landmarks: list[Landmark]) -> list[Keyframe]:
    """A keyframe for each landmark's anchor: a map's references must hold."""
    anchors = max((lm.keyframe for lm in landmarks), default=-1) + 1
    return [Keyframe(k, k, float(k), np.eye(4), None, 0.0) for k in range(anchors)]


@pytest.mark.parametrize("kind", ["exact", "hnsw"])
def test_database_rebuilt_from_the_map_answers_bit_for_bit(tmp_path, kind):
    db, batches = grow_like_the_frontend(np.random.default_rng(5), IndexParams(kind=kind))
    write_map(tmp_path / "map.db", db, db.index.to_dict())
    loaded = load_location_database(tmp_path / "map.db")
    assert loaded.index == db.index and len(loaded) == len(db) and loaded.num_rows == db.num_rows
    allowed = np.arange(len(db)) < len(db) - 5
    for q in batches:
        for kw in ({}, {"allowed": allowed}):
            again = loaded.query(q, min_similarity=0.8, top_k=3, **kw)
            assert again == db.query(q, min_similarity=0.8, top_k=3, **kw)  # floats compared exactly
        np.testing.assert_array_equal(loaded.similarities(q), db.similarities(q))
    # the graph grown landmark by landmark is the graph built from the whole map at once
    assert loaded.graph_bytes() == db.graph_bytes()
    assert (db.graph_bytes() is not None) == (kind == "hnsw")


def test_a_pipeline_maps_database_survives_save_and_reload(small_hallway_map, tmp_path):
    data = load_map(small_hallway_map)
    assert data.location_index == IndexParams().to_dict()  # what the front end searched with
    rows = np.concatenate([np.atleast_2d(lm.descriptors) for lm in data.landmarks])
    views = [len(np.atleast_2d(lm.descriptors)) for lm in data.landmarks]
    owner = np.repeat(np.arange(len(data.landmarks)), views)
    batches = [rows[i : i + 30] for i in range(0, len(rows), 30)]
    for kind in ("exact", "hnsw"):
        data.location_index = IndexParams(kind=kind).to_dict()
        before = location_database(data, small_hallway_map)
        assert before.descriptor == "patch" and len(before) == len(data.landmarks) > 20
        answers = [before.query(q, min_similarity=0.8, top_k=3) for q in batches]
        # every stored row finds its own landmark (similarity 1), with the graph too
        found = {(30 * b + m.query_index, m.landmark_index) for b, a in enumerate(answers) for m in a}
        assert all((r, owner[r]) in found for r in range(len(rows)))
        save_map(tmp_path / f"{kind}.db", data)
        after = load_location_database(tmp_path / f"{kind}.db")
        assert [after.query(q, min_similarity=0.8, top_k=3) for q in batches] == answers
        assert after.graph_bytes() == before.graph_bytes()


def test_the_front_ends_default_index_is_recorded(tmp_path):
    db, batches = grow_like_the_frontend(np.random.default_rng(6), IndexParams())
    write_map(tmp_path / "map.db", db, None)  # as the pipeline writes it: nothing passed
    loaded = load_location_database(tmp_path / "map.db")
    assert loaded.index == IndexParams()
    assert loaded.query(batches[-1], min_similarity=0.8) == db.query(batches[-1], min_similarity=0.8)


def test_gabor_map_rebuilds_with_its_alphas(tmp_path):
    rng = np.random.default_rng(7)
    rows = rng.lognormal(0, 1, (40, 2, 48))
    alphas = fit_alphas(rows.reshape(-1, 48))
    db = database(list(rows), HNSW, "gabor", alphas)
    data = MapData(
        source="test", camera=CAMERA, config={"frontend": {"descriptor": "gabor"}},
        landmarks=db.landmarks, descriptor_alphas=alphas, location_index=HNSW.to_dict(),
        keyframes=anchor_keyframes(db.landmarks),
    )  # fmt: skip
    save_map(tmp_path / "map.db", data)
    loaded = load_location_database(tmp_path / "map.db")
    assert loaded.descriptor == "gabor"
    np.testing.assert_array_equal(loaded.alphas, alphas)
    q = rows[:10, 0] * rng.lognormal(0, 0.1, (10, 48))
    assert loaded.query(q, min_similarity=0.5) == db.query(q, min_similarity=0.5)


def test_version_1_map_loads_with_exact_search(tmp_path):
    rng = np.random.default_rng(8)
    db = database(list(unit(rng.normal(size=(20, 2, 225)))), IndexParams(kind="exact"))
    path = tmp_path / "v1.db"
    write_map(path, db, None)
    with sqlite3.connect(path) as conn:  # a file written before schema version 2
        conn.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
        conn.execute("DELETE FROM meta WHERE key = 'location_index'")
    loaded = load_location_database(path)
    assert loaded.index.kind == "exact"
    q = db.landmarks[3].descriptors
    assert loaded.query(q, min_similarity=0.5) == db.query(q, min_similarity=0.5)


def test_bad_map_files_name_the_file_and_the_problem(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not a map" * 20)
    with pytest.raises(MapFileError, match=r"junk\.db: not a readable map file"):
        load_location_database(junk)
    db = database(list(unit(np.random.default_rng(9).normal(size=(5, 225)))), IndexParams(kind="exact"))
    path = tmp_path / "odd.db"
    write_map(path, db, {"kind": "annoy"})
    # refused as the map is read, with the meta key named
    with pytest.raises(MapFileError, match=r"odd\.db: table meta, column location_index: unknown index"):
        load_location_database(path)
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE meta SET value = '0' WHERE key = 'schema_version'")
    with pytest.raises(MapFileError, match=r"odd\.db: map schema version 0, this toolkit reads versions 1"):
        load_location_database(path)


def test_unknown_descriptor_kind_is_refused():
    with pytest.raises(ValueError, match="unknown descriptor 'gabr'; choose one of patch, gabor, sift"):
        LocationDatabase("gabr")


def test_dct_basis_is_an_orthonormal_low_frequency_basis_that_keeps_real_patches(corridor):
    basis = dct_basis(225, 64)
    assert basis.shape == (225, 64)
    np.testing.assert_allclose(basis.T @ basis, np.eye(64), atol=1e-12)
    np.testing.assert_allclose(basis.sum(axis=0), 0, atol=1e-12)  # no constant: descriptors are zero-mean
    patch = np.outer(np.cos(np.pi * (2 * np.arange(15) + 1) / 30), np.ones(15)).ravel()  # u = 1, v = 0
    # the lowest frequencies come first: (u, v) = (0, 1), then (1, 0)
    np.testing.assert_allclose(np.abs(unit(patch) @ basis)[:3], [0, 1, 0], atol=1e-12)
    stored, _ = corridor["patch"]
    kept = ((stored @ basis) ** 2).sum(axis=1)  # unit rows: the fraction of their energy in the graph
    assert np.median(kept) >= 0.95
    assert dct_basis(128, 64) is None and dct_basis(225, 0) is None and dct_basis(64, 64) is None


def test_graph_projection_has_the_same_bits_alone_or_in_a_batch():
    # the persistence contract: rows projected one keyframe's batch at a time (front end) or all
    # at once (a map rebuilt) enter the graph with the same bits
    rows = smooth_patches(np.random.default_rng(10), 301)
    graph = HnswRows(225, "ip", HNSW, dct_basis(225, 64))
    whole = graph._graph_space(rows)
    assert whole.shape == (301, 64) and whole.dtype == np.float32
    assert np.array_equal(whole, np.concatenate([graph._graph_space(rows[i : i + 1]) for i in range(301)]))
    assert np.array_equal(
        whole, np.concatenate([graph._graph_space(rows[i : i + 7]) for i in range(0, 301, 7)])
    )
    shifted = np.empty(rows.size + 1)[1:].reshape(rows.shape)  # 8 bytes off the allocation's alignment
    shifted[:] = rows
    assert np.array_equal(whole, graph._graph_space(shifted))


def test_patch_graph_is_low_dimensional_and_gabor_graph_is_not():
    rng = np.random.default_rng(11)
    patch = database([unit(b + 0.2 * smooth_patches(rng, 3, 1.0)) for b in smooth_patches(rng, 50)], HNSW)
    patch.query(patch.landmarks[0].descriptors, min_similarity=0.5)
    assert patch._graph.index.d == 64
    full = database([lm.descriptors for lm in patch.landmarks], IndexParams(kind="hnsw", graph_dims=0))
    full.query(patch.landmarks[0].descriptors, min_similarity=0.5)
    assert full._graph.index.d == 225
    gabor = database(list(rng.lognormal(0, 1, (50, 48))), HNSW, "gabor", np.ones(48))
    gabor.query(gabor.landmarks[0].descriptors, min_similarity=0.0)
    assert gabor._graph.index.d == 48
    with pytest.raises(ValueError, match="graph_dims must be a non-negative integer"):
        IndexParams(graph_dims=-1)


def test_maps_written_before_graph_dims_rebuild_their_full_row_graph(tmp_path):
    legacy_params = IndexParams(kind="hnsw", graph_dims=0, m_wide=0)
    db, batches = grow_like_the_frontend(np.random.default_rng(12), legacy_params)
    assert db._graph.index.d == 225 and db._graph.index.hnsw.nb_neighbors(1) == 16  # M 16, as then
    legacy = {k: v for k, v in db.index.to_dict().items() if k not in ("graph_dims", "m_wide")}  # old writer
    assert IndexParams.from_dict(legacy) == legacy_params
    write_map(tmp_path / "map.db", db, legacy)
    loaded = load_location_database(tmp_path / "map.db")
    assert loaded.index == db.index
    assert [loaded.query(q, min_similarity=0.8) for q in batches] == [
        db.query(q, min_similarity=0.8) for q in batches
    ]
    assert loaded.graph_bytes() == db.graph_bytes()


def test_a_prefix_mask_searches_a_row_range_with_the_bitmaps_answer():
    rng = np.random.default_rng(13)
    base = smooth_patches(rng, 400)
    rows = [unit(b + 0.3 * smooth_patches(rng, 1 + i % 3, 1.0)) for i, b in enumerate(base)]
    exact, ann = database(rows, IndexParams(kind="exact")), database(rows, HNSW)
    q = unit(base[rng.integers(0, 400, 30)] + 0.3 * smooth_patches(rng, 30, 1.0))
    allowed = np.arange(400) < 380  # all but the most recent landmarks, as the loop closer asks
    first_excluded_row = sum(len(r) for r in rows[:380])
    assert ann._allowed_rows(allowed) == first_excluded_row
    a = ann.query(q, min_similarity=0.5, top_k=3, allowed=allowed)
    assert a and all(m.landmark_index < 380 for m in a)
    e = exact.query(q, min_similarity=0.5, top_k=3, allowed=allowed)
    assert [(m.query_index, m.landmark_index, m.view) for m in a] == [
        (m.query_index, m.landmark_index, m.view) for m in e
    ]
    np.testing.assert_allclose([m.similarity for m in a], [m.similarity for m in e], rtol=0, atol=1e-12)
    # the range filter and a bitmap of the same rows propose the same candidates
    bitmap = np.arange(ann.num_rows) < first_excluded_row
    np.testing.assert_array_equal(
        ann._graph.search(q, 24, first_excluded_row), ann._graph.search(q, 24, bitmap)
    )
    assert ann.query(q, min_similarity=0.5, allowed=np.zeros(400, bool)) == []


def test_a_search_split_over_threads_proposes_what_one_thread_does(monkeypatch):
    rng = np.random.default_rng(15)
    base = smooth_patches(rng, 600)
    rows = [unit(b + 0.3 * smooth_patches(rng, 1 + i % 3, 1.0)) for i, b in enumerate(base)]
    ann = database(rows, HNSW)
    q = unit(base[rng.integers(0, 600, 40)] + 0.3 * smooth_patches(rng, 40, 1.0))
    answer = ann.query(q, min_similarity=0.5)  # (builds the graph)
    graph_q = ann._graph_rows(q)
    ann._graph.threads = 1
    one = ann._graph.search(graph_q, 24, 900)
    assert ann.query(q, min_similarity=0.5) == answer
    for threads in (2, 3, 4, 40):  # 40 threads for 40 rows: one row each
        ann._graph.threads = threads
        np.testing.assert_array_equal(ann._graph.search(graph_q, 24, 900), one)
        assert ann.query(q, min_similarity=0.5) == answer
    # the automatic split: the cores, at most 4 threads and OMP_NUM_THREADS, 8 rows or more a thread
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: set(range(8)), raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert [search_threads(n) for n in (1, 8, 15, 16, 30, 100)] == [1, 1, 1, 2, 3, 4]
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert search_threads(100) == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert search_threads(100) == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "3,1")  # OpenMP's nested form: the outer level counts
    assert search_threads(100) == 3
    for ignored in ("", "0", "abc", "\u00b2", "-2"):  # not an OpenMP thread count
        monkeypatch.setenv("OMP_NUM_THREADS", ignored)
        assert search_threads(100) == 4
    ann._graph.threads = None
    assert ann.query(q, min_similarity=0.5) == answer


class _SlowOrFailingSearch:
    """Stands in for a faiss index: the calling thread's chunk fails, the workers' take a while."""

    def __init__(self, caller: int) -> None:
        self.caller, self.finished = caller, []

    def search(self, rows, k, params=None):
        if threading.get_ident() == self.caller:
            raise KeyboardInterrupt
        time.sleep(0.2)
        self.finished.append(len(rows))
        return None, np.zeros((len(rows), k), np.int64)


def test_a_split_search_waits_for_its_threads_and_searches_alone_at_shutdown(monkeypatch):
    rng = np.random.default_rng(16)
    rows = [unit(b[None]) for b in smooth_patches(rng, 300)]
    ann = database(rows, HNSW)
    q = rows[0].repeat(32, axis=0)
    ann.query(q, min_similarity=0.5)  # builds the graph
    graph, real = ann._graph, ann._graph.index
    graph.threads = 4
    expected = graph.search(ann._graph_rows(q), 8)
    # an interrupt in the caller's chunk: the search ends only once the other three have
    graph.index = _SlowOrFailingSearch(threading.get_ident())
    with pytest.raises(KeyboardInterrupt):
        graph.search(ann._graph_rows(q), 8)
    assert graph.index.finished == [8, 8, 8]
    # at interpreter shutdown no new thread can start: the calling thread searches every chunk

    class ShutDown:
        def submit(self, *args):
            raise RuntimeError("cannot schedule new futures after interpreter shutdown")

    graph.index = real
    monkeypatch.setattr("landmarks.index._search_pool", lambda: ShutDown())
    np.testing.assert_array_equal(graph.search(ann._graph_rows(q), 8), expected)


def sift_like(rng: np.random.Generator, real: np.ndarray, n: int) -> np.ndarray:
    """RootSIFT-like rows from a Gaussian fitted to ``real`` ones (benchmarks/speed/bench_database.py)."""
    w, v = np.linalg.eigh(np.cov(real.T))
    z = real.mean(axis=0) + rng.standard_normal((n, real.shape[1])) @ (v * np.sqrt(np.clip(w, 0, None))).T
    h = np.maximum(z, 0.0) ** 2  # the histogram, then OpenCV's normalization and the square root
    h = np.minimum(h / np.linalg.norm(h, axis=1, keepdims=True), 0.2)
    h = np.floor(np.minimum(512 * h / np.linalg.norm(h, axis=1, keepdims=True), 255))
    return np.sqrt(h / h.sum(axis=1, keepdims=True))


def test_sift_graph_is_wider_connected_and_finds_the_exact_top_3_of_real_rows(corridor):
    # the keyframe recognizer's query: every row's top 3 landmarks, no bound; the corridor's
    # reference rows hidden among 3000 RootSIFT-like landmarks of 3 views
    rng = np.random.default_rng(14)
    stored, batches = corridor["sift"]
    fill = sift_like(rng, stored, 9000).reshape(3000, 3, 128)
    rows = list(fill) + list(stored)
    exact, ann = database(rows, IndexParams(kind="exact"), "sift"), database(rows, HNSW, "sift")
    rec, total = recall(exact, ann, batches, -np.inf)
    assert total == 3 * sum(len(q) for q in batches)
    # measured 0.9968 (fill seeds 0-2: 0.9968-0.9984); at M 16 0.9880 (0.9824-0.9856)
    assert rec >= 0.99
    hnsw = ann._graph.index.hnsw
    assert ann._graph.index.d == 128 and hnsw.nb_neighbors(1) == 24 and hnsw.nb_neighbors(0) == 48
    # 64-wide (patch, DCT) and 48-wide (gabor) graphs keep M 16
    assert [HNSW.graph_m(w) for w in (48, 64, 65, 128, 225)] == [16, 16, 24, 24, 24]


def test_maps_written_before_m_wide_rebuild_their_m_16_sift_graph(tmp_path):
    rng = np.random.default_rng(15)
    rows = sift_like(rng, sift_like(rng, np.abs(rng.normal(size=(400, 128))), 400), 600).reshape(200, 3, 128)
    before = IndexParams(kind="hnsw", m_wide=0)
    db = database(list(rows), before, "sift")
    q = rows[:30, 0]
    answer = db.query(q, min_similarity=-np.inf)
    assert db._graph.index.hnsw.nb_neighbors(1) == 16
    legacy = {k: v for k, v in before.to_dict().items() if k != "m_wide"}  # has graph_dims, not m_wide
    assert IndexParams.from_dict(legacy) == before
    with MapWriter(tmp_path / "map.db") as w:
        w.write_run_info("test", CAMERA, {"frontend": {"descriptor": "sift"}}, None)
        w.write_frontend("test", anchor_keyframes(db.landmarks), db.landmarks, [], None, None, legacy)
    loaded = load_location_database(tmp_path / "map.db")
    assert loaded.descriptor == "sift" and loaded.index == before
    assert loaded.query(q, min_similarity=-np.inf) == answer
    assert loaded.graph_bytes() == db.graph_bytes()
    with pytest.raises(ValueError, match="m_wide must be a non-negative integer"):
        IndexParams(m_wide=-1)


def test_graph_uses_the_avx2_kernels_so_every_x86_cpu_builds_the_same_graph():
    faiss = pytest.importorskip("faiss")
    config = getattr(faiss, "SIMDConfig", None)
    if config is None or not config.has_dynamic_dispatch():
        pytest.skip("this faiss build has no run-time SIMD dispatch: its kernels are fixed")
    levels = (faiss.SIMDLevel_AVX512, faiss.SIMDLevel_AVX512_VPOPCNT)
    wider = [lv for lv in levels if config.is_simd_level_available(lv)]
    if not wider:
        pytest.skip("this CPU has no SIMD level above AVX2 to compare with")
    hist = np.random.default_rng(0).gamma(1.0, size=(2000, 128))
    rows = np.sqrt(hist / hist.sum(axis=1, keepdims=True))  # RootSIFT-like unit rows
    params = IndexParams(kind="hnsw")

    def graph_at(level: int) -> bytes:
        fp16, ip = faiss.ScalarQuantizer.QT_fp16, faiss.METRIC_INNER_PRODUCT
        index = faiss.IndexHNSWSQ(128, fp16, params.graph_m(128), ip)
        index.hnsw.efConstruction = params.ef_construction
        before = config.get_level()
        config.set_level(level)
        try:
            for row in rows.astype(np.float32):
                index.add(row[None])
        finally:
            config.set_level(before)
        return faiss.serialize_index(index).tobytes()

    ours = HnswRows(128, "ip", params)
    ours.add(rows)
    avx2 = graph_at(faiss.SIMDLevel_AVX2)
    assert ours.to_bytes() == avx2
    assert graph_at(wider[-1]) != avx2  # the kernels do round differently: the pin is what makes it equal
    assert config.get_level() == config.auto_detect_simd_level()  # the caller's level is restored

"""The map file: one SQLite database per run.

Arrays are stored as ``.npy`` bytes (``numpy.save`` with ``allow_pickle=False``) and read back with
pickling disabled, so a map file can never execute code.  The run is written in stages, each in
its own transaction (run info, then front end, then back end, then the summary): an interrupted
run leaves the stages committed so far readable.

Schema versions: 3 adds the column ``factors.hypothesis``, the loop hypothesis a loop factor
comes from (version-2 and older files pair them by order, as they were written: the accepted
hypotheses' factors in hypothesis order).  2 adds the meta key ``location_index``, the parameters
of the location database's vector index (:class:`landmarks.index.IndexParams`), so that
:func:`load_location_database` rebuilds the database the run searched (the HNSW graph is a
function of the rows and these parameters, so it is rebuilt, not stored).  Version-1 files load
as before; their runs searched exactly, and so does their rebuilt database.

Wall-line factors (``slam run --wall-lines on``) have their own table, ``wall_line_factors``: one
row per factor (keyframe, model line, the line's visible 3D end points, the image segment, noise,
chi-square after optimization), enough to rebuild each :func:`slam.walls.line_factors.wall_line_factor`.
Walls from depth (``--wall-source depth``) likewise: ``wall_planes`` holds the optimized walls
(``OrientedPlane3`` coefficients ``(n, d)``, world frame) and ``wall_plane_factors`` one row per
``OrientedPlane3Factor`` (keyframe, wall, the measured camera-frame plane, its sigmas, chi-square
after optimization).  Files written before the tables existed have none of these to read.

A map made by ``slam run --map`` holds two or more sessions: the meta key ``sessions`` lists, in
keyframe order, each session's source and keyframe range (``first_keyframe``, ``keyframes``);
a file without it is one session.
"""

from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from geometry.camera import PinholeCamera
from geometry.walls import WallModel
from landmarks import Landmark, LocationDatabase
from landmarks.index import IndexParams
from slam.map.read import (
    OLDEST_SCHEMA_VERSION,
    RENAMED_SUMMARY_KEYS,
    SCHEMA_VERSION,
    read_tables,
    with_old_summary_keys,
)
from slam.map.validate import RowChecker
from slam.types import (
    Factor,
    Keyframe,
    LoopHypothesis,
    MapData,
    MapFileError,
    WallLineFactor,
    WallPlaneFactor,
    from_npy,
    to_npy,
)

# the types are defined in slam.types and named here too, beside the file's reader and writer
__all__ = [
    "OLDEST_SCHEMA_VERSION",
    "RENAMED_SUMMARY_KEYS",
    "SCHEMA_VERSION",
    "MapData",
    "MapFileError",
    "MapWriter",
    "WallLineFactor",
    "WallPlaneFactor",
    "check_map",
    "from_npy",
    "load_location_database",
    "load_map",
    "location_database",
    "save_map",
    "to_npy",
    "with_old_summary_keys",
]  # fmt: skip


SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE keyframes (
    id INTEGER PRIMARY KEY, frame_index INTEGER NOT NULL, timestamp REAL NOT NULL,
    image_ref TEXT NOT NULL, path_length REAL NOT NULL, num_regions INTEGER NOT NULL,
    odometry_pose BLOB NOT NULL, optimized_pose BLOB, gt_pose BLOB);
CREATE TABLE landmarks (
    id INTEGER PRIMARY KEY, keyframe INTEGER NOT NULL REFERENCES keyframes(id),
    detector TEXT NOT NULL, center BLOB NOT NULL, shape BLOB NOT NULL, scale REAL NOT NULL,
    saliency REAL NOT NULL, descriptors BLOB NOT NULL, view_transforms BLOB NOT NULL,
    patch BLOB NOT NULL, image_T_patch BLOB NOT NULL,
    points_patch BLOB NOT NULL, points_3d BLOB NOT NULL, observations BLOB NOT NULL,
    place TEXT NOT NULL, distinctive INTEGER NOT NULL);
CREATE TABLE walls (
    id INTEGER PRIMARY KEY, x0 REAL, y0 REAL, x1 REAL, y1 REAL, height REAL, name TEXT);
CREATE TABLE factors (
    id INTEGER PRIMARY KEY, kind TEXT NOT NULL, key_a INTEGER NOT NULL, key_b INTEGER,
    measurement BLOB NOT NULL, covariance BLOB NOT NULL, robust TEXT NOT NULL,
    active INTEGER NOT NULL, chi2 REAL, hypothesis INTEGER);
CREATE TABLE wall_line_factors (
    id INTEGER PRIMARY KEY, keyframe INTEGER NOT NULL, line INTEGER NOT NULL, points3d BLOB NOT NULL,
    segment BLOB NOT NULL, sigma_px REAL NOT NULL, huber_px REAL, residual_px REAL, chi2 REAL);
CREATE TABLE wall_planes (id INTEGER PRIMARY KEY, coefficients BLOB NOT NULL);
CREATE TABLE wall_plane_factors (
    id INTEGER PRIMARY KEY, keyframe INTEGER NOT NULL, wall INTEGER NOT NULL REFERENCES wall_planes(id),
    plane BLOB NOT NULL, sigmas BLOB NOT NULL, chi2 REAL);
CREATE TABLE loop_hypotheses (
    id INTEGER PRIMARY KEY, query INTEGER NOT NULL, match INTEGER NOT NULL,
    num_tentative INTEGER, num_verified_landmarks INTEGER, num_points INTEGER, num_inliers INTEGER,
    rmse_px REAL, score REAL, accepted INTEGER NOT NULL, reason TEXT NOT NULL,
    relative_pose BLOB, covariance BLOB, landmark_ids TEXT NOT NULL, in_graph INTEGER NOT NULL);
"""


class MapWriter:
    """Writes a run into a new map file stage by stage, one transaction per stage."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.exists():
            self.path.unlink()
        self.conn = sqlite3.connect(self.path)
        with self.conn:
            self.conn.executescript(SCHEMA)
            self.conn.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            self.conn.execute("INSERT INTO meta VALUES ('complete', 'false')")

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> MapWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _meta(self, key: str, value) -> None:
        self.conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, json.dumps(value)))

    def write_run_info(
        self,
        source: str,
        camera: PinholeCamera,
        config: dict,
        walls: WallModel | None,
        metadata: dict | None = None,
    ) -> None:
        with self.conn:
            self._meta("source", source)
            self._meta("camera", camera.to_dict())
            self._meta("config", config)
            self._meta("metadata", metadata or {})
            for i, w in enumerate(walls.walls if walls else []):
                self.conn.execute(
                    "INSERT INTO walls VALUES (?, ?, ?, ?, ?, ?, ?)", (i, *w.start, *w.end, w.height, w.name)
                )
            if walls and walls.doors:  # a meta key, not a table: readers of version 2 ignore it
                self._meta("wall_doors", walls.to_dict()["doors"])

    def write_frontend(
        self,
        source: str,
        keyframes: list[Keyframe],
        landmarks: list[Landmark],
        hypotheses: list[LoopHypothesis],
        descriptor_alphas: np.ndarray | None = None,
        trifocal_rejections: list[dict] | None = None,
        location_index: dict | None = None,
        sessions: list[dict] | None = None,
    ) -> None:
        """Keyframes, landmarks and loop hypotheses; ``descriptor_alphas`` (seed 000's Gabor distance
        scales, plain JSON numbers: exact round trip), the trifocal check's rejections and the
        location database's index parameters (default: :class:`IndexParams`'s, the front end's)."""
        with self.conn:
            self._meta("location_index", location_index or IndexParams().to_dict())
            if descriptor_alphas is not None:
                self._meta("descriptor_alphas", [float(a) for a in descriptor_alphas])
            self._meta("trifocal_rejections", trifocal_rejections or [])
            if sessions:
                self._meta("sessions", sessions)
            sources = {k.id: source for k in keyframes}
            for sess in sessions or []:
                for i in range(sess["first_keyframe"], sess["first_keyframe"] + sess["keyframes"]):
                    sources[i] = sess["source"]
            self.conn.executemany(
                "INSERT INTO keyframes VALUES (?, ?, ?, ?, ?, ?, ?, NULL, ?)",
                [
                    (
                        k.id,
                        k.frame_index,
                        k.timestamp,
                        f"{sources[k.id]}#{k.frame_index}",
                        k.path_length,
                        k.num_regions,
                        to_npy(k.odometry_pose),
                        to_npy(k.gt_pose),
                    )
                    for k in keyframes
                ],
            )
            self.conn.executemany(
                "INSERT INTO landmarks VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (
                        lm.id,
                        lm.keyframe,
                        lm.region.detector,
                        to_npy(lm.region.center),
                        to_npy(lm.region.shape),
                        lm.region.scale,
                        lm.region.saliency,
                        to_npy(lm.descriptors),
                        to_npy(lm.view_transforms),
                        to_npy(lm.patch.pixels),
                        to_npy(lm.patch.image_T_patch),
                        to_npy(lm.points_patch),
                        to_npy(lm.points_3d),
                        to_npy(
                            np.array([[k, *xy] for k, xy in sorted(lm.observations.items())]).reshape(-1, 3)
                        ),
                        lm.place,
                        int(lm.distinctive),
                    )
                    for lm in landmarks
                ],
            )
            self.conn.executemany(
                "INSERT INTO loop_hypotheses VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (
                        i,
                        h.query,
                        h.match,
                        h.num_tentative,
                        h.num_verified_landmarks,
                        h.num_points,
                        h.num_inliers,
                        h.rmse_px,
                        h.score,
                        int(h.accepted),
                        h.reason,
                        to_npy(h.relative_pose),
                        to_npy(h.covariance),
                        json.dumps(h.landmark_ids),
                        int(h.accepted),
                    )
                    for i, h in enumerate(hypotheses)
                ],
            )

    def write_backend(
        self,
        factors: list[Factor],
        optimized_poses: list[np.ndarray],
        loops_in_graph: list[bool],
        wall_line_factors: Sequence[WallLineFactor] = (),
        wall_planes: Sequence[np.ndarray] = (),
        wall_plane_factors: Sequence[WallPlaneFactor] = (),
    ) -> None:
        with self.conn:
            planes = [(i, to_npy(np.asarray(w, float))) for i, w in enumerate(wall_planes)]
            self.conn.executemany("INSERT INTO wall_planes VALUES (?, ?)", planes)
            self.conn.executemany(
                "INSERT INTO wall_plane_factors VALUES (?, ?, ?, ?, ?, ?)",
                [(i, f.keyframe, f.wall, to_npy(f.plane), to_npy(f.sigmas), f.chi2)
                 for i, f in enumerate(wall_plane_factors)],
            )  # fmt: skip
            self.conn.executemany(
                "INSERT INTO wall_line_factors VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(i, f.keyframe, f.line, to_npy(f.points3d), to_npy(f.segment), f.sigma_px, f.huber_px,
                  f.residual_px, f.chi2) for i, f in enumerate(wall_line_factors)],
            )  # fmt: skip
            self.conn.executemany(
                "INSERT INTO factors VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (
                        i,
                        f.kind,
                        f.keys[0],
                        f.keys[1] if len(f.keys) > 1 else None,
                        to_npy(f.measurement),
                        to_npy(f.covariance),
                        f.robust,
                        int(f.active),
                        f.chi2,
                        f.hypothesis,
                    )
                    for i, f in enumerate(factors)
                ],
            )
            self.conn.executemany(
                "UPDATE keyframes SET optimized_pose = ? WHERE id = ?",
                [(to_npy(T), i) for i, T in enumerate(optimized_poses)],
            )
            self.conn.executemany(
                "UPDATE loop_hypotheses SET in_graph = ? WHERE id = ?",
                [(int(v), i) for i, v in enumerate(loops_in_graph)],
            )

    def write_summary(self, summary: dict) -> None:
        with self.conn:
            self._meta("summary", summary)
            self.conn.execute("UPDATE meta SET value = 'true' WHERE key = 'complete'")


def save_map(path: str | Path, data: MapData) -> None:
    """Write a whole :class:`MapData` (used for exports and tests; runs write stage by stage)."""
    with MapWriter(path) as w:
        w.write_run_info(data.source, data.camera, data.config, data.walls, data.metadata)
        w.write_frontend(
            data.source, data.keyframes, data.landmarks, data.hypotheses, data.descriptor_alphas,
            data.trifocal_rejections, data.location_index, data.sessions,
        )  # fmt: skip
        if data.optimized_poses is not None:
            w.write_backend(data.factors, data.optimized_poses, data.loops_in_graph, data.wall_line_factors,
                            data.wall_planes, data.wall_plane_factors)  # fmt: skip
        w.write_summary(data.summary)


def load_map(path: str | Path) -> MapData:
    """Read a map file, every row checked (:mod:`slam.map.validate`).

    Raises :class:`MapFileError` naming the file and the problem: for a damaged row, its table,
    row id and column.
    """
    return read_checked(path, RowChecker(path))


def check_map(path: str | Path, with_data: bool = False):
    """Every problem of the map file ``path``, found in one pass (the ``slam check`` command).

    Returns the list of :class:`slam.map.validate.Problem` (empty for a sound file) and, with
    ``with_data``, also the :class:`MapData` of the rows that passed.  A file that cannot be opened
    as a map at all (not SQLite, no meta table, an unknown schema version) raises
    :class:`MapFileError` as :func:`load_map` does.
    """
    checker = RowChecker(path, collect=True)
    data = read_checked(path, checker)
    return (checker.problems, data) if with_data else checker.problems


def read_checked(path: str | Path, checker: RowChecker) -> MapData:
    """The map file ``path`` read through ``checker`` (which raises or collects each problem)."""
    path = Path(path)
    if not path.is_file():
        raise MapFileError(f"{path}: no such map file")
    # A run killed inside a transaction leaves a hot rollback journal beside the file; only a
    # connection that may write can roll it back to the last committed state.
    journal = path.with_name(path.name + "-journal")
    writable = journal.exists() and os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)
    try:
        # as_uri() percent-encodes '#', '?' and '%', which a raw "file:" URI would read as its own syntax
        read_only = f"{path.resolve().as_uri()}?mode=ro"
        conn = sqlite3.connect(path) if writable else sqlite3.connect(read_only, uri=True)
        try:
            return read_tables(conn, path, checker)
        finally:
            conn.close()
    except sqlite3.DatabaseError as exc:
        hint = " (an interrupted write left a journal this user cannot roll back)" if journal.exists() else ""
        raise MapFileError(f"{path}: not a readable map file ({exc}){hint}") from exc


def location_database(data: MapData, path: str | Path = "map") -> LocationDatabase:
    """The location database of a map: its landmarks in id order (the order the front end added
    them), its descriptor, alphas and index parameters; queries answer as during the run.

    ``path`` names the file in errors (:class:`MapFileError`).
    """
    descriptor = (data.config.get("frontend") or {}).get("descriptor", "patch")
    try:
        db = LocationDatabase(descriptor, data.descriptor_alphas, IndexParams.from_dict(data.location_index))
        if descriptor == "gabor" and data.landmarks and data.descriptor_alphas is None:
            raise ValueError("gabor landmarks but no descriptor_alphas to compare them")
        for lm in data.landmarks:
            db.add(lm)
    except (TypeError, ValueError) as exc:
        raise MapFileError(f"{path}: cannot rebuild the location database ({exc})") from exc
    return db


def load_location_database(path: str | Path) -> LocationDatabase:
    """:func:`location_database` of the map file ``path`` (raises :class:`MapFileError`)."""
    return location_database(load_map(path), path)

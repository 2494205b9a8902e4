"""A map file's tables read into :class:`slam.types.MapData`, every row through a
:class:`slam.map.validate.RowChecker`: the only place where map rows become values.

The checks are in the order a reader meets the file: the meta keys (schema version, camera, the
JSON values), then each table's columns, then the references between tables, which need every
table's ids.  What each column must hold is written once, in the ``_COLUMNS`` tables below.
"""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import numpy as np

from geometry.camera import PinholeCamera
from geometry.walls import WallModel
from landmarks import Landmark, Patch, Region
from landmarks.gabor import DESCRIPTOR_NAME as GABOR
from landmarks.index import IndexParams
from landmarks.patch_descriptor import PATCH_DESCRIPTORS
from slam.map.validate import (
    MAX_BLOB_BYTES,
    Bad,
    RowChecker,
    array,
    covariance,
    flag,
    int_list,
    integer,
    nullable,
    pose,
    read_pose,
    real,
    text,
)
from slam.types import (
    Factor,
    Keyframe,
    LoopHypothesis,
    MapData,
    MapFileError,
    WallLineFactor,
    WallPlaneFactor,
)

__all__ = [
    "FACTOR_KINDS", "OLDEST_SCHEMA_VERSION", "RENAMED_SUMMARY_KEYS", "SCHEMA_VERSION", "read_tables",
    "renamed_summary_keys", "with_old_summary_keys",
]  # fmt: skip

SCHEMA_VERSION = 3
OLDEST_SCHEMA_VERSION = 1
FACTOR_KINDS = ("prior", "odometry", "loop", "relocalization")
MAP_TABLES = frozenset({"meta", "keyframes", "landmarks", "walls", "factors", "loop_hypotheses",
                        "wall_line_factors", "wall_planes", "wall_plane_factors"})  # fmt: skip
GABOR_LENGTH = 48
_MAX_IMAGE_SIDE = 1 << 16  # a camera's width and height: OpenCV's own limit on an image side

# Summary keys spelled "-ise" until the spellings were unified: maps that hold them read with the
# new names, and the command line's JSON prints the old names too, for scripts that read them.
RENAMED_SUMMARY_KEYS = {
    "relocalisations_tried": "relocalizations_tried",
    "relocalisations": "relocalizations",
    "relocalisations_consistent": "relocalizations_consistent",
    "relocalisation_factors_kept": "relocalization_factors_kept",
    "ate_joined_placed_by_one_relocalisation_m": "ate_joined_placed_by_one_relocalization_m",
    "relocalisation_errors_m": "relocalization_errors_m",
}


def with_old_summary_keys(summary: dict) -> dict:
    """``summary`` with each renamed key also under its old name (for the command line's JSON)."""
    old = {o: summary[n] for o, n in RENAMED_SUMMARY_KEYS.items() if n in summary}
    return {**summary, **old}


def renamed_summary_keys(summary: dict) -> dict:
    """``summary`` with the keys spelled "-ise" under their "-ize" names (old maps)."""
    return {RENAMED_SUMMARY_KEYS.get(k, k): v for k, v in summary.items()}


_any_real = nullable(lambda v: real(v, finite=False))  # NaN: "not computed"


def _chi2(value: object) -> float:
    x = real(value, finite=False)
    if x < 0:
        raise Bad(f"chi-square {x} is negative")
    return x


def _positive(value: object) -> float:
    x = real(value)
    if x <= 0:
        raise Bad(f"{x} is not positive (a noise sigma or scale)")
    return x


def _positive_array(*shape: int) -> object:
    def checked(value: object) -> np.ndarray:
        a = array(*shape)(value)
        if (a <= 0).any():
            raise Bad(f"{a.tolist()} are not all positive (sigmas)")
        return a

    return checked


_chi2_or_null = nullable(_chi2)
_KEYFRAME_COLUMNS = {
    "frame_index": integer, "timestamp": real, "path_length": real, "num_regions": integer,
    "odometry_pose": read_pose, "optimized_pose": nullable(pose), "gt_pose": nullable(read_pose),
}  # fmt: skip
_LANDMARK_COLUMNS = {
    "keyframe": integer, "detector": text, "center": array(2), "shape": array(2, 2), "scale": real,
    "saliency": real, "descriptors": array(None, None), "view_transforms": array(None, 3, 3),
    "patch": array(None, None, dtype=np.float32), "image_T_patch": array(3, 3),
    "points_patch": array(None, 2), "points_3d": array(None, 3), "observations": array(None, 3),
    "place": text, "distinctive": flag,
}  # fmt: skip
_FACTOR_COLUMNS = {
    "kind": text, "key_a": integer, "key_b": nullable(integer), "measurement": pose,
    "covariance": covariance, "robust": text, "active": flag, "chi2": _chi2_or_null,
}  # fmt: skip
_HYPOTHESIS_COLUMNS = {
    "query": integer, "match": integer, "num_tentative": nullable(integer),
    "num_verified_landmarks": nullable(integer), "num_points": nullable(integer),
    "num_inliers": nullable(integer), "rmse_px": _any_real, "score": real,
    "accepted": flag, "reason": text, "relative_pose": nullable(pose), "covariance": nullable(covariance),
    "landmark_ids": int_list, "in_graph": flag,
}  # fmt: skip
_WALL_COLUMNS = {"x0": real, "y0": real, "x1": real, "y1": real, "height": real, "name": nullable(text)}
_WALL_LINE_COLUMNS = {
    "keyframe": integer, "line": integer, "points3d": array(2, 3), "segment": array(2, 2),
    "sigma_px": _positive, "huber_px": nullable(_positive), "residual_px": _any_real,
    "chi2": _chi2_or_null,
}  # fmt: skip
_WALL_PLANE_FACTOR_COLUMNS = {
    "keyframe": integer, "wall": integer, "plane": array(4), "sigmas": _positive_array(3),
    "chi2": _chi2_or_null,
}  # fmt: skip


def brief(value: object) -> str:
    return repr(value)[:40]


def _nan(v: float | None) -> float:
    return float("nan") if v is None else v


def read_tables(conn: sqlite3.Connection, path: Path, checker: RowChecker) -> MapData:
    """The map in ``conn`` (the file ``path``), every row through ``checker``."""
    try:
        meta = {k: v for k, v in conn.execute("SELECT key, value FROM meta")}
    except sqlite3.OperationalError as exc:
        raise MapFileError(f"{path}: not a map file (no meta table)") from exc
    try:
        version = int(meta.get("schema_version", "0"))
    except (TypeError, ValueError):
        version = 0
    if not OLDEST_SCHEMA_VERSION <= version <= SCHEMA_VERSION:
        raise MapFileError(
            f"{path}: map schema version {str(meta.get('schema_version'))[:20]}, this toolkit reads versions "
            f"{OLDEST_SCHEMA_VERSION} to {SCHEMA_VERSION}"
        )
    if "camera" not in meta:
        raise MapFileError(f"{path}: incomplete map file (the run stopped before writing its camera)")
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    required = {"keyframes", "landmarks", "walls", "factors", "loop_hypotheses"}
    if required - tables:
        raise MapFileError(
            f"{path}: not a complete map file (no table {', '.join(sorted(required - tables))})"
        )
    _refuse_large_blobs(conn, path, tables, checker)

    data = _meta(meta, path, checker)
    select = _select(conn, path)
    optimized: list[np.ndarray | None] = []
    for r in checker.rows("keyframes", select("keyframes", _KEYFRAME_COLUMNS), _KEYFRAME_COLUMNS):
        data.keyframes.append(
            Keyframe(r["id"], r["frame_index"], r["timestamp"], r["odometry_pose"], r["gt_pose"],
                     r["path_length"], r["num_regions"])
        )  # fmt: skip
        optimized.append(r["optimized_pose"])
    # None: no keyframe, or the back end had not finished
    data.optimized_poses = optimized if optimized and all(T is not None for T in optimized) else None
    if sorted(checker.ids.get("keyframes", ())) != list(range(len(checker.ids.get("keyframes", ())))):
        checker.problem("keyframes", None, "id", "keyframe ids are not 0, 1, 2, ... (the graph's keys)")

    keyframe_ids = checker.ids.get("keyframes", set())
    _landmarks(data, select, checker, keyframe_ids)
    walls = list(checker.rows("walls", select("walls", _WALL_COLUMNS), _WALL_COLUMNS))
    if walls:
        rows = [{"start": (w["x0"], w["y0"]), "end": (w["x1"], w["y1"]), "height": w["height"],
                 "name": w["name"] or ""} for w in walls]  # fmt: skip
        try:
            data.walls = WallModel.from_dict({"walls": rows, "doors": _json(meta, "wall_doors", [], path)})
        except (KeyError, TypeError, ValueError) as exc:
            checker.problem("walls", None, None, str(exc))

    _hypotheses(data, select, checker, keyframe_ids)
    hypothesis_ids = checker.ids.get("loop_hypotheses", set())
    columns = {**_FACTOR_COLUMNS, "hypothesis": nullable(integer)} if version >= 3 else _FACTOR_COLUMNS
    for r in checker.rows("factors", select("factors", columns), columns):
        keys = (r["key_a"],) if r["key_b"] is None else (r["key_a"], r["key_b"])
        ok = r["kind"] in FACTOR_KINDS or _fail(
            checker, "factors", r["id"], "kind", f"unknown kind {r['kind']!r}"
        )
        if ok and (len(keys) == 1) != (r["kind"] == "prior"):
            ok = _fail(checker, "factors", r["id"], "key_b", f"a {r['kind']} factor with {len(keys)} key(s)")
        elif len(keys) == 2 and keys[0] == keys[1]:
            ok = _fail(
                checker, "factors", r["id"], "key_b", f"a factor between keyframe {keys[0]} and itself"
            )
        for column, key in zip(("key_a", "key_b"), keys, strict=False):
            ok &= checker.reference("factors", r["id"], column, key, keyframe_ids, "keyframe")
        hyp = r.get("hypothesis")
        ok &= checker.reference("factors", r["id"], "hypothesis", hyp, hypothesis_ids, "loop hypothesis")
        if ok:
            f = Factor(r["kind"], keys, r["measurement"], r["covariance"], r["robust"], r["active"],
                       _nan(r["chi2"]), hypothesis=hyp)  # fmt: skip
            data.factors.append(f)

    if "wall_line_factors" in tables:  # files written before it have none
        cols = _WALL_LINE_COLUMNS
        for r in checker.rows("wall_line_factors", select("wall_line_factors", cols), cols):
            if checker.reference(
                "wall_line_factors", r["id"], "keyframe", r["keyframe"], keyframe_ids, "keyframe"
            ):
                data.wall_line_factors.append(
                    WallLineFactor(r["keyframe"], r["line"], r["points3d"], r["segment"], r["sigma_px"],
                                   r["huber_px"], _nan(r["residual_px"]), _nan(r["chi2"]))
                )  # fmt: skip
    if "wall_planes" in tables:
        planes = list(checker.rows("wall_planes", select("wall_planes", {"coefficients": array(4)}),
                                   {"coefficients": array(4)}))  # fmt: skip
        plane_ids = {p["id"]: i for i, p in enumerate(planes)}  # factors index the list of walls
        data.wall_planes = [p["coefficients"] for p in planes]
        cols = _WALL_PLANE_FACTOR_COLUMNS
        for r in checker.rows("wall_plane_factors", select("wall_plane_factors", cols), cols):
            ok = checker.reference(
                "wall_plane_factors", r["id"], "keyframe", r["keyframe"], keyframe_ids, "keyframe"
            )
            ok &= checker.reference("wall_plane_factors", r["id"], "wall", r["wall"], plane_ids, "wall plane")
            if ok:
                data.wall_plane_factors.append(
                    WallPlaneFactor(
                        r["keyframe"], plane_ids[r["wall"]], r["plane"], r["sigmas"], _nan(r["chi2"])
                    )
                )  # fmt: skip
    _check_sessions(data, checker)
    if version < 3:
        _pair_loop_factors(data)
    return data


def _pair_loop_factors(data: MapData) -> None:
    """Files before version 3 name no hypothesis on a loop factor: they were written in the same
    order, the accepted hypotheses' factors in hypothesis order (each session's after the last)."""
    accepted = iter([i for i, h in enumerate(data.hypotheses) if h.accepted])
    for f in data.factors:
        if f.kind == "loop":
            f.hypothesis = next(accepted, None)


def _fail(checker: RowChecker, table: str, row: int, column: str, message: str) -> bool:
    checker.problem(table, row, column, message)
    return False


def _select(conn: sqlite3.Connection, path: Path):
    """``select(table, columns)``: the cursor over the id and ``columns`` of ``table``, in id order."""

    def select(table: str, columns: dict) -> sqlite3.Cursor:
        try:
            return conn.execute(f"SELECT id, {', '.join(columns)} FROM {table} ORDER BY id")
        except sqlite3.OperationalError as exc:  # a column dropped or renamed
            raise MapFileError(f"{path}: table {table}: {exc}") from exc

    return select


def _refuse_large_blobs(conn: sqlite3.Connection, path: Path, tables: set[str], checker: RowChecker) -> None:
    """Blobs larger than :data:`MAX_BLOB_BYTES` refused before any is read: SQLite's ``length()``
    of a blob reads its size, not its bytes."""
    if checker.collect:
        return  # check mode: each is reported, with its row, when its row is read
    for table in sorted(tables & MAP_TABLES):  # a table of the user's own is not the map's
        columns = [r[1] for r in conn.execute(f"PRAGMA table_info({table})")]
        row_id = "id" if "id" in columns else "rowid"  # meta is keyed by name
        for column in columns:
            quoted = '"' + column.replace('"', '""') + '"'
            row = conn.execute(
                f"SELECT {row_id}, length({quoted}) FROM {table} WHERE length({quoted}) > ? LIMIT 1",
                (MAX_BLOB_BYTES,),
            ).fetchone()
            if row:
                what = "blob" if table != "meta" else "value"
                message = f"{what} of {row[1]} bytes, more than the {MAX_BLOB_BYTES} a map's value may have"
                checker.problem(table, row[0], column, message)


def _json(meta: dict, key: str, default, path: Path):
    if key not in meta:
        return default
    if not isinstance(meta[key], str):
        raise MapFileError(f"{path}: meta '{key}' is not JSON text but a {type(meta[key]).__name__}")
    try:
        value = json.loads(meta[key])
    except (TypeError, ValueError) as exc:
        raise MapFileError(f"{path}: meta '{key}' is not valid JSON ({exc})") from None
    if not isinstance(value, type(default)):
        found, expected = type(value).__name__, type(default).__name__
        raise MapFileError(f"{path}: meta '{key}' is a {found}, expected a {expected}")
    return value


def _meta(meta: dict, path: Path, checker: RowChecker) -> MapData:
    cam = _json(meta, "camera", {}, path)
    try:
        camera = PinholeCamera.from_dict(cam)
        sizes = (camera.fx, camera.fy, camera.cx, camera.cy)
        if not all(math.isfinite(v) for v in sizes) or min(camera.fx, camera.fy) <= 0:
            raise ValueError("focal lengths must be positive and every value finite")
        if not (0 < camera.width <= _MAX_IMAGE_SIDE and 0 < camera.height <= _MAX_IMAGE_SIDE):
            raise ValueError(
                f"image size {camera.width}x{camera.height} is not 1 to {_MAX_IMAGE_SIDE} pixels a side"
            )
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise MapFileError(f"{path}: meta 'camera' is not a camera ({exc!r})") from None
    data = MapData(
        source=_json(meta, "source", "", path),
        camera=camera,
        config=_json(meta, "config", {}, path),
        summary=renamed_summary_keys(_json(meta, "summary", {}, path)),
        metadata=_json(meta, "metadata", {}, path),
        trifocal_rejections=_json(meta, "trifocal_rejections", [], path),
        # version 1 predates the index: its runs searched exactly
        location_index=_json(meta, "location_index", IndexParams(kind="exact").to_dict(), path),
        sessions=_json(meta, "sessions", [], path),
    )
    try:
        IndexParams.from_dict(data.location_index)
    except (TypeError, ValueError) as exc:
        checker.problem("meta", None, "location_index", str(exc))
    if not isinstance(data.config.get("frontend", {}), dict):
        checker.problem("meta", None, "config", "'frontend' is not a table of settings")
    if "descriptor_alphas" in meta:
        alphas = _json(meta, "descriptor_alphas", [], path)
        if len(alphas) != GABOR_LENGTH or not all(
            isinstance(a, int | float) and not isinstance(a, bool) and math.isfinite(a) and a > 0
            for a in alphas
        ):
            checker.problem("meta", None, "descriptor_alphas", f"expected {GABOR_LENGTH} positive numbers")
        else:
            data.descriptor_alphas = np.asarray(alphas, dtype=np.float64)
    return data


def _landmarks(data: MapData, select, checker: RowChecker, keyframe_ids: set[int]) -> None:
    """Landmarks, checked also against each other: one descriptor length (the descriptor's), one
    patch size, one descriptor row per view transform and one 3D point (or none) per patch point."""
    frontend = data.config.get("frontend") or {}
    descriptor = frontend.get("descriptor", "patch") if isinstance(frontend, dict) else "patch"
    if not isinstance(descriptor, str) or (descriptor != GABOR and descriptor not in PATCH_DESCRIPTORS):
        known = ", ".join([*PATCH_DESCRIPTORS, GABOR])
        checker.problem(
            "meta", None, "config", f"frontend descriptor {brief(descriptor)}, not one of {known}"
        )
        descriptor = "patch"
    length = GABOR_LENGTH if descriptor == GABOR else PATCH_DESCRIPTORS[descriptor][1]
    patch_side = None
    for r in checker.rows("landmarks", select("landmarks", _LANDMARK_COLUMNS), _LANDMARK_COLUMNS):
        i, d, pixels = r["id"], r["descriptors"], r["patch"]
        length = d.shape[1] if length is None else length
        patch_side = pixels.shape[0] if patch_side is None else patch_side
        problems = [
            ("descriptors", d.shape[0] == 0 or d.shape[1] != length,
             f"descriptors of shape {d.shape}, expected rows of {length} (descriptor {descriptor!r})"),
            ("view_transforms", len(r["view_transforms"]) != len(d),
             f"{len(r['view_transforms'])} view transforms for {len(d)} descriptor rows"),
            ("patch", pixels.shape != (patch_side, patch_side),
             f"patch of shape {pixels.shape}, expected {patch_side}x{patch_side} as the others"),
            ("points_3d", len(r["points_3d"]) not in (0, len(r["points_patch"])),
             f"{len(r['points_3d'])} 3D points for {len(r['points_patch'])} patch points"),
        ]  # fmt: skip
        ok = True
        for column, bad, message in problems:
            if bad:
                ok = _fail(checker, "landmarks", i, column, message)
        ok &= checker.reference("landmarks", i, "keyframe", r["keyframe"], keyframe_ids, "keyframe")
        for k in r["observations"][:, 0]:
            if not (float(k).is_integer() and int(k) in keyframe_ids):
                ok = _fail(
                    checker,
                    "landmarks",
                    i,
                    "observations",
                    f"observed in keyframe {k:g}, which the map does not have",
                )
                break
        if ok:
            region = Region(center=r["center"], shape=r["shape"], scale=r["scale"], saliency=r["saliency"],
                            detector=r["detector"])  # fmt: skip
            data.landmarks.append(
                Landmark(id=i, keyframe=r["keyframe"], region=region, patch=Patch(pixels, r["image_T_patch"]),
                         descriptors=d, view_transforms=r["view_transforms"],
                         observations={int(o[0]): o[1:] for o in r["observations"]},
                         points_patch=r["points_patch"], points_3d=r["points_3d"], place=r["place"],
                         distinctive=r["distinctive"])
            )  # fmt: skip


def _hypotheses(data: MapData, select, checker: RowChecker, keyframe_ids: set[int]) -> None:
    cols = _HYPOTHESIS_COLUMNS
    for r in checker.rows("loop_hypotheses", select("loop_hypotheses", cols), cols):
        ok = True
        for column in ("query", "match"):
            ok &= checker.reference("loop_hypotheses", r["id"], column, r[column], keyframe_ids, "keyframe")
        if r["accepted"] and (r["relative_pose"] is None or r["covariance"] is None):
            ok = _fail(
                checker,
                "loop_hypotheses",
                r["id"],
                "relative_pose",
                "accepted, but no relative pose and covariance",
            )
        if not ok:
            continue
        data.hypotheses.append(
            LoopHypothesis(query=r["query"], match=r["match"], num_tentative=r["num_tentative"],
                           num_verified_landmarks=r["num_verified_landmarks"], num_points=r["num_points"],
                           num_inliers=r["num_inliers"], rmse_px=_nan(r["rmse_px"]), score=r["score"],
                           accepted=r["accepted"], reason=r["reason"], relative_pose=r["relative_pose"],
                           covariance=r["covariance"], landmark_ids=r["landmark_ids"])
        )  # fmt: skip
        data.loops_in_graph.append(r["in_graph"])
    seen = sorted(checker.ids.get("loop_hypotheses", ()))
    if seen != list(range(len(seen))):
        checker.problem("loop_hypotheses", None, "id", "hypothesis ids are not 0, 1, 2, ...")


def _check_sessions(data: MapData, checker: RowChecker) -> None:
    for i, s in enumerate(data.sessions):
        try:
            if not isinstance(s, dict):
                raise TypeError(f"a {type(s).__name__}")
            first, count = integer(s["first_keyframe"]), integer(s["keyframes"])
            text(s["source"])
            have = len(checker.ids.get("keyframes", ()))
            if first + count > have:
                raise Bad(f"keyframes {first} to {first + count - 1}, the map has {have}")
        except Bad as exc:
            checker.problem("meta", None, "sessions", f"session {i}: {exc}")
        except (KeyError, TypeError) as exc:
            checker.problem("meta", None, "sessions", f"session {i}: not a session ({exc!r})")

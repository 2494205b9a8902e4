"""``slam relocalize MAP.db IMAGE... [--json]``: where was each image taken, against a saved map.

Wired into :func:`slam.cli.build_parser` by :func:`add_parser`.  Bad input (a missing
map, a file that is not a map, a map without landmarks, an unreadable image or one of the wrong
size) raises :class:`slam.errors.UsageError`, which the CLI reports with exit status 2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geometry.compat import renamed_attributes
from slam.cli._common import add_logging_options, read_map
from slam.errors import UsageError


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``relocalize`` sub-command to ``subparsers`` (of ``argparse``)."""
    p = subparsers.add_parser(
        "relocalize", help="global relocalization of images against a saved map (no odometry needed)"
    )
    p.add_argument("map", help="map file (map.db)")
    p.add_argument("images", nargs="+", help="images (PNG, JPEG), the map camera's size")
    p.add_argument("--json", action="store_true", help="print one JSON object with a result per image")
    add_logging_options(p)
    p.set_defaults(func=cmd_relocalize)
    return p


def _read_image(path: str):
    import cv2

    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such image file")
    from slam.io.common import CUT_SHORT, decode_image

    image, cut_short = decode_image(path, cv2.IMREAD_GRAYSCALE)
    if cut_short:
        raise ValueError(f"{path}: {CUT_SHORT}")
    if image is None:
        raise ValueError(f"{path}: cannot read image (not a PNG/JPEG image OpenCV can decode)")
    return image


def cmd_relocalize(args: argparse.Namespace) -> int:
    """Relocalize every image; text lines or one JSON object ``{"map", "results": [...]}``."""
    data = read_map(args.map)
    from slam.relocalization.relocalizer import Relocalizer

    if not data.landmarks:
        raise UsageError(f"{args.map}: the map has no landmarks to relocalize against")
    try:
        relocalizer = Relocalizer(data)
    except ValueError as exc:
        raise UsageError(f"{args.map}: {exc}") from exc
    # All images are read before any work, so that a bad one fails the command at once.
    images = []
    for path in args.images:
        try:
            images.append(_read_image(path))
        except (OSError, ValueError) as exc:
            raise UsageError(str(exc)) from exc
        cam = relocalizer.camera
        if images[-1].shape != (cam.height, cam.width):
            h, w = images[-1].shape
            raise UsageError(f"{path}: image is {w}x{h}, the map's camera is {cam.width}x{cam.height}")
    results = []
    for path, image in zip(args.images, images, strict=True):
        results.append({"image": path, **relocalizer.relocalize(image).to_dict()})
    if args.json:
        print(json.dumps({"map": args.map, "results": results}))
        return 0
    for r in results:
        if not r["recognized"]:
            print(f"{r['image']}: not recognized ({r['reason'].removeprefix('not recognized: ')})")
            continue
        x, y, z = r["position"]
        print(
            f"{r['image']}: keyframe {r['keyframe']}, place {r['place']}, position ({x:.2f}, {y:.2f}, "
            f"{z:.2f}) m, yaw {r['yaw_deg']:.1f} deg, score {r['score']:.0f} ({r['num_inliers']} PnP "
            f"inliers on {r['num_landmarks']} landmarks, RMSE {r['rmse_px']:.2f} px)"
        )
    return 0


__getattr__ = renamed_attributes(__name__, {"add_relocalize_parser": "add_parser"})

"""Opening sequences by name: ``synthetic:hallway?...`` or a path to a real sequence.

A path's format is detected from its layout (:func:`detect_format`) unless ``fmt`` (``--format``)
or a ``FORMAT:`` prefix names it; formats and options: ``docs/formats.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from slam.io.common import SequenceError
from slam.io.sequence import Sequence

__all__ = ["FORMATS", "SequenceError", "detect_format", "open_reader", "open_sequence"]

FORMATS = ("synthetic", "euroc", "tum", "kitti", "folder", "video", "bag")

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg")


def open_reader(fmt: str, path_spec: str) -> Sequence:
    """The sequence at ``path_spec`` (``PATH[?options]``) read as ``fmt``, as its reader gives it:
    no odometry source applied (:func:`open_sequence` adds that)."""
    return reader_for(fmt)(path_spec)


def reader_for(fmt: str) -> Callable[[str], Sequence]:
    # imported on use: the bag reader pulls in rosbags, the video reader OpenCV's video I/O
    if fmt == "euroc":
        from slam.io.euroc import open_euroc

        return open_euroc
    if fmt == "tum":
        from slam.io.tum import open_tum

        return open_tum
    if fmt == "kitti":
        from slam.io.kitti import open_kitti

        return open_kitti
    if fmt == "folder":
        from slam.io.folder import open_folder

        return open_folder
    if fmt == "video":
        from slam.io.video import open_video

        return open_video
    if fmt == "bag":
        from slam.io.bag import open_bag

        return open_bag
    raise SequenceError(f"unknown format {fmt!r}; supported: {', '.join(FORMATS)}")


def detect_format(path: Path) -> str | None:
    """The format of a sequence path from its layout, or ``None``."""
    from slam.io.common import IMAGE_SUFFIXES

    if path.is_file():
        suffix = path.suffix.lower()
        if suffix in (".bag", ".db3", ".mcap"):
            return "bag"
        if suffix in VIDEO_SUFFIXES:
            return "video"
        return None
    if not path.is_dir():
        return None
    if (path / "mav0" / "cam0" / "data.csv").is_file() or (path / "cam0" / "data.csv").is_file():
        return "euroc"
    if (path / "rgb.txt").is_file():
        return "tum"
    if (path / "image_0").is_dir() and (path / "times.txt").is_file():
        return "kitti"
    if (path / "metadata.yaml").is_file() and (any(path.glob("*.db3")) or any(path.glob("*.mcap"))):
        return "bag"
    if any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir()):
        return "folder"
    return None


def open_sequence(
    spec: str, fmt: str | None = None, odometry: str | None = None, *, need_odometry: bool = True
) -> Sequence:
    """Open ``spec`` as a sequence.

    Parameters
    ----------
    spec : str
        ``synthetic:hallway`` with options (``?seed=0&laps=2&size=default&resolution=320x240``),
        or a path to a real sequence, optionally ``FORMAT:PATH`` and ``PATH?key=value&...``
        options of its reader.
    fmt : str, optional
        Force a format; one of :data:`FORMATS` (``--format``).
    odometry : str, optional
        Where odometry comes from (``--odometry``, :func:`slam.io.odometry.with_odometry`):
        ``sequence``, a TUM file, ``gt``, ``gt-noisy:SEED``, ``rgbd`` (feature-based RGB-D
        odometry, where the sequence has depth), ``rgbd-dense`` (Open3D's) or ``stereo`` (a second
        camera).  ``None``: the sequence's own, else ``rgbd`` with depth, else ``stereo`` with a
        second camera, else an error listing the choices.
    need_odometry : bool
        False for users of the images and ground truth alone (``slam loops``): a sequence without
        odometry is then opened as it is instead of refused.

    Raises
    ------
    SequenceError
        Unknown format, missing path, or a sequence that cannot be read; the message names the
        file (and line) and the problem.
    """
    if fmt is not None and fmt not in FORMATS:
        raise SequenceError(f"unknown format {fmt!r}; supported: {', '.join(FORMATS)}")
    if spec.startswith("synthetic:") or fmt == "synthetic":
        from slam.sim.hallway import make_hallway, parse_synthetic_source

        try:
            sequence = make_hallway(parse_synthetic_source(spec))
        except ValueError as exc:
            raise SequenceError(f"{spec}: {exc}") from exc
    else:
        prefix, colon, rest = spec.partition(":")
        if colon and prefix in FORMATS and fmt is None:
            fmt, path_spec = prefix, rest
        else:
            path_spec = spec
        path = Path(path_spec.partition("?")[0])
        if not path.exists():
            raise SequenceError(f"{spec}: no such file or directory")
        fmt = fmt or detect_format(path)
        if fmt is None:
            raise SequenceError(
                f"{spec}: unknown sequence format; supported: {', '.join(FORMATS)} "
                "(e.g. synthetic:hallway; see docs/formats.md for the layouts detected)"
            )
        sequence = reader_for(fmt)(path_spec)
    if odometry is not None or (need_odometry and not sequence.metadata.get("has_odometry", True)):
        from slam.io.odometry import with_odometry

        sequence = with_odometry(sequence, odometry)
    return sequence

"""Opening sequences by name: ``synthetic:hallway?...`` for now; real formats plug in here."""

from __future__ import annotations

from pathlib import Path

from slam.sequence import Sequence

FORMATS = ("synthetic",)


class SequenceError(ValueError):
    """A sequence that cannot be opened; the message names it and the problem."""


def open_sequence(spec: str, fmt: str | None = None) -> Sequence:
    """Open ``spec`` as a sequence.

    Parameters
    ----------
    spec : str
        ``synthetic:hallway`` with options (``?seed=0&laps=2&size=default&resolution=320x240``),
        or a path (real formats arrive with their readers).
    fmt : str, optional
        Force a format; one of :data:`FORMATS`.
    """
    if fmt is not None and fmt not in FORMATS:
        raise SequenceError(f"unknown format {fmt!r}; supported: {', '.join(FORMATS)}")
    if spec.startswith("synthetic:") or fmt == "synthetic":
        from slam.synthetic import make_hallway, parse_synthetic_source

        try:
            return make_hallway(parse_synthetic_source(spec))
        except ValueError as exc:
            raise SequenceError(f"{spec}: {exc}") from exc
    path = Path(spec)
    if not path.exists():
        raise SequenceError(f"{spec}: no such file or directory")
    raise SequenceError(
        f"{spec}: unknown sequence format; supported: {', '.join(FORMATS)} (e.g. synthetic:hallway)"
    )

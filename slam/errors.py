"""The errors a user can cause, in one light module (no numpy, no gtsam): every command turns them
into exit status 2 with the message, which names the file and the problem."""

from __future__ import annotations


class UsageError(Exception):
    """Bad input from the command line: reported on stderr with exit status 2."""


class SequenceError(ValueError):
    """A sequence that cannot be opened or read; the message names the path and what is wrong."""


class MapFileError(ValueError):
    """A map file that cannot be read; the message names the file and the problem."""


class PoseGraphError(ValueError):
    """A g2o file that cannot be read; the message names the file, the line and the problem."""


class LoopDataError(ValueError):
    """Loop-closing evaluation data (image folders, ground-truth CSV) that cannot be used."""


__all__ = ["LoopDataError", "MapFileError", "PoseGraphError", "SequenceError", "UsageError"]

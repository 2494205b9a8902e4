"""Readers of real sequence formats; :func:`slam.io.open_sequence` picks one.

Each reader takes a path (with ``?key=value`` options where it has any) and returns a
:class:`slam.sequence.Sequence` whose frames are read lazily and undistorted; formats and their
options are documented in ``docs/formats.md``.
"""

from slam.readers.common import SequenceError

__all__ = ["SequenceError"]

"""The wall model: vertical planes standing on the floor, given as a 2D floorplan.

World frame: x, y on the floor, z up.  A wall is the vertical rectangle above the floor segment
``start -> end``, from z = 0 to z = ``height``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Wall:
    """One vertical wall plane.

    Parameters
    ----------
    start, end : tuple of float
        Floor-plane end points (x, y) in metres.
    height : float
        Height of the wall in metres.
    name : str
        Free label (e.g. ``"outer-south"``).
    """

    start: tuple[float, float]
    end: tuple[float, float]
    height: float
    name: str = ""

    @property
    def length(self) -> float:
        return float(np.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1]))

    @property
    def direction(self) -> np.ndarray:
        """Unit vector (x, y) from start to end."""
        d = np.subtract(self.end, self.start).astype(float)
        return d / np.linalg.norm(d)

    @property
    def normal(self) -> np.ndarray:
        """Unit floor-plane normal (x, y), pointing to the left of start -> end."""
        d = self.direction
        return np.array([-d[1], d[0]])

    def corners(self) -> np.ndarray:
        """The 4 corners (4, 3) of the wall rectangle: bottom-start, bottom-end, top-end, top-start."""
        (x0, y0), (x1, y1), h = self.start, self.end, self.height
        return np.array([[x0, y0, 0.0], [x1, y1, 0.0], [x1, y1, h], [x0, y0, h]])


@dataclass
class WallModel:
    """A floorplan of vertical walls, optionally with the doors in them.

    JSON (``save``/``load``)::

        {"walls": [{"start": [x, y], "end": [x, y], "height": h, "name": "..."}, ...],
         "doors": [{"wall_index": i, "along": s, "width": w, "height": h}, ...]}

    metres, in the floor plane of the world frame (z up); a door is ``along`` metres from its
    wall's start to its centre.  Doors are optional: their frames are the vertical lines that
    wall-line factors use most (``geometry.wall_lines.model_lines``).
    """

    walls: list[Wall] = field(default_factory=list)
    doors: list[dict] = field(default_factory=list)

    def segments(self) -> np.ndarray:
        """Floor-plane segments (n, 4) as ``x0, y0, x1, y1``."""
        return np.array([[*w.start, *w.end] for w in self.walls], dtype=float).reshape(-1, 4)

    def to_dict(self) -> dict:
        out: dict = {
            "walls": [
                {"start": list(w.start), "end": list(w.end), "height": w.height, "name": w.name}
                for w in self.walls
            ]
        }
        if self.doors:
            out["doors"] = [
                {"wall_index": int(d["wall_index"]), **{k: float(d[k]) for k in ("along", "width", "height")}}
                for d in self.doors
            ]  # plain numbers: a model built with numpy values still writes as JSON
        return out

    @classmethod
    def from_dict(cls, d: dict) -> WallModel:
        """The model of a floorplan's JSON object.

        Raises
        ------
        ValueError
            Not an object with a ``walls`` list; a wall without finite ``start``/``end`` points,
            of zero length or without a positive finite ``height``; a door without finite
            numbers or with a ``wall_index`` that is not one of the walls.
        """
        if not isinstance(d, dict) or not isinstance(d.get("walls"), list):
            raise ValueError("expected a JSON object with a 'walls' list")
        if not isinstance(d.get("doors", []), list):
            raise ValueError("'doors' must be a list")
        walls = []
        for i, w in enumerate(d["walls"]):
            try:
                start, end = _point(w["start"]), _point(w["end"])
                height = _number(w["height"])
                name = w.get("name", "")
                if not isinstance(name, str):
                    raise TypeError(f"name must be text, got {str(name)[:40]!r}")
            except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
                raise ValueError(f"wall {i}: expected start [x, y], end [x, y] and height: {exc}") from None
            if start == end:
                raise ValueError(f"wall {i}: start and end are the same point (no direction)")
            if not height > 0:
                raise ValueError(f"wall {i}: height must be positive, got {height}")
            walls.append(Wall(start=start, end=end, height=height, name=name))
        doors = []
        for i, door in enumerate(d.get("doors", [])):
            try:
                index = door["wall_index"]
                if isinstance(index, bool) or not isinstance(index, int):
                    raise TypeError(f"wall_index must be a whole number, got {str(index)[:40]!r}")
                doors.append(
                    {"wall_index": index, **{k: _number(door[k]) for k in ("along", "width", "height")}}
                )
            except (KeyError, TypeError, ValueError, AttributeError) as exc:
                raise ValueError(f"door {i}: expected wall_index, along, width and height: {exc}") from None
            if not 0 <= doors[-1]["wall_index"] < len(walls):
                raise ValueError(
                    f"door {i}: wall_index {doors[-1]['wall_index']} is not one of the {len(walls)} walls"
                )
        return cls(walls, doors)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> WallModel:
        """A floorplan JSON file (format above).

        Raises
        ------
        ValueError
            Naming the file: it cannot be read, is not UTF-8 JSON (or nests too deeply), or
            :meth:`from_dict` refuses its content.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_bytes().decode("utf-8"))
        except OSError as exc:
            raise ValueError(f"{path}: cannot read floorplan: {exc.strerror or exc}") from exc
        except UnicodeDecodeError:
            raise ValueError(f"{path}: cannot read floorplan: not UTF-8 text") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: cannot read floorplan: {exc}") from None
        except RecursionError:
            raise ValueError(f"{path}: cannot read floorplan: JSON nested too deeply") from None
        except ValueError as exc:  # an integer of more digits than int() converts
            raise ValueError(f"{path}: cannot read floorplan: {exc}") from None
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None


def _number(value) -> float:
    """A finite JSON number (not a bool, not a string)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"expected a number, got {str(value)[:40]!r}")
    try:
        number = float(value)
    except OverflowError:  # an integer literal beyond the float range
        raise ValueError(f"number out of range: {str(value)[:40]}") from None
    if not np.isfinite(number):
        raise ValueError(f"not a finite number: {value}")
    return number


def _point(value) -> tuple[float, float]:
    """A floor point ``[x, y]`` of finite numbers."""
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise TypeError(f"expected [x, y], got {str(value)[:40]!r}")
    return _number(value[0]), _number(value[1])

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
        walls = []
        for i, w in enumerate(d["walls"]):
            try:
                walls.append(
                    Wall(
                        start=(float(w["start"][0]), float(w["start"][1])),
                        end=(float(w["end"][0]), float(w["end"][1])),
                        height=float(w["height"]),
                        name=str(w.get("name", "")),
                    )
                )
            except (KeyError, IndexError, TypeError, ValueError) as exc:
                raise ValueError(f"wall {i}: expected start [x, y], end [x, y] and height: {exc}") from exc
        doors = []
        for i, door in enumerate(d.get("doors", [])):
            try:
                doors.append({
                    "wall_index": int(door["wall_index"]), "along": float(door["along"]),
                    "width": float(door["width"]), "height": float(door["height"]),
                })  # fmt: skip
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"door {i}: expected wall_index, along, width and height: {exc}") from exc
            if not 0 <= doors[-1]["wall_index"] < len(walls):
                raise ValueError(
                    f"door {i}: wall_index {doors[-1]['wall_index']} is not one of the {len(walls)} walls"
                )
        return cls(walls, doors)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> WallModel:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: cannot read floorplan: {exc}") from exc
        try:
            return cls.from_dict(data)
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{path}: {exc}") from exc

"""Walls as optional extra factors: lines of a floorplan tracked in the keyframes
(:mod:`slam.walls.tracking`, factors in :mod:`slam.walls.line_factors`) or vertical planes from
depth as ``OrientedPlane3`` variables (:mod:`slam.walls.planes`); :mod:`slam.walls.stage` is what
the pipeline calls."""

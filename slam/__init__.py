"""Offline visual SLAM with salient-patch landmarks: the pipeline, its stages, the map file, the CLI.

The package by stage (``docs/architecture.md`` has the picture)::

    slam.io            sequences: readers of real formats, odometry sources
    slam.sim           the rendered hallway (the embedded default sequence)
    slam.frontend      1. keyframes and salient-patch landmarks
    slam.loops         2. loop closing against the location database
    slam.backend       3-4. factor graphs and their optimization (gtsam), g2o pose graphs
    slam.walls         optional wall factors (floorplan lines, depth planes)
    slam.map           the map file, its report and exports
    slam.evaluation    ATE/RPE through evo, place recognition against ground truth
    slam.relocalization  relocalization in a saved map, multi-session maps
    slam.pipeline      the stages in order, for one sequence
    slam.cli           the ``slam`` command
    slam.types, slam.config, slam.errors   shared data types, run configuration, errors

Modules of the earlier flat layout (``slam.mapstore``, ``slam.synthetic``, ``slam.graph``, ...)
still import, as aliases of their new homes, with a :class:`DeprecationWarning`.
"""

from __future__ import annotations

from geometry.compat import alias_modules

__version__ = "0.1.0"

# old module -> new module, for outside scripts written against the flat layout
MOVED_MODULES = {
    "slam.eval_cli": "slam.cli.eval",
    "slam.loops_cli": "slam.cli.loops",
    "slam.relocalize_cli": "slam.cli.relocalize",
    "slam.evaluate": "slam.evaluation.trajectory",
    "slam.loop_eval": "slam.evaluation.loops",
    "slam.export": "slam.map.export",
    "slam.mapstore": "slam.map.store",
    "slam.mapdata": "slam.types",
    "slam.report": "slam.map.report",
    "slam.report_html": "slam.map.report_html",
    "slam.g2o": "slam.backend.g2o",
    "slam.graph": "slam.backend.graph",
    "slam.posegraph": "slam.backend.posegraph",
    "slam.pcm": "slam.backend.pcm",
    "slam.hallway_textures": "slam.sim.textures",
    "slam.synthetic": "slam.sim.hallway",
    "slam.sequence": "slam.io.sequence",
    "slam.odometry": "slam.io.odometry",
    "slam.readers": "slam.io",
    "slam.readers.common": "slam.io.common",
    "slam.readers.bag": "slam.io.bag",
    "slam.readers.euroc": "slam.io.euroc",
    "slam.readers.folder": "slam.io.folder",
    "slam.readers.kitti": "slam.io.kitti",
    "slam.readers.tum": "slam.io.tum",
    "slam.readers.video": "slam.io.video",
    "slam.multisession": "slam.relocalization.multisession",
    "slam.relocalize": "slam.relocalization.relocalizer",
    "slam.wall_factors": "slam.walls.line_factors",
    "slam.wall_planes": "slam.walls.planes",
    "slam.wall_tracking": "slam.walls.tracking",
}

alias_modules(MOVED_MODULES)

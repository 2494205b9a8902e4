"""Stage 3, the back end: factor graphs and their optimization with GTSAM.

:mod:`slam.backend.graph` is a run's graph (prior, odometry, loop closures, relocalizations; walls
as extra factors) on one page; :mod:`slam.backend.robust` the treatment of doubtful closures that
runs and ``slam optimize`` share; :mod:`slam.backend.g2o`, :mod:`slam.backend.posegraph` and
:mod:`slam.backend.pcm` optimize any g2o pose graph.
"""

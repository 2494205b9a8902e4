"""The map file and what is made from it: :mod:`slam.map.store` (SQLite, written stage by stage),
:mod:`slam.map.report` (text summary, top view), :mod:`slam.map.report_html` (the HTML report) and
:mod:`slam.map.export` (TUM, KITTI, PLY, TSDF mesh).  The data types are in :mod:`slam.types`."""

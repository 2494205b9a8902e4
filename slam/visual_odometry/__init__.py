"""Visual odometry from a sequence's own cameras (``--odometry rgbd``, ``--odometry stereo``).

``tracking``: the keyframe-based KLT + PnP tracker both share; ``rgbd``: its 3D points from a
depth image; ``stereo``: from a rectified stereo pair.  Imported only when one of them runs.
"""

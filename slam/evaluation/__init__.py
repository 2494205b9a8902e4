"""Evaluation against ground truth: trajectories through evo (:mod:`slam.evaluation.trajectory`)
and place recognition scored as seed 001's Table 1 with precision-recall
(:mod:`slam.evaluation.loops`, behind ``slam loops``)."""

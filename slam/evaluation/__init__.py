"""Evaluation against ground truth: trajectories through evo (:mod:`slam.evaluation.trajectory`)
and place recognition scored as Table 1 of seed 001 (Fraundorfer, Bischof and Ober's natural
salient patches) with precision-recall
(:mod:`slam.evaluation.loops`, behind ``slam loops``)."""

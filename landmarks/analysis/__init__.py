"""Measurements of the seeds' methods used by the studies in ``benchmarks/``: region repeatability
(:mod:`landmarks.analysis.region_metrics`), seed 000's (Kadir–Brady salient regions with Gabor
descriptors) distinctiveness filter and k-view reliability test on labelled data
(:mod:`landmarks.analysis.distinctiveness`, :mod:`landmarks.analysis.reliability`)."""

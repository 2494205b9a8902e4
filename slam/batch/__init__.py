"""Batch runs over many sequences and configurations (``slam batch PLAN.toml --out DIR``).

A plan (:mod:`slam.batch.plan`) names sequences and configurations; its jobs, every sequence
with every configuration and ``slam loops`` evaluations, run isolated, each in its own process
with its own folder (:mod:`slam.batch.job`), on this machine or on a Ray cluster
(:mod:`slam.batch.engines`).  Their figures are collected into one table
(:mod:`slam.batch.table`) and a report page (:mod:`slam.batch.report`).  A batch run again with
the same output folder does only the jobs not yet finished.
"""

from slam.batch.plan import Job, Plan, load_plan
from slam.batch.run import BatchSummary, run_batch

__all__ = ["BatchSummary", "Job", "Plan", "load_plan", "run_batch"]

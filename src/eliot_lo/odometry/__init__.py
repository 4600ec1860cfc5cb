"""Odometry: one estimator contract for every method, the pipeline and the benchmark.

* :class:`~eliot_lo.odometry.base.Estimator`: ``register_frame(points, timestamp=None) ->
  T_world_lidar``, ``poses``, ``reset()``, ``name``.
* :func:`make_estimator`: ``eliot``, ``icp_pt2pt``, ``icp_pt2pl``, ``gicp``, ``kiss_icp``,
  ``eliot_gicp``, ``eliot_kiss``; :func:`default_settings`: a method's full default
  settings (what ``eliot config METHOD`` prints).
* :class:`~eliot_lo.odometry.pipeline.OdometryPipeline`: any dataset, any estimator, one
  results folder (:class:`~eliot_lo.odometry.results.OdometryResult`; read one back with
  :func:`~eliot_lo.odometry.results.read_results`).
* :func:`~eliot_lo.odometry.benchmark.run_benchmark`: every method on the same sequences
  (the paper's Table II).
"""

from eliot_lo.odometry.base import Estimator, FrameToFrameEstimator
from eliot_lo.odometry.benchmark import run_benchmark
from eliot_lo.odometry.pipeline import OdometryPipeline
from eliot_lo.odometry.registry import LEARNED_METHODS, METHODS, default_settings, make_estimator
from eliot_lo.odometry.results import OdometryResult, read_results

__all__ = [
    "Estimator",
    "FrameToFrameEstimator",
    "LEARNED_METHODS",
    "METHODS",
    "OdometryPipeline",
    "OdometryResult",
    "default_settings",
    "make_estimator",
    "read_results",
    "run_benchmark",
]

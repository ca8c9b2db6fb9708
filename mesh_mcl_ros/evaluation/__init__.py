"""Pieces of the evaluation harness (``mesh_mcl_ros.evaluate`` runs them in order).

* ``sequences``: query trajectories scanned in the as-built mesh, odometry;
* ``methods``: methods under test and their cached MoG predictions;
* ``place_recognition``: Table I errors; ``mcl_runs``: Table II Continuous / Reinit;
* ``recovery``: mode-collapse recovery with / without hypothesis injection;
* ``report``: results.json, tables.md, config.yaml, README.md and the PNGs.
"""

from mesh_mcl_ros.evaluation.methods import (
    CONFIDENCE_METHODS, METHOD_LABELS, METHOD_ORDER, Method, make_methods, predict_all,
    Predictions)
from mesh_mcl_ros.evaluation.sequences import make_query_sequences, query_sensor, QuerySequence

__all__ = ['CONFIDENCE_METHODS', 'METHOD_LABELS', 'METHOD_ORDER', 'Method', 'Predictions',
           'QuerySequence', 'make_methods', 'make_query_sequences', 'predict_all',
           'query_sensor']

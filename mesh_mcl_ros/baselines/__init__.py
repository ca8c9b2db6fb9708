"""Observation sources besides the trained decoder (paper Sec. IV-B) and their factory."""

from mesh_mcl_ros.baselines.factory import CONFIDENCE_SOURCES, make_source, SOURCE_NAMES
from mesh_mcl_ros.baselines.random_baseline import RandomBaseline
from mesh_mcl_ros.baselines.scancontext import (scan_context, scan_context_distance,
                                                ScanContextBaseline, ScanContextParams)

__all__ = ['CONFIDENCE_SOURCES', 'RandomBaseline', 'SOURCE_NAMES', 'ScanContextBaseline',
           'ScanContextParams', 'make_source', 'scan_context', 'scan_context_distance']

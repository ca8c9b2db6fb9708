"""Scan-to-mesh registration behind the filter (issue 11): centimetres and a heading."""

from mesh_mcl_ros.refine.registration import recenter, register, Registration

__all__ = ['Registration', 'recenter', 'register']

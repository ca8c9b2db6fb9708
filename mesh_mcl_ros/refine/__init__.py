"""Scan-to-mesh registration behind the filter (issue 11): centimetres and a heading."""

from mesh_mcl_ros.refine.registration import register, Registration

__all__ = ['Registration', 'register']

"""LiDAR scan patterns, ray-cast simulation with noise, and scan preprocessing."""

from mesh_mcl_ros.lidar.patterns import SENSORS, ScanPattern, get_pattern, sensor_model
from mesh_mcl_ros.lidar.preprocess import preprocess, valid_mask
from mesh_mcl_ros.lidar.simulate import LidarSimulator

__all__ = ['LidarSimulator', 'SENSORS', 'ScanPattern', 'get_pattern', 'preprocess',
           'sensor_model', 'valid_mask']

"""mesh_mcl_ros: transformer-based Monte Carlo localization in building meshes.

Layers (each imports only those above it): config, geometry -> mesh -> worlds, lidar,
trajectories -> model -> filter -> baselines, data, train, evaluate, plots, cli -> ros.
"""

__version__ = '0.1.0'

"""Monte Carlo localization (paper Sec. III-E): particle filter and its parts."""

from mesh_mcl_ros.filter.estimate import Estimate, estimate_pose
from mesh_mcl_ros.filter.interface import ObservationSource, place_estimate
from mesh_mcl_ros.filter.particle_filter import InitSampler, ParticleFilter

__all__ = ['Estimate', 'InitSampler', 'ObservationSource', 'ParticleFilter', 'estimate_pose',
           'place_estimate']
